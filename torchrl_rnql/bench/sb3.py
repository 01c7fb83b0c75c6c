"""Stable-Baselines3 DQN and PPO, the suite's peers (``sb3-dqn``, ``sb3-ppo``): on the gym tasks with
rl-baselines3-zoo's hyperparameters at ``tasks.ZOO_COMMIT`` (:func:`run_sb3`), and both on the robot
tasks, trained and judged as the suite's other algorithms there (:func:`train_sb3`).
Stable-Baselines3 comes with the ``bench`` extra: ``pip install 'torchrl-rnql[bench]'``; without it,
:func:`require_sb3` says so in one line.

On the gym tasks a model is built as the zoo builds it (:func:`zoo_model`): sb3-dqn on one environment,
sb3-ppo on ``make_vec_env(task, n_envs, seed)``, wrapped in ``VecNormalize(gamma=<the entry's>)`` where the
entry says ``normalize: true``; ``lin_X`` is a linear schedule from X to 0. SB3 trains whole rollouts,
so a run may pass its budget by less than one rollout (``train_freq`` steps; ``n_steps x n_envs``
frames); the record's ``frames`` is what it trained. The greedy evaluations are :func:`greedy_mean`'s
(deterministic actions; sb3-ppo with ``normalize``: observations normalized with the training
statistics, which ``VecNormalize.normalize_obs`` reads without updating, and the environment's own reward).

On the robot tasks rl-baselines3-zoo has no hyperparameters. sb3-dqn gets those of the protocol's
tuned TorchRL DQN (issue 11's 24-configuration tuning on seeds 1000-1004; ``protocol._train_config``):
the network (two tanh layers of ``dqn_cells``), learning rate, discount, replay size, batch size,
target update period and gradient clipping, one gradient step per environment step; the rest is
SB3's own: its epsilon-greedy schedule (1 -> 0.05 over the first 10% of the budget), the Huber loss,
``learning_starts`` = the batch size. sb3-ppo gets the zoo's entry for the nearest task it has,
:data:`ROBOT_PPO_FROM` (discrete actions, a low-dimensional observation; untuned here, as sb3-dqn's
borrowed settings), on that entry's ``n_envs`` copies of the training environment (each seeded
``seed + i``), and SB3's default network (two tanh layers of 64 for the policy, two for the value).
Training uses the protocol's environment (world, starts, episode cap, reward options) and budget;
every ``check_every`` steps the frozen greedy network (sb3-dqn: the Q-network; sb3-ppo: the policy's
logits, greedy = the most likely action) runs the same stop-rule check as ``train_batch``
(``BehaviourTask.check``, all four starts, stall = failure), and a run stops at its first pass. The
module is saved as a ``"dqn"`` checkpoint (a ``torchrl.modules.MLP`` holding SB3's weights), so the
goal-seeking tests and navigation treat it as any other module.
"""
from __future__ import annotations

import dataclasses
import pathlib
import time

from torchrl_rnql.bench.gym_runs import final_score, greedy_mean
from torchrl_rnql.bench.records import BenchError, record, v2_record
from torchrl_rnql.bench.tasks import THRESHOLDS, ZOO_ALGOS, ZOO_COMMIT, ZOO_PPO

ROBOT_PPO_FROM = "CartPole-v1"
"""The zoo's PPO entry sb3-ppo takes on the robot tasks (the zoo has none for them)."""


def require_sb3(algo: str = "sb3-dqn"):
    """The ``stable_baselines3`` module; BenchError naming the extra where it is not installed."""
    try:
        import stable_baselines3
    except ImportError:
        raise BenchError(f"{algo} needs Stable-Baselines3, in the bench extra: "
                         "pip install 'torchrl-rnql[bench]'") from None
    return stable_baselines3


def schedule(value):
    """The zoo's ``lin_X`` as SB3 takes it (``progress_remaining`` goes 1 -> 0: X -> 0); a number as it is."""
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[len("lin_"):])
        return lambda progress_remaining: progress_remaining * start
    return value


def zoo_options(task: str, algo: str, budget: int) -> dict:
    """A gym record's ``options``: the zoo entry as written, its commit, and ``budget_capped_from`` (the
    zoo's ``n_timesteps`` where the run's budget is below it, else None)."""
    entry = ZOO_ALGOS[algo][task]
    capped = entry["n_timesteps"] if budget < entry["n_timesteps"] else None
    return dict(entry, zoo_commit=ZOO_COMMIT, budget_capped_from=capped)


