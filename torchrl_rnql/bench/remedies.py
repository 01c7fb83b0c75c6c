"""Two early studies on the gym tasks, kept runnable: RNQL's stabilising remedies against BPQL and DQN
on CartPole-v1 (docs/performance.md; ``rnql-bench remedies``) and the robust preset with each remedy
on and off (docs/robust.md, "Measurements"; ``rnql-bench robust-remedies``).

Remedies: one run = one (config, seed): a TorchRL ``Collector`` with ``frames_per_batch=1`` feeds the
learner transition by transition, up to ``frames`` frames. Robust: a ``Collector(frames_per_batch=50)``
feeds every batch to ``learner.updater.step(batch)``; a config is the preset
(``make_learner("rnql", ..., preset="robust")``) with fields changed; ``rls`` replaces the refits by the
paper's recursive least squares (:class:`~torchrl_rnql.OSELMUpdater`, per-action P, LSQI start). In both,
every ``eval_every`` frames the frozen greedy policy plays
:func:`~torchrl_rnql.bench.gym_runs.greedy_mean`'s 10 episodes (not in the training wall time); a run
is *solved* at the first evaluation that reaches the threshold (CartPole-v1: 475, Acrobot-v1: -100)
and stops there. Each run is one record appended to a JSON Lines file.
"""
from __future__ import annotations

import statistics
import time
from collections import defaultdict
from dataclasses import asdict, dataclass

import torch

from torchrl_rnql.bench.gym_runs import collector_run, greedy_mean, net_act
from torchrl_rnql.bench.tasks import THRESHOLDS

# CartPole's observation scale: cart position, cart velocity, pole angle, pole angular velocity.
# Dividing by these maps the states that matter to about [-1, 1] (normalised inputs, as ELM expects).
OBS_SCALE = torch.tensor([2.4, 3.0, 0.21, 3.0])


@dataclass
class Config:
    name: str
    algo: str  # rnql | bpql | dqn
    num_hidden: int = 100
    normalize: bool = False
    target_update: int = 0  # hard target update every N frames (0: no target network)
    forgetting: float = 1.0
    replay_batch: int = 0  # RNQL/DQN: sample a chunk of this size from replay (0: online)
    replay_every: int = 1  # frames between replay updates
    init_samples: int = 100
    alpha: float = 1.0
    lr: float = 0.05  # BPQL (SGD) / DQN (Adam)
    gamma: float = 0.99
    covariance: str = "shared"  # RNQL: "shared" P or one P per action ("per_action")
    hidden_scale: float = 1.0  # OSELMQNet: hidden weights/biases drawn from U[-scale, scale]
    activation: str = "sigmoid"
    max_trace: float | None = None  # RLS bounded forgetting cap (None: the default 100 trace(P0))
    fail_reward: bool = False  # learn from r = -1 on termination, 0 otherwise (evaluation: true return)


