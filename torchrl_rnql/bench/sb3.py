"""Stable-Baselines3 DQN, the suite's peer (``sb3-dqn``): on the gym tasks with rl-baselines3-zoo's
hyperparameters (:func:`run_sb3`), on the robot tasks trained and judged as the suite's other algorithms
there (:func:`train_sb3`). Stable-Baselines3 comes with the ``bench`` extra:
``pip install 'torchrl-rnql[bench]'``; without it, :func:`require_sb3` says so in one line.

On the robot tasks rl-baselines3-zoo has no hyperparameters, so SB3 gets those of the protocol's
tuned TorchRL DQN (issue 11's 24-configuration tuning on seeds 1000-1004; ``protocol._train_config``):
the network (two tanh layers of ``dqn_cells``), learning rate, discount, replay size, batch size,
target update period and gradient clipping, one gradient step per environment step. The rest is
SB3's own: its epsilon-greedy schedule (1 -> 0.05 over the first 10% of the budget), the Huber loss,
``learning_starts`` = the batch size. Training uses the protocol's environment (world, starts,
episode cap, reward options); every ``check_every`` steps the frozen greedy Q-network runs the same
stop-rule check as ``train_batch`` (``BehaviourTask.check``, all four starts, stall = failure), and a
run stops at its first pass. The module is saved as a ``"dqn"`` checkpoint (a ``torchrl.modules.MLP``
holding SB3's weights), so the goal-seeking tests and navigation treat it as any other module.
"""
from __future__ import annotations

import dataclasses
import pathlib
import time

from torchrl_rnql.bench.gym_runs import greedy_mean
from torchrl_rnql.bench.records import BenchError, record
from torchrl_rnql.bench.tasks import THRESHOLDS, ZOO_DQN


def require_sb3():
    """The ``stable_baselines3`` module; BenchError naming the extra where it is not installed."""
    try:
        import stable_baselines3
    except ImportError:
        raise BenchError("sb3-dqn needs Stable-Baselines3, in the bench extra: "
                         "pip install 'torchrl-rnql[bench]'") from None
    return stable_baselines3


def run_sb3(task, seed, budget, eval_every, progress=True) -> dict:
    """Stable-Baselines3 DQN with the zoo's hyperparameters, evaluated and stopped as :func:`run_gym`."""
    import gymnasium as gym
    import torch
    import tqdm

    require_sb3()
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback

    hp = {k: v for k, v in ZOO_DQN[task].items() if k != "n_timesteps"}
    threshold, state = THRESHOLDS[task], dict(curve=[], solved_at=None, wall=0.0)
    bar = tqdm.tqdm(total=budget, desc=f"{task} sb3-dqn seed {seed}", disable=not progress, mininterval=1.0,
                    leave=False)

    class Evaluate(BaseCallback):
        def _on_step(self) -> bool:
            bar.update(1)
            n = self.num_timesteps
            if n % eval_every and n < budget:
                return True
            state["wall"] += time.perf_counter() - state["t0"]
            score = greedy_mean(lambda obs: int(self.model.predict(obs, deterministic=True)[0]), task, seed)
            state["curve"].append((n, score))
            bar.set_postfix(greedy=f"{score:.1f}")
            state["t0"] = time.perf_counter()
            if score >= threshold:
                state["solved_at"] = n
                return False
            return True

    torch.manual_seed(seed)
    model = DQN("MlpPolicy", gym.make(task), seed=seed, device="cpu", verbose=0, **hp)
    state["t0"] = time.perf_counter()
    model.learn(total_timesteps=budget, callback=Evaluate())
    state["wall"] += time.perf_counter() - state["t0"]
    bar.close()
    curve = state["curve"]
    return record(task, "sb3-dqn", seed, solved=state["solved_at"] is not None, frames_to_solve=state["solved_at"],
                  final=curve[-1][1] if curve else None, threshold=threshold, wall_s=state["wall"], curve=curve,
                  budget=budget, frames=int(model.num_timesteps), options=dict(ZOO_DQN[task]), error=None)


