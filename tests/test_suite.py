"""The learning benchmark suite (torchrl_rnql.bench, ``rnql-bench``) and the robust preset on rnql-swap-dqn."""
import json
import subprocess
import sys
import warnings

import pytest

from torchrl_rnql.bench import gym_runs, records, report, robot_runs, tuning
from torchrl_rnql.bench.cli import bench_main
from torchrl_rnql.bench.records import SCHEMA
from torchrl_rnql.bench.tasks import ZOO_COMMIT
from torchrl_rnql.experiments.jsonlines import append_record, read_records

SCHEMA = set(SCHEMA)


def _lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def _smoke(path, *extra):
    return bench_main(["run", "--tasks", "CartPole-v1", "--algos", "rnql-robust", "--seeds", "0", "--frames", "200",
                       "--eval_every", "100", "--records", str(path), "--progress", "false", *extra])


@pytest.mark.integration
def test_a_run_writes_one_record_of_the_schema_and_a_second_call_skips_it(tmp_path, monkeypatch, capsys):
    path = tmp_path / "runs.jsonl"
    assert _smoke(path) == 0
    (rec,) = _lines(path)
    assert SCHEMA <= set(rec)
    assert (rec["task"], rec["algo"], rec["seed"], rec["threshold"]) == ("CartPole-v1", "rnql-robust", 0, 475.0)
    assert [f for f, _ in rec["curve"]] == [100, 200] and rec["final_greedy_return"] == rec["curve"][-1][1]
    assert rec["solved"] == (rec["frames_to_solve"] is not None) and rec["wall_s"] > 0
    assert {"command", "commit", "machine"} <= set(rec["meta"]) and rec["meta"]["command"].startswith("rnql-bench run")

    def no_run(*args, **kwargs):
        raise AssertionError("a finished run was run again")

    monkeypatch.setattr(gym_runs, "run_gym", no_run)
    monkeypatch.setattr(gym_runs, "run_gym_batch", no_run)
    capsys.readouterr()
    assert _smoke(path) == 0
    assert "already in" in capsys.readouterr().out
    assert _lines(path) == [rec]


@pytest.mark.integration
def test_the_same_seed_gives_the_same_run():
    a, b = (gym_runs.run_gym("CartPole-v1", "rnql-robust", 3, 150, 50, 50, progress=False) for _ in range(2))
    assert a["curve"] == b["curve"] and a["solved"] == b["solved"]
    assert [f for f, _ in a["curve"]] == [50, 100, 150] or a["solved"]  # an evaluation every 50 frames


@pytest.mark.integration
@pytest.mark.parametrize("algo", ["rnql", "rnql-robust", "bpql", "dqn"])
def test_gym_seeds_run_as_a_batch_and_each_learner_is_its_run_alone(algo):
    batch = gym_runs.run_gym_batch("CartPole-v1", algo, [3, 4], 300, 100, progress=False)
    assert [r["seed"] for r in batch] == [3, 4] and all(SCHEMA <= set(r) for r in batch)
    assert all([f for f, _ in r["curve"]] == [100, 200, 300] for r in batch if not r["solved"])
    alone = gym_runs.run_gym_batch("CartPole-v1", algo, [4], 300, 100, progress=False)[0]
    # learner 4 of the batch computes what it computes alone (the batched learners' guarantee)
    assert alone["curve"] == batch[1]["curve"] and alone["options"]["batched"]
    assert batch[0]["curve"] != batch[1]["curve"]


def _rec(task, seed, algo="rnql"):
    return dict(task=task, algo=algo, seed=seed, solved=False, frames_to_solve=None, final_greedy_return=1.0,
                threshold=475.0, wall_s=1.0, curve=[[100, 1.0]], budget=100)


def test_merge_adds_pieces_without_duplicates(tmp_path):
    one, two = tmp_path / "1.jsonl", tmp_path / "2.jsonl"
    append_record(one, _rec("CartPole-v1", 0))
    for r in (_rec("CartPole-v1", 0), _rec("Acrobot-v1", 0)):
        append_record(two, r)
    assert bench_main(["merge", str(one), str(two), "--records", str(tmp_path / "all.jsonl")]) == 0
    assert [(r["task"], r["seed"]) for r in _lines(tmp_path / "all.jsonl")] == [("CartPole-v1", 0), ("Acrobot-v1", 0)]