CONFIGS = {
    c.name: c
    for c in [
        Config("rnql", "rnql"),
        Config("rnql+norm", "rnql", normalize=True),
        Config("rnql+target", "rnql", target_update=500),
        Config("rnql+forget", "rnql", forgetting=0.9995),
        Config("rnql+replay", "rnql", replay_batch=32, replay_every=4),
        Config(
            "rnql+all", "rnql", normalize=True, target_update=500, forgetting=0.9995,
            replay_batch=32, replay_every=4,
        ),
        Config("rnql+peraction", "rnql", covariance="per_action"),
        Config("rnql+scale", "rnql", normalize=True, hidden_scale=4.0),
        Config("rnql+peraction+scale", "rnql", covariance="per_action", normalize=True, hidden_scale=4.0),
        Config(
            "rnql+peraction+scale+target", "rnql", covariance="per_action", normalize=True,
            hidden_scale=4.0, target_update=500,
        ),
        Config(
            "rnql+peraction+scale+tanh", "rnql", covariance="per_action", normalize=True,
            hidden_scale=4.0, activation="tanh",
        ),
        Config(
            "rnql+peraction+scale+L200", "rnql", covariance="per_action", normalize=True,
            hidden_scale=4.0, num_hidden=200,
        ),
        Config(
            "rnql+peraction+scale+forget", "rnql", covariance="per_action", normalize=True,
            hidden_scale=4.0, forgetting=0.999,
        ),
        Config(
            "rnql+peraction+scale+replay", "rnql", covariance="per_action", normalize=True,
            hidden_scale=4.0, replay_batch=32, replay_every=4,
        ),
        Config("rnql+peraction+scale+gamma0.95", "rnql", covariance="per_action", normalize=True, hidden_scale=4.0, gamma=0.95),
        Config("rnql+peraction+scale+failreward", "rnql", covariance="per_action", normalize=True, hidden_scale=4.0, fail_reward=True),
        Config(
            "rnql+peraction+scale+forget+nocap", "rnql", covariance="per_action", normalize=True, hidden_scale=4.0, forgetting=0.999, max_trace=1e12,
        ),
        Config(
            "rnql+peraction+scale+failreward+forget", "rnql", covariance="per_action", normalize=True,
            hidden_scale=4.0, fail_reward=True, forgetting=0.999,
        ),
        Config("rnql+failreward", "rnql", fail_reward=True),
        Config("rnql+peraction+failreward", "rnql", covariance="per_action", fail_reward=True),
        Config("rnql+scale+failreward", "rnql", normalize=True, hidden_scale=4.0, fail_reward=True),
        Config("bpql", "bpql", lr=0.05),
        Config("dqn", "dqn", normalize=False, target_update=500, replay_batch=64, lr=1e-3),
        Config("bpql+failreward", "bpql", lr=0.05, fail_reward=True),
        Config(
            "dqn+failreward", "dqn", normalize=False, target_update=500, replay_batch=64, lr=1e-3,
            fail_reward=True,
        ),
    ]
}


def make_env(cfg: Config, seed: int):
    import torch
    from torchrl.envs import GymEnv, ObservationNorm, TransformedEnv

    env = GymEnv("CartPole-v1")
    if cfg.normalize:
        env = TransformedEnv(
            env, ObservationNorm(loc=torch.zeros(4), scale=1.0 / OBS_SCALE, in_keys=["observation"])
        )
    env.set_seed(seed)
    return env


