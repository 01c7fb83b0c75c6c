"""``rnql-navigate --video PATH``: the animated GIF of the runs (torchrl_rnql.experiments.animation)."""
import numpy as np
import pytest
from PIL import Image, ImageSequence

from torchrl_rnql.experiments.animation import frame_steps
from torchrl_rnql.experiments.cli import navigate_main

SHORT = ["--world", "simple", "--starts", "[nav_1, nav_2]", "--max_steps", "30"]


def _fail(argv, capsys):
    with pytest.raises(SystemExit) as info:
        navigate_main(argv)
    return info.value.code, capsys.readouterr().err


def test_video_writes_a_gif_of_the_runs_frame_by_frame(tmp_path, capsys):
    video = tmp_path / "new" / "run.gif"  # its folder is created
    argv = [*SHORT, "--video", str(video), "--video_frames", "6", "--out", str(tmp_path / "out")]
    assert navigate_main(argv) == 0
    assert f"wrote {video}" in capsys.readouterr().out
    assert (tmp_path / "out" / "navigate_simple.png").is_file()  # the figure as before
    with Image.open(video) as gif:
        assert gif.format == "GIF" and gif.n_frames == 6 and gif.info["loop"] == 0
        frames = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(gif)]
    assert frames[0].shape[1] > frames[0].shape[0]  # two panels side by side
    assert all((a != b).any() for a, b in zip(frames, frames[1:]))  # the robot moves in every frame
    assert [p.name for p in video.parent.iterdir()] == ["run.gif"]  # atomic: no temporary left
    first = video.read_bytes()
    assert navigate_main(argv) == 0  # a rerun replaces it, as it does the figure, with the same bytes
    assert video.read_bytes() == first and [p.name for p in video.parent.iterdir()] == ["run.gif"]


@pytest.mark.parametrize("name", ["run.mp4", "run.png", "run"])
def test_video_of_another_suffix_is_one_line_exit_2_before_any_work(name, tmp_path, capsys):
    code, err = _fail([*SHORT, "--video", str(tmp_path / "v" / name), "--out", str(tmp_path / "out")], capsys)
    assert code == 2 and err.count("\n") == 1 and "the supported suffixes are .gif" in err, err
    assert not (tmp_path / "v").exists() and not (tmp_path / "out").exists()  # nothing written, nothing ran


def test_video_into_a_folder_or_a_file_parent_is_one_line_exit_2(tmp_path, capsys):
    (tmp_path / "movie.gif").mkdir()
    code, err = _fail([*SHORT, "--video", str(tmp_path / "movie.gif"), "--out", str(tmp_path / "out")], capsys)
    assert code == 2 and err.count("\n") == 1 and "is a folder, not a file" in err, err
    (tmp_path / "a_file").write_text("x")
    code, err = _fail([*SHORT, "--video", str(tmp_path / "a_file" / "m.gif"), "--out", str(tmp_path / "out")], capsys)
    assert code == 2 and err.count("\n") == 1 and "--video" in err and "is a file, not a folder" in err, err


def test_video_frames_below_2_is_one_line_exit_2(tmp_path, capsys):
    code, err = _fail([*SHORT, "--video", str(tmp_path / "m.gif"), "--video_frames", "1"], capsys)
    assert code == 2 and err.count("\n") == 1 and "video_frames: must be >= 2, got 1" in err, err


def test_frame_steps_subsample_the_longest_run_evenly_and_keep_both_ends():
    steps = frame_steps([2001, 40], 80)  # a 2000-step run: 80 frames, not 2001
    assert len(steps) == 80 and steps[0] == 0 and steps[-1] == 2000
    assert set(np.diff(steps)) <= {25, 26}
    assert frame_steps([10], 80).tolist() == list(range(10))  # a short run: every step once
    with pytest.raises(ValueError, match="frames must be an int >= 2"):
        frame_steps([10], 1)
