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


def test_same_and_different_outcomes_against_the_record_the_report_counts(tmp_path):
    cut = _run(1, None, batch=dict(seeds=[0, 1]), budget=25_000, error="the Q-values of learners [0] became NaN")
    cut["frames"] = 900  # seed 1 was cut short by learner 0's divergence: its rerun (below it) counts
    committed = _write(tmp_path / "suite.jsonl", [_run(0, 2000), cut, _run(1, 3000), _run(0, 9000),  # seed 0: first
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


def test_a_file_that_is_not_run_records_is_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"not": "a run"}\n')
    out = subprocess.run([sys.executable, str(SCRIPT), str(bad), "--committed", str(bad)], capture_output=True, text=True)
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.strip().count("\n") == 0 and "line 1 is not a run record" in out.stderr
