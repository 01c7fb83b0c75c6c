"""CartPole-v1 learning: RNQL vs BPQL vs DQN, and RNQL's stabilising remedies.

One run = one (config, seed): a TorchRL ``Collector`` with ``frames_per_batch=1`` feeds the learner
transition by transition, up to ``--frames`` frames. Every ``--eval-every`` frames the frozen greedy
policy plays 10 episodes (a lean gymnasium loop, not counted in the training wall time); the run is
*solved* when their mean return is >= 475 and stops there.

Each finished run appends one JSON line to ``--out``; ``--summarize`` turns that file into the
markdown table of docs/performance.md.

    python benchmarks/cartpole_learning.py --configs rnql bpql dqn --seeds 0 1 2 --frames 30000 \
        --out benchmarks/results/cartpole.jsonl
    python benchmarks/cartpole_learning.py --summarize benchmarks/results/cartpole.jsonl
"""
from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict
from dataclasses import asdict, dataclass, replace

import gymnasium as gym
import numpy as np
import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import GymEnv, ObservationNorm, TransformedEnv
from torchrl.modules import EGreedyModule
from torchrl.objectives import HardUpdate

from torchrl_rnql import BoltzmannModule, make_learner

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
    env = GymEnv("CartPole-v1")
    if cfg.normalize:
        env = TransformedEnv(
            env, ObservationNorm(loc=torch.zeros(4), scale=1.0 / OBS_SCALE, in_keys=["observation"])
        )
    env.set_seed(seed)
    return env


def greedy_return(net: torch.nn.Module, cfg: Config, seed: int, episodes: int = 10) -> float:
    """Mean undiscounted return of the greedy policy (eq. 18) over ``episodes`` episodes."""
    env = gym.make("CartPole-v1")
    scale = OBS_SCALE.numpy() if cfg.normalize else np.ones(4)
    total = 0.0
    with torch.no_grad():
        for ep in range(episodes):
            obs, _ = env.reset(seed=10_000 + 100 * seed + ep)
            done = False
            while not done:
                q = net(torch.as_tensor(obs / scale, dtype=torch.float32))
                obs, r, term, trunc, _ = env.step(int(q.argmax()))
                total += r
                done = term or trunc
    env.close()
    return total / episodes


def run(cfg: Config, seed: int, frames: int, eval_every: int) -> dict:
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
                score = greedy_return(net, cfg, seed)
                evals.append((frame, score))
                t0 = time.perf_counter()
                if score >= 475:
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


def summarize(path: str) -> str:
    rows = defaultdict(list)
    with open(path) as f:
        for line in f:
            r = json.loads(line)
            rows[r["config"]].append(r)
    out = [
        "| config | seeds | solved | frames to solve (solved runs) | train wall time per run, s | best greedy mean return |",
        "|---|---|---|---|---|---|",
    ]
    for name in [n for n in CONFIGS if n in rows] + [n for n in rows if n not in CONFIGS]:
        rs = rows[name]
        solved = [r for r in rs if r["solved"]]
        fts = ", ".join(str(r["frames_to_solve"]) for r in solved) or "-"
        wall = np.mean([r["train_time_s"] for r in rs])
        best = ", ".join(f"{r['best_eval']:.0f}" if r["best_eval"] is not None else "-" for r in rs)
        div = sum(r["diverged"] for r in rs)
        out.append(
            f"| {name} | {len(rs)} | {len(solved)}/{len(rs)}{f' ({div} diverged)' if div else ''} | {fts} | {wall:.0f} | {best} |"
        )
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--configs", nargs="+", default=["rnql", "bpql", "dqn"], choices=sorted(CONFIGS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--frames", type=int, default=30_000)
    parser.add_argument("--eval-every", type=int, default=2_000)
    parser.add_argument("--num-hidden", type=int, default=None, help="override L for the OSELMQNet configs")
    parser.add_argument("--out", default="benchmarks/results/cartpole.jsonl")
    parser.add_argument("--summarize", metavar="JSONL", default=None)
    args = parser.parse_args()
    if args.summarize:
        print(summarize(args.summarize))
        return
    torch.set_num_threads(1)
    import os

    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    for name in args.configs:
        cfg = CONFIGS[name]
        if args.num_hidden is not None:
            cfg = replace(cfg, num_hidden=args.num_hidden)
        for seed in args.seeds:
            result = run(cfg, seed, args.frames, args.eval_every)
            print(json.dumps({k: v for k, v in result.items() if k not in ("evals", "cfg")}), flush=True)
            with open(args.out, "a") as f:
                f.write(json.dumps(result) + "\n")


if __name__ == "__main__":
    main()
