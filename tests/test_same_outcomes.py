"""scripts/same_outcomes.py: a rerun that ends otherwise than its committed record is found."""
import json
import pathlib
import subprocess
import sys

SCRIPT = pathlib.Path(__file__).resolve().parents[1] / "scripts" / "same_outcomes.py"


def _run(seed, frames, commit="a" * 40, **extra):
    return dict(task="CartPole-v1", algo="rnql", seed=seed, solved=frames is not None, frames_to_solve=frames,
                final_greedy_return=480.0, frames=frames or 25_000, meta=dict(commit=commit), **extra)


def _write(path, runs):
    path.write_text("".join(json.dumps(r) + "\n" for r in runs))
    return str(path)


def test_same_and_different_outcomes_and_the_last_committed_record_counts(tmp_path):
    committed = _write(tmp_path / "suite.jsonl", [_run(0, 2000), _run(1, 9000), _run(1, 3000),  # seed 1: last counts
                                                  _run(0, 4000, protocol="v2")])  # another protocol: another run
    same = _write(tmp_path / "same.jsonl", [_run(0, 2000, "b" * 40), _run(1, 3000, "b" * 40)])
    out = subprocess.run([sys.executable, str(SCRIPT), same, "--committed", committed], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "2 runs give the committed outcome, 0 differ" in out.stdout
    assert "committed at aaaaaaaa, rerun at bbbbbbbb" in out.stdout
    other = _write(tmp_path / "other.jsonl", [_run(0, 2500), _run(7, 1000)])  # a later solve; a seed never committed
    out = subprocess.run([sys.executable, str(SCRIPT), other, "--committed", committed], capture_output=True, text=True)
    assert out.returncode == 1
    assert "0 runs give the committed outcome, 2 differ" in out.stdout
    assert "DIFFERENT: CartPole-v1 rnql seed 0" in out.stdout and "(no record)" in out.stdout