def run_remedy(cfg: Config, seed: int, frames: int, eval_every: int) -> dict:
    """One (config, seed) of the remedies study: a Collector of one frame per batch, every frame to the updater."""
    import torch
    from tensordict.nn import TensorDictSequential
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.modules import EGreedyModule
    from torchrl.objectives import HardUpdate

    from torchrl_rnql import BoltzmannModule, make_learner

    torch.manual_seed(seed)
    env = make_env(cfg, seed)
    spec = env.action_spec
    # -- one factory builds every learner; only the exploration differs -----------------------------
    learner = make_learner(
        cfg.algo, 4, spec, num_hidden=cfg.num_hidden, seed=seed, activation=cfg.activation,
        hidden_scale=cfg.hidden_scale, gamma=cfg.gamma, delay_value=cfg.algo == "dqn" or cfg.target_update > 0,
        init_samples=cfg.init_samples, alpha=cfg.alpha, forgetting=cfg.forgetting, covariance=cfg.covariance,
        max_trace=cfg.max_trace, chunk_size=None, lr=cfg.lr, max_grad_norm=10,
    )
    net, actor, loss, updater = learner.net, learner.actor, learner.loss, learner.updater
    if cfg.algo == "dqn":
        exploration = EGreedyModule(spec, eps_init=1.0, eps_end=0.05, annealing_num_steps=10_000)
    else:
        exploration = BoltzmannModule(spec, temperature=1.0, temperature_min=0.02, decay=0.999)
    target = HardUpdate(loss, value_network_update_interval=cfg.target_update) if cfg.target_update else None
    policy = TensorDictSequential(actor, exploration)
    replay = ReplayBuffer(storage=LazyTensorStorage(50_000), batch_size=max(cfg.replay_batch, 1))
    learning_starts = 1000 if cfg.algo == "dqn" else 0

    collector = Collector(env, policy, frames_per_batch=1, total_frames=frames)
    train_time, solved_at, evals, diverged = 0.0, None, [], False
    t0 = time.perf_counter()
    try:
        for i, batch in enumerate(collector):
            frame = i + 1
            if cfg.fail_reward:
                batch["next", "reward"] = -batch["next", "terminated"].to(batch["next", "reward"].dtype)
            if cfg.replay_batch:
                replay.extend(batch)
                if cfg.algo == "rnql" and not updater.initialized:
                    updater.step(batch)  # the initial chunk comes straight from the collector
                elif frame >= learning_starts and frame % cfg.replay_every == 0:
                    updater.step(replay.sample())
            else:
                updater.step(batch)
            exploration.step(1)
            if target is not None:
                target.step()
            if frame % eval_every == 0:
                train_time += time.perf_counter() - t0
                score = greedy_mean(net_act(net, torch.float32, OBS_SCALE.numpy() if cfg.normalize else None),
                                    "CartPole-v1", seed)
                evals.append((frame, score))
                t0 = time.perf_counter()
                if score >= THRESHOLDS["CartPole-v1"]:
                    solved_at = frame
                    break
    except (ValueError, RuntimeError) as err:
        # A diverged fit: the updater rejects non-finite targets, or the softmax gets NaN Q-values.
        diverged = True
        print(f"{cfg.name} seed {seed}: stopped at frame {len(evals) and evals[-1][0]}+: {err}", flush=True)
    train_time += time.perf_counter() - t0
    collector.shutdown()
    return dict(
        config=cfg.name, seed=seed, frames=frames, solved=solved_at is not None, frames_to_solve=solved_at,
        train_time_s=round(train_time, 2), best_eval=max((s for _, s in evals), default=None),
        evals=evals, diverged=diverged, cfg=asdict(cfg),
    )


def remedies_table(runs: list[dict]) -> str:
    """The table of docs/performance.md's remedies sections, from the records of :func:`run_remedy`."""
    rows = defaultdict(list)
    for r in runs:
        rows[r["config"]].append(r)
    out = [
        "| config | seeds | solved | frames to solve (solved runs) | train wall time per run, s | best greedy mean return |",
        "|---|---|---|---|---|---|",
    ]
    for name in [n for n in CONFIGS if n in rows] + [n for n in rows if n not in CONFIGS]:
        rs = rows[name]
        solved = [r for r in rs if r["solved"]]
        fts = ", ".join(str(r["frames_to_solve"]) for r in solved) or "-"
        wall = statistics.fmean(r["train_time_s"] for r in rs)
        best = ", ".join(f"{r['best_eval']:.0f}" if r["best_eval"] is not None else "-" for r in rs)
        div = sum(r["diverged"] for r in rs)
        out.append(
            f"| {name} | {len(rs)} | {len(solved)}/{len(rs)}{f' ({div} diverged)' if div else ''} | {fts} | {wall:.0f} | {best} |"
        )
    return "\n".join(out)


# ------------------------------------------------------------------ the robust preset, remedy by remedy
ROBUST_TASKS = ("CartPole-v1", "Acrobot-v1")

