"""The suite's SB3 peers (sb3-dqn, sb3-ppo with rl-baselines3-zoo's current settings), the held-out final
score and the v2 protocol section of docs/benchmarks.md (torchrl_rnql.bench; issue 22)."""
import json
import math
import pathlib
import re
import sys

import pytest

from torchrl_rnql.bench import gym_runs, protocol_v2, report, suite, tasks
from torchrl_rnql.bench.records import BenchError

REPO = pathlib.Path(__file__).resolve().parents[1]
DQN_FIELDS = {"n_timesteps", "learning_rate", "batch_size", "buffer_size", "learning_starts", "gamma",
              "target_update_interval", "train_freq", "gradient_steps", "exploration_fraction",
              "exploration_final_eps", "policy_kwargs"}
PPO_FIELDS = {"n_envs", "n_timesteps", "n_steps", "gae_lambda", "gamma", "n_epochs", "ent_coef"}


def test_the_zoo_tables_cover_every_gym_task_at_one_pinned_commit():
    assert re.fullmatch(r"[0-9a-f]{40}", tasks.ZOO_COMMIT) and tasks.ZOO_COMMIT != tasks.ZOO_OLD_COMMIT
    assert "LunarLander-v3" in tasks.GYM_TASKS and tasks.THRESHOLDS["LunarLander-v3"] == 200.0
    for task in tasks.GYM_TASKS:
        assert set(tasks.ZOO_DQN[task]) == DQN_FIELDS, task  # every field of the zoo's entry
        assert PPO_FIELDS <= set(tasks.ZOO_PPO[task]), task
        assert tasks.default_frames(task, "sb3-dqn") == tasks.ZOO_DQN[task]["n_timesteps"]
    assert tasks.default_frames("CartPole-v1", "sb3-ppo") == 100_000
    assert sb3_options("CartPole-v1")["budget_capped_from"] is None
    for task in ("Acrobot-v1", "MountainCar-v0", "LunarLander-v3"):  # the zoo's 1e6, capped
        assert tasks.default_frames(task, "sb3-ppo") == tasks.PPO_FRAME_CAP == 200_000
        assert sb3_options(task)["budget_capped_from"] == tasks.ZOO_PPO[task]["n_timesteps"] > 200_000


def sb3_options(task):
    from torchrl_rnql.bench import sb3

    return sb3.zoo_options(task, "sb3-ppo", tasks.default_frames(task, "sb3-ppo"))


def test_the_thresholds_are_gymnasiums():
    import gymnasium as gym

    for task in tasks.GYM_TASKS:  # the registry only: no Box2D needed for LunarLander-v3's spec
        assert gym.spec(task).reward_threshold == tasks.THRESHOLDS[task], task


def test_every_zoo_entry_builds_its_sb3_model():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import VecNormalize

    from torchrl_rnql.bench import sb3

    for task in ("CartPole-v1", "Acrobot-v1", "MountainCar-v0"):  # LunarLander-v3 needs Box2D
        for algo in ("sb3-dqn", "sb3-ppo"):
            model, act = sb3.zoo_model(task, algo, 0)
            assert model.gamma == tasks.ZOO_ALGOS[algo][task]["gamma"]
            assert act(model.env.reset()[0] * 0) in range(model.action_space.n)
    ppo, _ = sb3.zoo_model("CartPole-v1", "sb3-ppo", 0)
    assert ppo.n_envs == 8 and ppo.n_epochs == 20 and ppo.batch_size == 256
    assert ppo.learning_rate(1.0) == pytest.approx(1e-3) and ppo.learning_rate(0.25) == pytest.approx(2.5e-4)
    assert ppo.clip_range(0.5) == pytest.approx(0.1) and not isinstance(ppo.env, VecNormalize)
    dqn, _ = sb3.zoo_model("Acrobot-v1", "sb3-dqn", 0)
    assert dqn.gradient_steps == -1 and dqn.target_update_interval == 250