def zoo_model(task: str, algo: str, seed: int):
    """``(model, act)``: SB3 ``DQN`` (sb3-dqn) or ``PPO`` (sb3-ppo) with the zoo's entry for ``task``, and
    its greedy action ``act(obs) -> int`` on one raw observation (see the module docstring)."""
    import gymnasium as gym

    require_sb3(algo)
    from stable_baselines3 import DQN, PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    entry = {k: v for k, v in ZOO_ALGOS[algo][task].items() if k != "n_timesteps"}
    norm = None
    if algo == "sb3-dqn":
        model = DQN("MlpPolicy", gym.make(task), seed=seed, device="cpu", verbose=0, **entry)
    else:
        n_envs, normalize = entry.pop("n_envs", 1), entry.pop("normalize", False)
        env = make_vec_env(task, n_envs=n_envs, seed=seed)
        if normalize:
            env = norm = VecNormalize(env, gamma=entry["gamma"])
        model = PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0,
                    **{k: schedule(v) for k, v in entry.items()})

    def act(obs) -> int:
        return int(model.predict(obs if norm is None else norm.normalize_obs(obs), deterministic=True)[0])
    return model, act


def run_sb3(task, seed, budget, eval_every, progress=True, algo="sb3-dqn", protocol="v1") -> dict:
    """sb3-dqn or sb3-ppo with the zoo's hyperparameters, evaluated and stopped as :func:`run_gym`:
    :func:`greedy_mean` at each multiple of ``eval_every`` frames passed before ``budget`` and at the end
    of training, stopping at the first that reaches the threshold; then :func:`final_score` (not in the
    wall time, as the evaluations). ``protocol="v2"``: no stop at a solve (the whole budget), and a
    :func:`~torchrl_rnql.bench.records.v2_record` (a run alone)."""
    import torch
    import tqdm

    require_sb3(algo)
    from stable_baselines3.common.callbacks import BaseCallback

    threshold, state = THRESHOLDS[task], dict(curve=[], solved_at=None, wall=0.0, next=eval_every)
    bar = tqdm.tqdm(total=budget, desc=f"{task} {algo} seed {seed}", disable=not progress, mininterval=1.0,
                    leave=False)

    def evaluate(n) -> bool:
        """One greedy evaluation at frame ``n``; True if it reached the threshold."""
        score = greedy_mean(act, task, seed)
        state["curve"].append((n, score))
        bar.set_postfix(greedy=f"{score:.1f}")
        if score >= threshold and state["solved_at"] is None:
            state["solved_at"] = n
        return score >= threshold and protocol != "v2"  # v2: training goes on after a solve

    class Evaluate(BaseCallback):
        def _on_step(self) -> bool:
            n = self.num_timesteps
            bar.update(n - bar.n)
            if n < state["next"] or n >= budget:
                return True
            state["next"] = (n // eval_every + 1) * eval_every
            state["wall"] += time.perf_counter() - state["t0"]
            solved = evaluate(n)
            state["t0"] = time.perf_counter()
            return not solved

    torch.manual_seed(seed)
    model, act = zoo_model(task, algo, seed)
    state["t0"] = time.perf_counter()
    model.learn(total_timesteps=budget, callback=Evaluate())
    state["wall"] += time.perf_counter() - state["t0"]
    if state["solved_at"] is None or protocol == "v2":
        evaluate(int(model.num_timesteps))  # the end of training
    bar.close()
    curve = state["curve"]
    if protocol == "v2":
        return v2_record(task, algo, seed, curve=curve, final_score=final_score(act, task, seed), threshold=threshold,
                         wall_s=state["wall"], budget=budget, frames=int(model.num_timesteps), alone=True,
                         options=zoo_options(task, algo, budget), error=None)
    return record(task, algo, seed, solved=state["solved_at"] is not None, frames_to_solve=state["solved_at"],
                  final=curve[-1][1], threshold=threshold, wall_s=state["wall"], curve=curve, budget=budget,
                  frames=int(model.num_timesteps), options=zoo_options(task, algo, budget),
                  final_score=final_score(act, task, seed), error=None)


def sb3_options(cfg) -> dict:
    """SB3 ``DQN`` keyword arguments from a protocol dqn ``TrainConfig`` (see the module docstring)."""
    import torch

    cells = [int(cfg.dqn_cells)] * 2
    return dict(learning_rate=cfg.lr, gamma=cfg.gamma, buffer_size=cfg.replay_size, batch_size=cfg.batch_size,
                learning_starts=cfg.batch_size, target_update_interval=cfg.target_update, train_freq=1,
                gradient_steps=1, max_grad_norm=10.0, policy_kwargs=dict(net_arch=cells, activation_fn=torch.nn.Tanh))


def greedy_net(model):
    """SB3's greedy network as an ``nn.Sequential``: DQN's online Q-network, PPO's policy logits."""
    import torch

    if hasattr(model, "q_net"):
        return model.q_net.q_net
    return torch.nn.Sequential(*model.policy.mlp_extractor.policy_net, model.policy.action_net)


def to_mlp(model):
    """SB3's greedy network (:func:`greedy_net`) as a ``torchrl.modules.MLP`` (same layers, weights copied)."""
    from torchrl.modules import MLP

    linears = [m for m in greedy_net(model) if hasattr(m, "weight")]
    mlp = MLP(in_features=linears[0].in_features, out_features=linears[-1].out_features,
              num_cells=[m.out_features for m in linears[:-1]])
    for mine, theirs in zip((m for m in mlp if hasattr(m, "weight")), linears):
        mine.load_state_dict(theirs.state_dict())
    return mlp


def robot_ppo_options() -> dict:
    """SB3 ``PPO`` keyword arguments on the robot tasks: the zoo's :data:`ROBOT_PPO_FROM` entry but its
    budget and ``n_envs`` (``lin_X`` as written; :func:`schedule` turns it into SB3's)."""
    return {k: v for k, v in ZOO_PPO[ROBOT_PPO_FROM].items() if k not in ("n_timesteps", "n_envs")}


def train_sb3(kind: str, seed: int, proto, root, progress: bool = False, algo: str = "sb3-dqn") -> dict:
    """One SB3 trial (``algo``: sb3-dqn or sb3-ppo): a protocol-style trial record
    (``protocol._trained_record``'s fields); the module goes to ``<root>/<algo>/`` and the record's
    ``checkpoint`` is relative to ``root``."""
    import gymnasium as gym
    import torch
    import tqdm
    from torchrl_rnql.evaluation import GreedyQPolicy
    from torchrl_rnql.experiments.behaviours import TASKS
    from torchrl_rnql.experiments.checkpoints import save_module
    from torchrl_rnql.experiments.greedy_tests import compact_tracks
    from torchrl_rnql.experiments.protocol import _train_config

    require_sb3(algo)
    from stable_baselines3 import DQN, PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    torch.set_num_threads(1)
    cfg = _train_config(kind, "dqn", seed, proto)
    task = TASKS[kind]
    world = cfg.world or task.default_world
    env_kwargs = task.env_options(cfg)
    check_env = task.check_env(world, cfg, env_kwargs)
    make = dict(max_episode_steps=cfg.max_episode_steps, world=world, start=task.train_start, **env_kwargs)
    state = dict(converged=False, curve=[], check_time=0.0, checks=0, collisions=0, episodes=0, tracks={},
                 next=cfg.check_every)
    bar = tqdm.tqdm(total=cfg.max_train_steps, desc=f"{kind} {algo} seed {seed}", disable=not progress,
                    mininterval=1.0, leave=False)

    class Check(BaseCallback):
        def _on_step(self) -> bool:
            n = self.num_timesteps
            bar.update(n - bar.n)
            for done, info in zip(self.locals["dones"], self.locals["infos"]):
                if done:
                    state["episodes"] += 1
                    state["collisions"] += bool(info.get("collision")) and kind == "avoidance"
            if n < state["next"] or n < getattr(self.model, "learning_starts", 0):
                return True
            state["next"] = (n // cfg.check_every + 1) * cfg.check_every
            t = time.perf_counter()
            check = task.check(check_env, GreedyQPolicy(greedy_net(self.model)), cfg)
            state["check_time"] += time.perf_counter() - t
            state["checks"] += 1
            state["curve"].append([n, int(check.curve_steps)])
            state["tracks"] = {s: r.track for s, r in check.rollouts.items() if r.track is not None}
            if check.passed:
                state["converged"] = True
                return False
            return True

    torch.manual_seed(seed)
    if algo == "sb3-dqn":
        options = sb3_options(cfg)
        env = gym.make(task.env_id, **make)
        model = DQN("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **options)
    else:
        options, n_envs = robot_ppo_options(), ZOO_PPO[ROBOT_PPO_FROM]["n_envs"]
        env = make_vec_env(task.env_id, n_envs=n_envs, seed=seed, env_kwargs=make)
        model = PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0,
                    **{k: schedule(v) for k, v in options.items()})
        options = dict(options, n_envs=n_envs, zoo_entry=ROBOT_PPO_FROM, zoo_commit=ZOO_COMMIT)
    t0 = time.perf_counter()
    model.learn(total_timesteps=cfg.max_train_steps, callback=Check())
    wall = time.perf_counter() - t0 - state["check_time"]
    bar.close()
    env.close()
    mlp = to_mlp(model)
    rel = pathlib.Path(algo) / f"{cfg.run_name}.pt"
    save_module(pathlib.Path(root) / rel, mlp, task=kind, algo="dqn", config=dataclasses.asdict(cfg),
                train_steps=int(model.num_timesteps), converged=state["converged"], source="stable-baselines3")
    return dict(kind=kind, algo="dqn", seed=seed, init_failed=False, failure="", converged=state["converged"],
                train_steps=int(model.num_timesteps), train_time_s=wall, check_time_s=state["check_time"],
                collisions=state["collisions"], lsqi_lambda=float("nan"), checkpoint=str(rel),
                learning_curve=state["curve"], check_tracks=compact_tracks(state["tracks"], kind), tests={},
                sb3_options={k: v for k, v in options.items() if k != "policy_kwargs"},
                net_arch=[m.out_features for m in mlp if hasattr(m, "weight")][:-1])