# config name -> (preset_options overrides; the input scale is the env's unless "input_scale" is given)
ROBUST_CONFIGS: dict[str, dict] = {
    "robust": {},
    "rls": {"_updater": "rls"},            # (a) plain per-action RLS (eq. 15-16), LSQI start, same features
    "rls-between": {"rls_between": True},  # (a) refits + RLS steps between them
    "sweeps1": {"sweeps": 1},              # (a) one sweep per refit
    "sweeps10": {"sweeps": 10},
    "refit500": {"refit_every": 500},
    "refit2000": {"refit_every": 2000},
    "norm-off": {"input_scale": None},     # (b) raw observations
    "hscale1": {"hidden_scale": 1.0},      # hidden weights U[-1, 1] (the paper's draw)
    "L128": {"num_hidden": 128},           # (c)
    "L512": {"num_hidden": 512},
    "boltzmann": {"_explore": "boltzmann"},  # (d) the package's Boltzmann (T 1 -> 0.02, decay 0.999)
    "ridge1e-3": {"ridge": 1e-3},          # (e)
    "ridge0.1": {"ridge": 0.1},
    "ridge10": {"ridge": 10.0},
    "ridge100": {"ridge": 100.0},
    "rls+norm-off": {"_updater": "rls", "input_scale": None},
}


def run_robust_remedy(name: str, seed: int, frames: int, env_name: str, eval_every: int, fpb: int) -> dict:
    """One (config, seed) of the robust study: the preset with :data:`ROBUST_CONFIGS` ``[name]`` changed."""
    import torch
    from torchrl.envs import GymEnv

    from torchrl_rnql import BoltzmannModule, OSELMUpdater, make_learner, robust_exploration
    from torchrl_rnql.robust import INPUT_SCALES

    cfg = dict(ROBUST_CONFIGS[name])
    updater_kind, explore = cfg.pop("_updater", "fitted"), cfg.pop("_explore", "egreedy")
    cfg.setdefault("input_scale", INPUT_SCALES[env_name])
    torch.manual_seed(seed)
    env = GymEnv(env_name)
    env.set_seed(seed)
    spec = env.action_spec
    n_obs = env.observation_spec["observation"].shape[-1]
    learner = make_learner("rnql", n_obs, spec, preset="robust", seed=seed, preset_options=cfg)
    if updater_kind == "rls":  # the paper's recursive least squares on the same network and loss
        learner.updater = OSELMUpdater(learner.loss, init_samples=100, alpha=1.0, covariance="per_action",
                                       chunk_size=None)
    exploration = (BoltzmannModule(spec, temperature=1.0, temperature_min=0.02, decay=0.999)
                   if explore == "boltzmann" else robust_exploration(spec))
    curve, solved_at, _, train, error = collector_run(env, learner, exploration, env_name, seed, frames, eval_every, fpb,
                                                      evaluate_at_budget=False, act=net_act(learner.net, torch.float64))
    evals = [(f, round(score, 1)) for f, score in curve]
    error = None if error is None else error[:200]
    return dict(config=name, env=env_name, seed=seed, frames=frames, solved=solved_at is not None,
                frames_to_solve=solved_at, train_s=round(train, 2), best=max((s for _, s in evals), default=None),
                evals=evals, error=error)


def robust_remedies_table(runs: list[dict]) -> str:
    """The tables of docs/robust.md's "Measurements", from the records of :func:`run_robust_remedy`."""
    rows = ["| config | env | seeds | solved | median frames to solve (solved runs) | train wall s per run "
            "(mean) | best greedy mean per seed |", "|---|---|---|---|---|---|---|"]
    groups: dict[tuple, list] = {}
    for r in runs:
        groups.setdefault((r["config"], r["env"]), []).append(r)
    for (name, env), rs in groups.items():
        solved = [r["frames_to_solve"] for r in rs if r["solved"]]
        med = f"{statistics.median(solved):.0f}" if solved else "-"
        best = ", ".join("-" if r["best"] is None else f"{r['best']:.0f}" for r in rs)
        err = sum(r["error"] is not None for r in rs)
        seeds = ",".join(str(r["seed"]) for r in rs) if len(rs) <= 5 else f"{rs[0]['seed']}-{rs[-1]['seed']}"
        rows.append(f"| {name} | {env} | {seeds} "
                    f"| {len(solved)}/{len(rs)}{f' ({err} errors)' if err else ''} | {med} | "
                    f"{statistics.mean(r['train_s'] for r in rs):.1f} | {best} |")
    return "\n".join(rows)
