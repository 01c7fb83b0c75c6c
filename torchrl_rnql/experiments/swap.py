"""One TorchRL DQN pipeline; ``--algo`` swaps in RNQL or BPQL by the network, loss and update lines.

    rnql-swap-dqn --algo dqn  --env CartPole-v1
    rnql-swap-dqn --algo rnql --env CartPole-v1
    rnql-swap-dqn --algo bpql --env CartPole-v1 --frames_per_batch 1 --replay_size 0
    rnql-swap-dqn --algo rnql --preset robust --env CartPole-v1

Everything else is the same TorchRL pipeline: GymEnv, Collector, an optional replay buffer, an
optional target updater, a TensorBoard logger (CleanRL's tags: ``charts/episodic_return``,
``charts/SPS``, ``losses/td_loss``, ``losses/q_values``) and a tqdm progress bar. Look for the three
``# <-- swap`` blocks. The command-line options are :class:`SwapArgs`; a run writes under ``out``.

``--preset robust`` (rnql only) builds the learner with ``make_learner("rnql", ..., preset="robust")``
(docs/robust.md) and sets what its updater needs: :class:`~torchrl_rnql.FittedQUpdater` keeps its own
replay, so every collected batch goes to it (no replay buffer, no target network: each refit freezes
its targets), the Collector batch is 50 frames where ``frames_per_batch`` is left at 1, and the
exploration is the preset's epsilon-greedy schedule. The input scale is
``torchrl_rnql.robust.INPUT_SCALES[env]`` where the env has one, the raw observation otherwise.
"""
from __future__ import annotations

import json
import pathlib
import time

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

from torchrl_rnql import (BoltzmannModule, GradientUpdater, make_bpql, make_learner, OSELMQNet, OSELMUpdater, RNQLLoss,
                          robust_exploration)
from torchrl_rnql.robust import INPUT_SCALES
from torchrl_rnql.experiments.checkpoints import atomic_write_bytes
from torchrl_rnql.experiments.config import ConfigError, SwapArgs, check_swap_args, swap_frames_per_batch

__all__ = ["SwapArgs", "check_run", "run"]


def run(args: SwapArgs) -> dict:
    """Train ``args.algo`` in the pipeline and evaluate it greedily; returns the result record.

    Every option is checked first (:func:`check_run`): an option outside its domain raises
    :class:`~torchrl_rnql.experiments.config.ConfigError` before anything is built or written.
    """
    device = check_run(args)
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    out = pathlib.Path(args.out)
    env = TransformedEnv(GymEnv(args.env, device=device), RewardSum())
    env.set_seed(args.seed)
    spec = env.action_spec
    n_obs, n_act = env.observation_spec["observation"].shape[-1], spec.shape[-1]

    robust = args.preset == "robust"
    if robust:  # the robust preset (docs/robust.md): swaps 1/3 and 2/3 in one call
        learner = make_learner("rnql", n_obs, spec, preset="robust", seed=args.seed, gamma=args.gamma, device=device,
                               preset_options={"input_scale": INPUT_SCALES.get(args.env)})
        net, actor, loss, updater = learner.net, learner.actor, learner.loss, learner.updater
    else:
        net, actor, loss, updater = _swap_lines(args, n_obs, n_act, spec, device)

    if robust:  # the preset's schedule: epsilon 1 -> 0.05 over 10k frames
        exploration = robust_exploration(spec, device=device)
    elif args.algo == "dqn":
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
        if args.replay_size and not robust else None  # FittedQUpdater is its own replay: feed it every batch
    )
    # the preset was measured with batches of 50 frames (docs/robust.md); the default 1 becomes 50
    frames_per_batch = swap_frames_per_batch(args)
    collector = Collector(env, policy, frames_per_batch=frames_per_batch, total_frames=args.total_frames,
                          device=device)
    logger = get_logger("tensorboard", logger_name=str(out / "tensorboard"), experiment_name=f"{args.env}__{args.algo}__{args.seed}")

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
    result = {"algo": args.algo, "preset": args.preset, "frames_per_batch": frames_per_batch, "frames": frames, "sps": round(sps),
              "greedy_return": sum(returns) / len(returns)}
    logger.log_scalar("eval/greedy_return", result["greedy_return"], step=frames)
    logger.experiment.flush()
    path = out / "result.json"
    atomic_write_bytes(path, lambda f: f.write(json.dumps(result, indent=1).encode()))
    print(result)
    print(f"wrote {path} and TensorBoard logs to {out / 'tensorboard'}")
    return result


def check_run(args: SwapArgs) -> torch.device:
    """Check every option of a run before any work: the numeric domains (:func:`check_swap_args`), a
    gymnasium ``env`` with a ``Discrete`` action space and a flat ``Box`` observation, a ``device`` this
    machine has. Returns the device; a :class:`ConfigError` names the option otherwise."""
    check_swap_args(args)
    _check_env(args.env)
    return _check_device(args.device)


def _check_env(env_id: str) -> None:
    import gymnasium as gym

    if env_id not in gym.registry:
        raise ConfigError(f"env: unknown gymnasium id {env_id!r}")
    try:
        env = gym.make(env_id)
    except Exception as err:  # a registered id whose dependencies are missing, for example
        raise ConfigError(f"env: cannot make {env_id!r}: {' '.join(str(err).split())}") from None
    try:
        action, observation = env.action_space, env.observation_space
    finally:
        env.close()
    if not isinstance(action, gym.spaces.Discrete):
        raise ConfigError(f"env: {env_id!r} has a {type(action).__name__} action space; the Q-learners need a "
                          "Discrete one (e.g. CartPole-v1, Acrobot-v1, MountainCar-v0)")
    if not isinstance(observation, gym.spaces.Box) or len(observation.shape) != 1:
        raise ConfigError(f"env: {env_id!r} observes {observation}; the Q-networks need a flat Box observation")


def _check_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
        torch.zeros(1, device=device)  # the device exists on this machine (a CUDA index, a driver)
    except (RuntimeError, AssertionError, ValueError) as err:  # a torch without CUDA asserts
        raise ConfigError(f"device: {name!r} is not a device of this machine ({' '.join(str(err).split())[:200]}); "
                          "use auto or cpu") from None
    return device


def _swap_lines(args: SwapArgs, n_obs: int, n_act: int, spec, device):
    """The network, actor, loss and updater of ``args.algo``: the lines the swap changes."""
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
        loss = RNQLLoss(actor, delay_value=args.target_update > 0)  # like DQNLoss
        updater = OSELMUpdater(loss, init_samples=args.init_samples, alpha=args.alpha, forgetting=args.forgetting,
                               chunk_size=None)  # a replay batch as one chunk (Woodbury)
    elif args.algo == "bpql":
        loss, updater = make_bpql(actor, lr=args.lr)
    else:
        raise ValueError(f"unknown --algo {args.algo!r}")
    loss.make_value_estimator(gamma=args.gamma)
    return net, actor, loss, updater