def test_a_record_is_one_appended_line_and_a_torn_line_is_skipped_with_a_warning(tmp_path):
    path = tmp_path / "runs.jsonl"
    append_record(path, _rec("CartPole-v1", 0))
    with open(path, "ab") as f:  # a writer killed in the middle of its line
        f.write(b'{"task": "CartPole-v1", "algo": "rn')
    append_record(path, _rec("CartPole-v1", 1))  # starts a fresh line after the torn one
    assert path.read_text().count("\n") == 3
    with pytest.warns(RuntimeWarning, match=r"runs.jsonl: line 2 is not a complete JSON record"):
        runs = records.load_records(path)
    assert [r["seed"] for r in runs] == [0, 1]
    with pytest.warns(RuntimeWarning, match="line 2"):  # a run already there is not appended again
        assert [r["seed"] for r in records.append_records(path, [_rec("CartPole-v1", 1), _rec("CartPole-v1", 2)])] == [0, 1, 2]
    assert path.read_text().count("\n") == 4
    (tmp_path / "list.jsonl").write_text('[{"task": "CartPole-v1", "algo": "rnql", "seed": 0}]\n')
    with pytest.raises(records.BenchError, match="line 1 is not a run record"):
        records.load_records(tmp_path / "list.jsonl")


@pytest.mark.integration
def test_concurrent_writers_append_whole_lines(tmp_path):
    path = tmp_path / "runs.jsonl"
    code = ("import sys; from torchrl_rnql.experiments.jsonlines import append_record\n"
            "for i in range(200): append_record(sys.argv[1], {'task': 'x' * 5000, 'algo': sys.argv[2], 'seed': i})")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(path), f"w{w}"]) for w in range(4)]
    assert [p.wait(timeout=120) for p in procs] == [0] * 4
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no torn or interleaved line
        runs = read_records(path)
    assert len(runs) == 800 and {(r["algo"], r["seed"]) for r in runs} == {(f"w{w}", i) for w in range(4) for i in range(200)}