def test_ppo_with_normalize_evaluates_on_frozen_training_statistics(monkeypatch):
    pytest.importorskip("stable_baselines3")
    import numpy as np
    from stable_baselines3.common.vec_env import VecNormalize

    from torchrl_rnql.bench import sb3

    model, act = sb3.zoo_model("MountainCar-v0", "sb3-ppo", 0)
    norm = model.get_vec_normalize_env()
    assert isinstance(norm, VecNormalize) and norm.gamma == 0.99 and model.n_envs == 16
    model.learn(512)  # two rollouts of 16 x 16: the statistics move off their start
    count, mean = norm.obs_rms.count, norm.obs_rms.mean.copy()
    seen = []
    monkeypatch.setattr(model, "predict", lambda obs, deterministic: (seen.append(obs) or 0, None))
    raw = np.array([-0.5, 0.01], dtype=np.float32)
    act(raw)
    assert np.allclose(seen[-1], norm.normalize_obs(raw)) and not np.allclose(seen[-1], raw)
    gym_runs.greedy_mean(act, "MountainCar-v0", 0, episodes=1)
    assert norm.obs_rms.count == count and np.array_equal(norm.obs_rms.mean, mean)  # evaluation left them


def _run(tmp_path, algo, frames, eval_every):
    from torchrl_rnql.bench.cli import bench_main

    path = tmp_path / "runs.jsonl"
    assert bench_main(["run", "--tasks", "CartPole-v1", "--algos", algo, "--seeds", "0", "--frames", str(frames),
                       "--eval_every", str(eval_every), "--records", str(path), "--progress", "false"]) == 0
    (rec,) = [json.loads(line) for line in path.read_text().splitlines()]
    assert (rec["task"], rec["algo"], rec["budget"]) == ("CartPole-v1", algo, frames)
    assert rec["options"]["zoo_commit"] == tasks.ZOO_COMMIT
    assert rec["options"]["budget_capped_from"] == tasks.ZOO_ALGOS[algo]["CartPole-v1"]["n_timesteps"]
    assert math.isfinite(rec["final_score"]) and rec["final_greedy_return"] == rec["curve"][-1][1]
    assert rec["wall_s"] > 0 and rec["meta"]["command"].startswith("rnql-bench run")
    return rec


@pytest.mark.integration
def test_a_tiny_sb3_ppo_run_through_the_suite_records_the_zoo(tmp_path):
    pytest.importorskip("stable_baselines3")
    rec = _run(tmp_path, "sb3-ppo", 2048, 900)
    # 8 envs: 8 frames a step; an evaluation at the first step past each multiple of 900, then at the end
    assert rec["frames"] == 2048 and [f for f, _ in rec["curve"]] == [904, 1800, 2048]
    entry = {k: v for k, v in rec["options"].items() if k not in ("zoo_commit", "budget_capped_from")}
    assert entry == tasks.ZOO_PPO["CartPole-v1"]  # the hyperparameters it ran, as the zoo writes them


@pytest.mark.integration
def test_a_tiny_sb3_dqn_run_through_the_suite_records_the_zoo(tmp_path):
    pytest.importorskip("stable_baselines3")
    rec = _run(tmp_path, "sb3-dqn", 1500, 500)
    # whole rollouts of train_freq = 256 steps: 6 of them, the last one ends at 1536
    assert rec["frames"] == 1536 and [f for f, _ in rec["curve"]] == [500, 1000, 1536]
    assert rec["options"]["learning_rate"] == 2.3e-3 and rec["options"]["policy_kwargs"] == {"net_arch": [256, 256]}