def sb3_options(cfg) -> dict:
    """SB3 ``DQN`` keyword arguments from a protocol dqn ``TrainConfig`` (see the module docstring)."""
    import torch

    cells = [int(cfg.dqn_cells)] * 2
    return dict(learning_rate=cfg.lr, gamma=cfg.gamma, buffer_size=cfg.replay_size, batch_size=cfg.batch_size,
                learning_starts=cfg.batch_size, target_update_interval=cfg.target_update, train_freq=1,
                gradient_steps=1, max_grad_norm=10.0, policy_kwargs=dict(net_arch=cells, activation_fn=torch.nn.Tanh))


def to_mlp(model):
    """SB3's online Q-network as a ``torchrl.modules.MLP`` (same layers, weights copied)."""
    from torchrl.modules import MLP

    seq = model.q_net.q_net
    linears = [m for m in seq if hasattr(m, "weight")]
    mlp = MLP(in_features=linears[0].in_features, out_features=linears[-1].out_features,
              num_cells=[m.out_features for m in linears[:-1]])
    mlp.load_state_dict(seq.state_dict())
    return mlp


def train_sb3(kind: str, seed: int, proto, root, progress: bool = False) -> dict:
    """One SB3 trial: a protocol-style trial record (``protocol._trained_record``'s fields); the module
    goes to ``<root>/sb3-dqn/`` and the record's ``checkpoint`` is relative to ``root``."""
    import gymnasium as gym
    import torch
    import tqdm
    from torchrl_rnql.evaluation import GreedyQPolicy
    from torchrl_rnql.experiments.behaviours import TASKS
    from torchrl_rnql.experiments.checkpoints import save_module
    from torchrl_rnql.experiments.protocol import _train_config

    require_sb3()
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)
    cfg = _train_config(kind, "dqn", seed, proto)
    task = TASKS[kind]
    world = cfg.world or task.default_world
    env_kwargs = task.env_options(cfg)
    check_env = task.check_env(world, cfg, env_kwargs)
    env = gym.make(task.env_id, max_episode_steps=cfg.max_episode_steps, world=world, start=task.train_start,
                   **env_kwargs)
    state = dict(converged=False, curve=[], check_time=0.0, checks=0, collisions=0, episodes=0)
    bar = tqdm.tqdm(total=cfg.max_train_steps, desc=f"{kind} sb3-dqn seed {seed}", disable=not progress,
                    mininterval=1.0, leave=False)

    class Check(BaseCallback):
        def _on_step(self) -> bool:
            bar.update(1)
            n = self.num_timesteps
            for done, info in zip(self.locals["dones"], self.locals["infos"]):
                if done:
                    state["episodes"] += 1
                    state["collisions"] += bool(info.get("collision")) and kind == "avoidance"
            if n % cfg.check_every or n < self.model.learning_starts:
                return True
            t = time.perf_counter()
            check = task.check(check_env, GreedyQPolicy(self.model.q_net.q_net), cfg)
            state["check_time"] += time.perf_counter() - t
            state["checks"] += 1
            state["curve"].append([n, int(check.curve_steps)])
            if check.passed:
                state["converged"] = True
                return False
            return True

    torch.manual_seed(seed)
    options = sb3_options(cfg)
    model = DQN("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **options)
    t0 = time.perf_counter()
    model.learn(total_timesteps=cfg.max_train_steps, callback=Check())
    wall = time.perf_counter() - t0 - state["check_time"]
    bar.close()
    env.close()
    rel = pathlib.Path("sb3-dqn") / f"{cfg.run_name}.pt"
    save_module(pathlib.Path(root) / rel, to_mlp(model), task=kind, algo="dqn", config=dataclasses.asdict(cfg),
                       train_steps=int(model.num_timesteps), converged=state["converged"], source="stable-baselines3")
    return dict(kind=kind, algo="dqn", seed=seed, init_failed=False, failure="", converged=state["converged"],
                train_steps=int(model.num_timesteps), train_time_s=wall, check_time_s=state["check_time"],
                collisions=state["collisions"], lsqi_lambda=float("nan"), checkpoint=str(rel),
                learning_curve=state["curve"], tests={}, sb3_options={k: v for k, v in options.items() if k != "policy_kwargs"},
                net_arch=[int(cfg.dqn_cells)] * 2)
