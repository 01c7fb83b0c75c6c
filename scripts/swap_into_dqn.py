"""One TorchRL DQN pipeline; ``--algo`` swaps in RNQL or BPQL by the network, loss and update lines.

    python scripts/swap_into_dqn.py --algo dqn  --env CartPole-v1
    python scripts/swap_into_dqn.py --algo rnql --env CartPole-v1
    python scripts/swap_into_dqn.py --algo bpql --env CartPole-v1 --frames-per-batch 1 --replay-size 0

Everything else is the same TorchRL pipeline: GymEnv, Collector, an optional replay buffer, an
optional target updater, a TensorBoard logger (CleanRL's tags: ``charts/episodic_return``,
``charts/SPS``, ``losses/td_loss``, ``losses/q_values``) and a tqdm progress bar. Look for the three
``# <-- swap`` blocks.
"""
from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, fields

import torch
import tqdm
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import GymEnv, RewardSum, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import EGreedyModule, MLP, QValueActor
from torchrl.objectives import DQNLoss, HardUpdate
from torchrl.record.loggers import get_logger

from torchrl_rnql import BoltzmannModule, GradientUpdater, make_bpql, OSELMQNet, OSELMUpdater, RNQLLoss


@dataclass
class Args:
    algo: str = "dqn"
    """dqn (MLP + DQNLoss + Adam), rnql (OSELMQNet + RNQLLoss + OSELMUpdater) or bpql (spec §5)"""
    env: str = "CartPole-v1"
    """a gymnasium id with a Discrete action space"""
    seed: int = 0
    total_frames: int = 20_000
    frames_per_batch: int = 1
    """1: the paper's online regime (one update per transition); more: batched collection"""
    replay_size: int = 10_000
    """0: no replay buffer, learn from the collected batch itself"""
    batch_size: int = 64
    """replay batch (a chunk for RNQL)"""
    learning_starts: int = 1_000
    gamma: float = 0.99
    target_update: int = 500
    """hard target-network update every N updates (0: no target network)"""
    num_hidden: int = 100
    """L for rnql/bpql"""
    init_samples: int = 100
    """RNQL: N0 of the initialisation phase"""
    alpha: float = 1.0
    """RNQL: LSQI norm bound"""
    forgetting: float = 1.0
    """RNQL: RLS forgetting factor"""
    lr: float = 1e-3
    """DQN (Adam) / BPQL (SGD) learning rate"""
    eval_episodes: int = 5
    log_dir: str = "runs"
    device: str = "cuda" if torch.cuda.is_available() else "cpu"


def parse_args() -> Args:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in fields(Args):
        parser.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default), default=f.default)
    return Args(**vars(parser.parse_args()))


def main(args: Args) -> dict:
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    device = torch.device(args.device)
    env = TransformedEnv(GymEnv(args.env, device=device), RewardSum())
    env.set_seed(args.seed)
    spec = env.action_spec
    n_obs, n_act = env.observation_spec["observation"].shape[-1], spec.shape[-1]

    # <-- swap 1/3: the network ------------------------------------------------------------------
    if args.algo == "dqn":
        net = MLP(in_features=n_obs, out_features=n_act, num_cells=[128, 128], device=device)
    else:
        net = OSELMQNet(n_obs, n_act, args.num_hidden, seed=args.seed, device=device,
                        trainable_hidden=args.algo == "bpql")
    actor = QValueActor(net, spec=spec, in_keys=["observation"])

    # <-- swap 2/3: the loss (and how its weights are updated) ------------------------------------
    if args.algo == "dqn":
        loss = DQNLoss(actor, delay_value=args.target_update > 0)
        updater = GradientUpdater(loss, torch.optim.Adam(loss.parameters(), lr=args.lr), max_grad_norm=10)
    elif args.algo == "rnql":
        loss = RNQLLoss(actor, delay_value=args.target_update > 0)
        updater = OSELMUpdater(loss, init_samples=args.init_samples, alpha=args.alpha, forgetting=args.forgetting)
    elif args.algo == "bpql":
        loss, updater = make_bpql(actor, lr=args.lr)
    else:
        raise ValueError(f"unknown --algo {args.algo!r}")
    loss.make_value_estimator(gamma=args.gamma)

    if args.algo == "dqn":
        exploration = EGreedyModule(spec, eps_init=1.0, eps_end=0.05, annealing_num_steps=args.total_frames // 2,
                                    device=device)
    else:  # the paper's Boltzmann exploration (eq. 19-20)
        exploration = BoltzmannModule(spec, temperature=1.0, temperature_min=0.02, decay=0.999, device=device)
    policy = TensorDictSequential(actor, exploration)
    target_updater = (
        HardUpdate(loss, value_network_update_interval=args.target_update)
        if args.target_update and getattr(loss, "delay_value", False) else None
    )
    replay = (
        ReplayBuffer(storage=LazyTensorStorage(args.replay_size, device=device), batch_size=args.batch_size)
        if args.replay_size else None
    )
    collector = Collector(env, policy, frames_per_batch=args.frames_per_batch, total_frames=args.total_frames,
                          device=device)
    logger = get_logger("tensorboard", logger_name=args.log_dir, experiment_name=f"{args.env}__{args.algo}__{args.seed}")

    frames, updates, start = 0, 0, time.perf_counter()
    bar = tqdm.tqdm(total=args.total_frames, desc=args.algo)
    for batch in collector:
        frames += batch.numel()
        bar.update(batch.numel())
        if replay is not None:
            replay.extend(batch.reshape(-1))
        done = batch["next", "done"].reshape(-1)
        if done.any():
            returns = batch["next", "episode_reward"].reshape(-1)[done]
            logger.log_scalar("charts/episodic_return", returns.mean().item(), step=frames)
            bar.set_postfix(episode_return=f"{returns.mean().item():.1f}")

        # <-- swap 3/3: the update line (the same call for every algorithm) -----------------------
        if replay is None:
            metrics = updater.step(batch.reshape(-1))
        elif args.algo == "rnql" and not updater.initialized:
            metrics = updater.step(batch.reshape(-1))  # the initial chunk: the first N0 transitions
        elif frames >= args.learning_starts:
            metrics = updater.step(replay.sample())
        else:
            metrics = None

        if metrics is not None:
            updates += 1
            if target_updater is not None:
                target_updater.step()
            if updates % 100 == 0:
                logger.log_scalar("losses/td_loss", metrics["td_loss"].item(), step=frames)
                if "q_values" in metrics.keys():
                    logger.log_scalar("losses/q_values", metrics["q_values"].item(), step=frames)
                logger.log_scalar("charts/SPS", frames / (time.perf_counter() - start), step=frames)
        exploration.step(batch.numel())
    bar.close()
    collector.shutdown()
    sps = frames / (time.perf_counter() - start)

    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        returns = [env.rollout(10_000, actor)["next", "reward"].sum().item() for _ in range(args.eval_episodes)]
    result = {"algo": args.algo, "frames": frames, "sps": round(sps),
              "greedy_return": sum(returns) / len(returns)}
    logger.log_scalar("eval/greedy_return", result["greedy_return"], step=frames)
    print(result)
    return result


if __name__ == "__main__":
    main(parse_args())