@pytest.mark.parametrize("argv, message", [
    (["run", "--tasks", "CartPole-v2", "--algos", "rnql", "--seeds", "0"], "--tasks: unknown ['CartPole-v2']"),
    (["run", "--tasks", "CartPole-v1", "--algos", "ppo", "--seeds", "0"], "--algos: unknown ['ppo']"),
    (["run", "--tasks", "CartPole-v1", "--algos", "rnql"], "required: run.seeds"),
    (["run", "--tasks", "CartPole-v1", "--algos", "rnql", "--seeds", "0", "0"], "--seeds: expected distinct"),
    (["run", "--tasks", "CartPole-v1", "--algos", "rnql", "--seeds", "zero"], 'key "seeds"'),
    (["run", "--tasks", "CartPole-v1", "--algos", "rnql", "--seeds", "0", "--eval_every", "70"], "multiple of"),
    (["run", "--tasks", "CartPole-v1", "--algos", "rnql-robust", "--seeds", "0", "--robust", "sweps=3"],
     "--robust: expected"),
    (["run", "--tasks", "CartPole-v1", "--algos", "rnql-robust", "--seeds", "0", "--robust", "sweeps=three"],
     "--robust sweeps: 'three' is not"),
    (["run", "--tasks", "CartPole-v1", "--algos", "rnql-robust", "--seeds", "0", "--robust", "polyak=0"],
     "--robust: polyak must be in"),
    (["drop", "ppo"], "--algos: unknown ['ppo']"),
    (["run", "--tasks", "CartPole-v1", "--algos", "dqn", "--seeds", "0", "--set", "covariance=shared"], "--set: expected"),
    (["run", "--tasks", "CartPole-v1", "--algos", "rnql", "dqn", "--seeds", "0", "--set", "lr=0.1"],
     "--set lr: not an option of ['rnql']"),
    (["run", "--tasks", "CartPole-v1", "--algos", "rnql", "--seeds", "0", "--set", "covariance=full"], "--set (rnql): "),
    (["run", "--tasks", "CartPole-v1", "--algos", "dqn", "--seeds", "0", "--set", "decay=1.5"], "--set (dqn): "),
    (["run", "--tasks", "RNQL/Avoidance-v0", "--algos", "dqn", "--seeds", "0", "--set", "lr=0.1"],
     "applies to the gym tasks"),
    (["run", "--tasks", "CartPole-v1", "--algos", "dqn", "--seeds", "1000", "--tuned"], "tuning seeds"),
    (["run", "--tasks", "CartPole-v1", "--algos", "dqn", "--seeds", "0", "--tuned", "--set", "lr=0.1"],
     "--tuned and --set"),
    (["run", "--tasks", "CartPole-v1", "--algos", "dqn", "--seeds", "0", "--tuned", "--tuning_dir", "nowhere"],
     "--tuned: CartPole-v1 dqn default: no records"),
    (["report", "--page", "p.md"], "no record file"),
    (["remedies", "--configs", "rnql+magic"], "--configs: unknown ['rnql+magic']"),
    (["robust-remedies", "--env", "Pendulum-v1"], "--env: expected one of"),
    (["frobnicate"], "invalid choice: 'frobnicate'"),
])
@pytest.mark.integration
def test_bad_input_is_one_line_and_exit_2(argv, message, tmp_path):
    code = "import sys; from torchrl_rnql.bench.cli import bench_main; sys.exit(bench_main())"
    proc = subprocess.run([sys.executable, "-c", code, *argv, "--records", str(tmp_path / "x.jsonl")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("rnql-bench: error:")
    assert not (tmp_path / "x.jsonl").exists()


def _synthetic():
    def rec(task, algo, seed, solved, frames, wall, curve, threshold=475.0, budget=25_000, **extra):
        return dict(task=task, algo=algo, seed=seed, solved=solved, frames_to_solve=frames if solved else None,
                    final_greedy_return=curve[-1][1], threshold=threshold, wall_s=wall, curve=curve, budget=budget,
                    meta=dict(command="rnql-bench run --synthetic", commit="abc", machine="test box"),
                    **extra)

    runs = [rec("CartPole-v1", "rnql-robust", s, True, 2000 + 1000 * s, 2.0 + s, [[1000, 100.0], [2000 + 1000 * s, 480.0]])
            for s in range(19)]
    runs.append(rec("CartPole-v1", "rnql-robust", 19, False, None, 30.0, [[1000, 50.0], [25_000, 300.0]]))
    runs += [rec("CartPole-v1", "sb3-dqn", s, s < 10, 50_000, 60.0, [[50_000, 480.0 if s < 10 else 10.0]],
                 budget=200_000, options=dict(zoo_commit=ZOO_COMMIT))  # the current zoo's (no history label)
             for s in range(20)]
    nav = [dict(start=f"nav_{i}", reached=i != 4) for i in range(1, 5)]
    runs += [rec("RNQL/Navigation-v0:simple", "rnql", s, False, None, 5.0, [[9000, 0.75]], threshold=1.0, runs=nav)
             for s in range(2)]
    return runs


def test_the_report_is_computed_from_the_records(tmp_path):
    runs = _synthetic()
    page = report.write_report(runs, tmp_path / "benchmarks.md", source="synthetic.json")
    text = page.read_text()
    # CartPole: 19/20 solved, median frames of the solved 2000..20000 = 11000, median wall of 2..20 and 30
    assert "| rnql-robust | 20 | 19/20 | 11,000 | 11.5 |" in text
    assert "| sb3-dqn | 20 | 10/20 | 50,000 | 60.0 |" in text
    assert "| rnql | 2 (smoke) | 0/2 |" in text
    assert (tmp_path / "figures" / "benchmarks" / "CartPole-v1.png").is_file()
    assert "rnql-bench run --synthetic" in text and "test box" in text and "`abc`" in text
    by = {(t["target"].split(":")[0], t["algo"]): t for t in report.targets(runs)}
    cart = by[("CartPole-v1", "rnql-robust")]
    assert cart["result"] == "19/20" and cart["status"] == "met"
    assert by[("CartPole-v1", "sb3-dqn")]["status"] == "missed"  # 0 of its runs within 25k frames
    nav = by[("Navigation", "rnql")]
    assert nav["result"] == "6/8 = 75.0%" and nav["status"].startswith("missed (smoke") and "-20.0 points" in nav["margin"]
    versus = by[("CartPole-v1", "rnql-robust vs sb3-dqn")]
    # success 95% >= 50%, mean wall (sum 2..20 = 209, + 30) / 20 = 11.95 s vs 60 s: ratio 0.20 <= 1/3
    assert versus["status"] == "met" and "wall ratio 0.20" in versus["margin"]
    assert "| CartPole-v1: >= 19/20 solved within 25k frames | rnql-robust | 19/20 | met |" in text


def test_curve_band_keeps_a_stopped_runs_last_value():
    xs, mean, lo, hi = report.curve_band([{"curve": [[1, 0.0], [2, 10.0]]}, {"curve": [[1, 2.0]]}])
    assert xs == [1, 2] and mean == [1.0, 6.0] and lo[0] < 1.0 < hi[0]


# ---------------------------------------------------------------------------- rnql-swap-dqn --preset
def test_swap_runs_the_robust_preset(tmp_path, capsys):
    from torchrl_rnql.experiments.cli import swap_main

    assert swap_main(["--algo", "rnql", "--preset", "robust", "--total_frames", "300", "--eval_episodes", "1",
                      "--device", "cpu", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["preset"] == "robust" and result["frames_per_batch"] == 50 and result["frames"] == 300


@pytest.mark.parametrize("argv, message", [
    (["--algo", "rnql", "--preset", "robustt"], 'key "preset"'),
    (["--algo", "dqn", "--preset", "robust"], "'robust' is a preset of rnql"),
])
def test_a_bad_preset_is_one_line(argv, message, tmp_path, capsys):
    from torchrl_rnql.experiments.cli import swap_main

    with pytest.raises(SystemExit) as exit_:
        swap_main([*argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and message in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


@pytest.mark.integration
def test_set_changes_an_option_and_the_record_says_which():
    (rec,) = gym_runs.run_gym_batch("CartPole-v1", "dqn", [3], 200, 100, progress=False, overrides={"lr": 3e-4, "decay": 0.9995})
    assert rec["options"]["lr"] == 3e-4 and rec["options"]["boltzmann"]["decay"] == 0.9995
    assert rec["options"]["changed"] == ["decay", "lr"]
    (base,) = gym_runs.run_gym_batch("CartPole-v1", "dqn", [3], 200, 100, progress=False)
    assert base["options"]["lr"] == 1e-3 and base["options"]["changed"] == []


def _cells(root, algo, outcomes):
    """Write a cell per configuration: outcomes[name] = list of frames_to_solve (None: unsolved) per seed."""
    for name, frames in outcomes.items():
        over = tuning.GRIDS["Acrobot-v1"][algo][name]
        opts = dict(lr=1e-3, boltzmann=dict(decay=0.999), changed=sorted(over))
        for k, v in over.items():
            (opts["boltzmann"] if k == "decay" else opts)[k] = v
        recs = [dict(task="Acrobot-v1", algo=algo, seed=s, solved=f is not None, frames_to_solve=f,
                     final_greedy_return=500.0 if f else 100.0, wall_s=1.0, options=opts)
                for s, f in zip(tuning.TUNING_SEEDS, frames)]
        tuning.cell_path("Acrobot-v1", algo, name, root).write_text("".join(json.dumps(r) + "\n" for r in recs))


def test_tuning_chooses_by_solved_then_frames_and_the_defaults_win_a_tie(tmp_path):
    n = [None] * 5
    _cells(tmp_path, "dqn", {"default": [1000, None, None, None, None], "lr3e-4": [9000, 9000, None, None, None],
                                     "decay0.9995": [5000, 5000, None, None, None], "lr3e-4_decay0.9995": n})
    assert tuning.choose("Acrobot-v1", "dqn", tmp_path) == ("decay0.9995", {"decay": 0.9995})
    _cells(tmp_path, "dqn", {"decay0.9995": [1000, None, None, None, None]})
    assert tuning.choose("Acrobot-v1", "dqn", tmp_path)[0] == "lr3e-4"  # 2 solved beat 1
    _cells(tmp_path, "dqn", {"default": n, "lr3e-4": n, "decay0.9995": n})
    assert tuning.choose("Acrobot-v1", "dqn", tmp_path)[0] == "default"  # a full tie: the defaults
    assert "**chosen**" in tuning.table(tmp_path)


def test_tuning_refuses_incomplete_or_mislabelled_cells(tmp_path):
    _cells(tmp_path, "dqn", {"default": [None] * 5, "lr3e-4": [None] * 5, "decay0.9995": [None] * 5})
    with pytest.raises(tuning.TuningError, match="no records"):
        tuning.choose("Acrobot-v1", "dqn", tmp_path)
    _cells(tmp_path, "dqn", {"lr3e-4_decay0.9995": [None] * 4})
    with pytest.raises(tuning.TuningError, match="expected the tuning seeds"):
        tuning.choose("Acrobot-v1", "dqn", tmp_path)
    path = tuning.cell_path("Acrobot-v1", "dqn", "lr3e-4", tmp_path)
    recs = _lines(path)
    recs[0]["options"]["lr"] = 1e-3  # the file says lr3e-4, the run did not
    path.write_text("".join(json.dumps(r) + "\n" for r in recs))
    _cells(tmp_path, "dqn", {"lr3e-4_decay0.9995": [None] * 5})
    with pytest.raises(tuning.TuningError, match="expected Acrobot-v1 dqn with"):
        tuning.choose("Acrobot-v1", "dqn", tmp_path)


@pytest.mark.integration
@pytest.mark.parametrize("algo", ["sb3-dqn", "sb3-ppo"])
def test_sb3_on_the_robot_tasks_saves_a_module_that_acts_as_sb3(tmp_path, algo):
    pytest.importorskip("stable_baselines3")
    import torch

    from torchrl_rnql.bench import sb3
    from torchrl_rnql.evaluation import GreedyQPolicy
    from torchrl_rnql.experiments.checkpoints import load_module
    from torchrl_rnql.experiments.protocol import _train_config

    proto = robot_runs.robot_protocol(300, 200)
    trial = sb3.train_sb3("avoidance", 0, proto, tmp_path, algo=algo)
    # a stop-rule check at the first step count >= each multiple of check_every = 250 (300 steps in all;
    # sb3-ppo steps its 8 environments together and trains whole rollouts of 256 steps: 256, 504 of 512)
    assert [s for s, _ in trial["learning_curve"]] == ([250] if algo == "sb3-dqn" else [256, 504])
    assert trial["train_steps"] <= 300 if algo == "sb3-dqn" else trial["train_steps"] == 512  # whole rollouts
    net, ckpt = load_module(tmp_path / trial["checkpoint"], task="avoidance")
    assert ckpt["source"] == "stable-baselines3" and ckpt["algo"] == "dqn" and trial["checkpoint"].startswith(algo)
    obs = torch.rand(64, net.in_features) * 100
    policy = GreedyQPolicy(net)
    assert (policy.actions(obs.numpy()) == net(obs).argmax(-1).numpy()).mean() > 0.95
    from stable_baselines3 import DQN, PPO

    import rnql_envs  # noqa: F401  (registers the tasks)
    import gymnasium as gym

    env = gym.make("RNQL/Avoidance-v0")
    with torch.no_grad():
        if algo == "sb3-dqn":
            model = DQN("MlpPolicy", env, seed=1, device="cpu",
                        **sb3.sb3_options(_train_config("avoidance", "dqn", 0, proto)))
            assert torch.equal(sb3.to_mlp(model)(obs), model.q_net(obs))  # SB3's Q-values, exactly
        else:
            model = PPO("MlpPolicy", env, seed=1, device="cpu")
            logits = model.policy.action_net(model.policy.mlp_extractor.forward_actor(obs))
            assert torch.equal(sb3.to_mlp(model)(obs), logits)  # SB3's action logits, exactly
            assert torch.equal(logits.argmax(-1), model.policy.get_distribution(obs).distribution.probs.argmax(-1))
    again = sb3.train_sb3("avoidance", 0, proto, tmp_path / "again", algo=algo)
    assert again["learning_curve"] == trial["learning_curve"]  # the same seed, the same run


@pytest.mark.integration
def test_a_missing_sb3_is_one_line_naming_the_extra(tmp_path):
    code = ("import sys; sys.modules['stable_baselines3'] = None\n"  # as if not installed
            "from torchrl_rnql.bench.cli import bench_main; sys.exit(bench_main())")
    proc = subprocess.run([sys.executable, "-c", code, "run", "--tasks", "CartPole-v1", "--algos", "sb3-dqn", "--seeds",
                           "0", "--records", str(tmp_path / "x.jsonl")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "pip install 'torchrl-rnql[bench]'" in proc.stderr and not (tmp_path / "x.jsonl").exists()


def test_drop_removes_an_algorithms_records_on_the_given_tasks_only(tmp_path):
    path = tmp_path / "runs.jsonl"
    for t in ("CartPole-v1", "Acrobot-v1"):
        for a in ("dqn", "rnql"):
            append_record(path, dict(task=t, algo=a, seed=0))
    left = records.drop_records(path, ["dqn"], ["CartPole-v1"])
    assert [(r["task"], r["algo"]) for r in left] == [("CartPole-v1", "rnql"), ("Acrobot-v1", "dqn"),
                                                      ("Acrobot-v1", "rnql")]
    assert _lines(path) == left
    assert bench_main(["drop", "dqn", "--records", str(path)]) == 0
    assert [r["algo"] for r in _lines(path)] == ["rnql", "rnql"]
    # --protocol: only one protocol's records (a record without the field is v1)
    append_record(path, dict(task="CartPole-v1", algo="rnql", seed=0, protocol="v2"))
    assert bench_main(["drop", "rnql", "--records", str(path), "--tasks", "CartPole-v1", "--protocol", "v1"]) == 0
    assert [(r["task"], r.get("protocol")) for r in _lines(path)] == [("Acrobot-v1", None), ("CartPole-v1", "v2")]
    before = path.read_bytes()
    with pytest.raises(SystemExit) as info:
        bench_main(["drop", "rnql", "--records", str(path), "--protocol", "v3"])
    assert info.value.code == 2
    assert path.read_bytes() == before


def test_robust_tuning_table_sums_up_a_robot_configuration(tmp_path, capsys):
    nav = [dict(reached=True, collision=False), dict(reached=False, collision=True), dict(reached=False, collision=False)]
    recs = [dict(file="robot_x", task="RNQL/Avoidance-v0", solved=s) for s in (True, False)]
    recs += [dict(file="robot_x", task="RNQL/GoalSeeking-v0", solved=True),
             dict(file="robot_x", task="RNQL/Navigation-v0:maze", solved=False, runs=nav)]
    assert tuning.robot_rows(recs)[-1] == "| `robot_x` | 1/2 | 1/1 | 1/3 | 1 | 1 |"
    assert tuning.robot_rows([dict(file="c", task="CartPole-v1", solved=True)]) == []
    path = tmp_path / "cartpole_L9.jsonl"
    for seed, solved in ((1000, True), (1001, False)):
        append_record(path, dict(_rec("CartPole-v1", seed, "rnql-robust"), solved=solved,
                                 frames_to_solve=2000 if solved else None, options=dict(changed=["num_hidden"], num_hidden=9)))
    assert bench_main(["robust-table", str(path)]) == 0
    assert "| CartPole-v1 | `cartpole_L9`: num_hidden=9 | 1000-1001 | 1/2 | 2,000 | 1 | 1, 1 |" in capsys.readouterr().out
    append_record(path, _rec("CartPole-v1", 3, "rnql-robust"))
    with pytest.raises(tuning.TuningError, match="reported seed"):
        tuning.robust_table([path])


@pytest.mark.integration
def test_robot_records_carry_their_batch_and_navigation_sums_both(tmp_path):
    path = tmp_path / "runs.jsonl"
    assert bench_main(["run", "--tasks", "RNQL/Navigation-v0:simple", "--algos", "rnql", "--seeds", "0", "1", "--frames",
                       "300", "--success_steps", "100", "--records", str(path), "--progress", "false"]) == 0
    by = {(r["task"], r["seed"]): r for r in _lines(path)}
    avoid, goal = by[("RNQL/Avoidance-v0", 1)], by[("RNQL/GoalSeeking-v0", 1)]
    assert avoid["batch"]["seeds"] == [0, 1]
    assert avoid["batch"]["wall_s"] == max(by[("RNQL/Avoidance-v0", s)]["wall_s"] for s in (0, 1))
    nav = by[("RNQL/Navigation-v0:simple", 0)]
    assert nav["batch"]["wall_s"] == pytest.approx(avoid["batch"]["wall_s"] + goal["batch"]["wall_s"])
    assert (tmp_path / "runs_modules").is_dir()


def test_the_bench_is_the_top_layer_and_its_command_answers_before_torch():
    code = "import sys, torchrl_rnql.bench.cli; print(' '.join(sorted(m.split('.')[0] for m in sys.modules)))"
    loaded = set(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split())
    assert not loaded & {"torch", "torchrl", "gymnasium", "pymunk", "stable_baselines3"}
    import pathlib

    import torchrl_rnql

    package = pathlib.Path(torchrl_rnql.__file__).parent
    below = [p for p in package.rglob("*.py") if "bench" not in p.relative_to(package).parts]
    assert below and not [p.name for p in below if "torchrl_rnql.bench" in p.read_text()]


@pytest.mark.integration
@pytest.mark.parametrize("command, config", [("remedies", "rnql+norm"), ("robust-remedies", "sweeps1")])
def test_the_remedy_studies_append_a_record_per_run_and_summarize_them(command, config, tmp_path, capsys):
    path = tmp_path / "study.jsonl"
    assert bench_main([command, "--configs", config, "--seeds", "0", "--frames", "200", "--eval_every", "100",
                       *(["--frames_per_batch", "50"] if command == "robust-remedies" else []),
                       "--records", str(path)]) == 0
    (run,) = _lines(path)
    assert run["config"] == config and run["seed"] == 0 and [f for f, _ in run["evals"]] in ([100, 200], [100])
    capsys.readouterr()
    assert bench_main([command, "--summarize", "--records", str(path)]) == 0
    assert f"| {config} |" in capsys.readouterr().out


def test_tune_runs_each_configuration_of_the_grid_as_one_batch_of_the_tuning_seeds(tmp_path, monkeypatch):
    from torchrl_rnql.bench import suite

    calls = []
    monkeypatch.setattr(suite, "run_suite", lambda options, argv=None: calls.append(options))
    tuning.run(["Acrobot-v1"], ["dqn"], tmp_path, progress=False)
    assert [c.records for c in calls] == [str(tuning.cell_path("Acrobot-v1", "dqn", n, tmp_path))
                                          for n in tuning.GRIDS["Acrobot-v1"]["dqn"]]
    assert [c.overrides for c in calls] == list(tuning.GRIDS["Acrobot-v1"]["dqn"].values())
    assert all(c.seeds == list(tuning.TUNING_SEEDS) and c.eval_every == 2000 and c.algos == ["dqn"] for c in calls)


def test_a_batch_recorded_without_its_batch_field_counts_once_at_its_longest_learner():
    from torchrl_rnql.bench.report import run_wall

    m = dict(command="rnql-bench run --tasks MountainCar-v0 --algos dqn", commit="abc")
    batched = [dict(task="MountainCar-v0", algo="dqn", seed=s, wall_s=w, options=dict(batched=True), meta=m)
               for s, w in ((0, 10.0), (1, 30.0), (2, 30.0))]  # learner 0 solved early: the batch ran 30 s
    assert run_wall(batched) == pytest.approx(10.0)  # 30 s for three runs, not their 70 s
    per_seed = [dict(task="MountainCar-v0", algo="dqn", seed=3, wall_s=50.0, options={}, meta=m)]  # a run alone
    assert run_wall(batched + per_seed) == pytest.approx((30.0 + 50.0) / 4)
    other = dict(batched[0], seed=4, meta=dict(m, commit="def"))  # another command or commit: another batch
    assert run_wall(batched + [other]) == pytest.approx((30.0 + 10.0) / 4)
