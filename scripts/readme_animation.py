"""Maintainer tool: the README's animation, docs/figures/navigate_maze_far.gif.

It runs the README's main command with ``--video`` (``rnql-navigate --world maze --goal far --video
PATH``: the shipped RNQL modules, switched by eq. 9, from the maze's four starts), so the animation is
exactly what a user's ``--video`` writes; the command's PNG goes to a temporary folder. It refuses a
file over ``--max_kb`` (default 400): pass a smaller ``--video_frames`` then.

    python scripts/readme_animation.py
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile

from torchrl_rnql.experiments.cli import navigate_main

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--path", type=pathlib.Path, default=ROOT / "docs" / "figures" / "navigate_maze_far.gif")
    parser.add_argument("--video_frames", type=int, default=80)
    parser.add_argument("--max_kb", type=float, default=400.0)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as out:
        code = navigate_main(["--world", "maze", "--goal", "far", "--video", str(args.path),
                              "--video_frames", str(args.video_frames), "--out", out])
    size_kb = args.path.stat().st_size / 1024
    print(f"{args.path}: {size_kb:.0f} KB")
    if size_kb > args.max_kb:
        print(f"error: {args.path} is over {args.max_kb:.0f} KB; pass a smaller --video_frames", file=sys.stderr)
        return 1
    return code


if __name__ == "__main__":
    raise SystemExit(main())
