"""Robust RNQL on CartPole-v1 (and Acrobot-v1): the preset and each remedy, on and off (docs/robust.md).

One run = one (config, seed): a plain TorchRL loop, ``Collector(frames_per_batch=50)`` feeding every
collected batch to ``learner.updater.step(batch)``, up to ``--frames`` frames. Every
``--eval-every`` frames the greedy policy plays 10 episodes (a lean gymnasium loop, not counted in
the training wall time); the run is *solved* at the first evaluation whose mean return reaches the
threshold (CartPole-v1: 475, Acrobot-v1: -100) and stops there. The learner sees the task's own
reward. A config is the preset (``make_learner("rnql", ..., preset="robust")``) with one or more
fields changed; ``rls`` replaces the refits by the paper's recursive least squares
(:class:`~torchrl_rnql.OSELMUpdater`, per-action P, LSQI start) on the same features.

    python benchmarks/robust_cartpole.py --configs robust rls norm-off --seeds 1000 1001 1002 \
        --frames 25000 --json robust_tune.json
    python benchmarks/robust_cartpole.py --summarize robust_tune.json
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import gymnasium as gym
import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import GymEnv

from torchrl_rnql import BoltzmannModule, OSELMUpdater, make_learner, robust_exploration
from torchrl_rnql.robust import INPUT_SCALES

THRESHOLD = {"CartPole-v1": 475.0, "Acrobot-v1": -100.0}

# config name -> (preset_options overrides; the input scale is the env's unless "input_scale" is given)
CONFIGS: dict[str, dict] = {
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


def greedy_return(net: torch.nn.Module, env_name: str, seed: int, episodes: int = 10) -> float:
    """Mean undiscounted return of the greedy policy over ``episodes`` episodes (raw observations)."""
    env = gym.make(env_name)
    total = 0.0
    with torch.no_grad():
        for ep in range(episodes):
            obs, _ = env.reset(seed=10_000 + 100 * seed + ep)
            done = False
            while not done:
                action = int(net(torch.as_tensor(obs, dtype=torch.float64)).argmax())
                obs, r, term, trunc, _ = env.step(action)
                total += float(r)
                done = term or trunc
    env.close()
    return total / episodes


def run(name: str, seed: int, frames: int, env_name: str, eval_every: int, fpb: int) -> dict:
    cfg = dict(CONFIGS[name])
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
    collector = Collector(env, TensorDictSequential(learner.actor, exploration), frames_per_batch=fpb,
                          total_frames=frames, auto_register_policy_transforms=False)
    threshold = THRESHOLD[env_name]
    train, evals, solved_at, frame, error = 0.0, [], None, 0, None
    t0 = time.perf_counter()
    try:
        for batch in collector:
            frame += batch.numel()
            learner.updater.step(batch)
            exploration.step(batch.numel())
            if frame % eval_every == 0:
                train += time.perf_counter() - t0
                score = greedy_return(learner.net, env_name, seed)
                evals.append((frame, round(score, 1)))
                t0 = time.perf_counter()
                if score >= threshold:
                    solved_at = frame
                    break
    except (ValueError, RuntimeError) as err:  # a diverged fit (non-finite targets)
        error = str(err)[:200]
    train += time.perf_counter() - t0
    collector.shutdown()
    return dict(config=name, env=env_name, seed=seed, frames=frames, solved=solved_at is not None,
                frames_to_solve=solved_at, train_s=round(train, 2), best=max((s for _, s in evals), default=None),
                evals=evals, error=error)


def table(runs: list[dict]) -> str:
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--configs", nargs="+", default=["robust"], choices=sorted(CONFIGS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[1000, 1001, 1002])
    parser.add_argument("--frames", type=int, default=25_000)
    parser.add_argument("--env", default="CartPole-v1", choices=sorted(THRESHOLD))
    parser.add_argument("--eval-every", type=int, default=1000)
    parser.add_argument("--frames-per-batch", type=int, default=50)
    parser.add_argument("--json", metavar="PATH", default=None, help="append the runs to this JSON file")
    parser.add_argument("--summarize", metavar="PATH", default=None, help="print the table of a --json file")
    args = parser.parse_args()
    if args.summarize:
        with open(args.summarize) as f:
            print(table(json.load(f)))
        return
    torch.set_num_threads(1)
    runs = []
    if args.json and os.path.exists(args.json):
        with open(args.json) as f:
            runs = json.load(f)
    for name in args.configs:
        for seed in args.seeds:
            r = run(name, seed, args.frames, args.env, args.eval_every, args.frames_per_batch)
            print(json.dumps({k: v for k, v in r.items() if k != "evals"}), flush=True)
            runs.append(r)
            if args.json:
                with open(args.json + ".tmp", "w") as f:
                    json.dump(runs, f)
                os.replace(args.json + ".tmp", args.json)
    print(table([r for r in runs if r["config"] in args.configs and r["seed"] in args.seeds and r["env"] == args.env]))


if __name__ == "__main__":
    main()