def test_final_score_plays_20_held_out_episodes_on_seeds_no_evaluation_uses(monkeypatch):
    import torchrl_rnql.evaluation as evaluation

    played = []

    class Rollout:
        total_reward = 1.0

    monkeypatch.setattr(evaluation, "greedy_rollout", lambda env, act, max_steps, seed: played.append(seed) or Rollout)
    assert gym_runs.greedy_mean(None, "CartPole-v1", 2000) == 1.0
    assert played == protocol_v2.eval_reset_seeds(2000) == list(range(210_000, 210_010))
    played.clear()
    assert gym_runs.final_score(None, "CartPole-v1", 2000) == 1.0
    assert played == protocol_v2.final_reset_seeds(2000) == list(range(210_050, 210_070))
    seeds = protocol_v2.REPORTED_SEEDS + protocol_v2.TUNING_SEEDS
    in_training = {x for s in seeds for x in protocol_v2.eval_reset_seeds(s)}
    held_out = {x for s in seeds for x in protocol_v2.final_reset_seeds(s)}
    assert len(held_out) == 20 * len(seeds) and not in_training & held_out
    with pytest.raises(ValueError, match="beyond the run's block"):
        gym_runs.reset_seeds(0, 60, offset=50)


def test_lunar_lander_without_box2d_is_refused_in_one_line(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "Box2D", None)  # as if not installed
    options = suite.SuiteOptions(tasks=["LunarLander-v3"], algos=["dqn"], seeds=[0], records=str(tmp_path / "x.jsonl"))
    with pytest.raises(BenchError, match=r"^LunarLander-v3 needs Box2D, in the bench extra"):
        suite.check(options)


def test_the_report_labels_records_of_the_old_zoo_settings_as_history(tmp_path):
    def rec(task, algo, seed, **extra):
        return dict(task=task, algo=algo, seed=seed, solved=False, frames_to_solve=None, final_greedy_return=10.0,
                    threshold=475.0, wall_s=1.0, curve=[[1000, 10.0]], budget=50_000, **extra)

    runs = [rec("CartPole-v1", "sb3-dqn", 0), rec("CartPole-v1", "sb3-dqn", 1, options=dict(zoo_commit=tasks.ZOO_COMMIT)),
            rec("RNQL/Avoidance-v0", "sb3-dqn", 0), rec("CartPole-v1", "rnql-robust", 0)]
    rows = report.task_rows("CartPole-v1", report.by_cell(runs)["CartPole-v1"])
    assert [r.split(" | ")[0] for r in rows if "sb3-dqn" in r] == [
        "| sb3-dqn", "| sb3-dqn (zoo 019107e (June 2020 settings), history)"]
    assert "| sb3-ppo | 0 | not run |" in "\n".join(rows)
    robot = report.task_rows("RNQL/Avoidance-v0", report.by_cell(runs)["RNQL/Avoidance-v0"])
    assert any(r.startswith("| sb3-dqn | 1 (smoke)") for r in robot)
    assert any(r.startswith("| sb3-ppo | 0 | not run |") for r in robot)
    versus = [t["algo"] for t in report.targets(runs) if "vs" in t["algo"]]
    assert versus == ["rnql-robust vs sb3-dqn", f"rnql-robust vs sb3-dqn ({report.HISTORY_ZOO})"]
    text = report.write_report(runs, tmp_path / "page.md", source="x.jsonl").read_text()
    assert f"blob/{tasks.ZOO_COMMIT}/hyperparams/dqn.yml" in text and "## Suite v2 protocol" in text


def test_the_docs_page_states_the_v2_protocol_before_the_history():
    from torchrl_rnql.bench.records import load_records

    page = (REPO / "docs" / "benchmarks.md").read_text()
    records = load_records(REPO / "benchmarks" / "results" / "suite.jsonl")  # the page's records
    section = "\n".join(protocol_v2.section(sum(r.get("protocol") == "v2" for r in records)))
    assert section in page, "docs/benchmarks.md is stale: rnql-bench report --records ... --page docs/benchmarks.md"
    assert page.index(section) < page.index("## How the runs were made") < page.index("## CartPole-v1")
    assert "2000-2019" in section and "1000-1009" in section and tasks.ZOO_COMMIT in section
