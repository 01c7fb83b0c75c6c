"""The learning benchmark suite: every task x algorithm x seed, one JSON record per run (docs/benchmarks.md).

Tasks: the gymnasium control tasks CartPole-v1, Acrobot-v1 and MountainCar-v0 (own reward; solved
when the greedy mean over 10 episodes reaches gymnasium's ``reward_threshold``: 475, -100, -110),
and the robot tasks RNQL/Avoidance-v0 (the honest stop rule), RNQL/GoalSeeking-v0 (the goal from
the training start and the four test starts) and RNQL/Navigation-v0:<world> (the two modules
switched by eq. 9, from every nav_* start of simple, complex or maze).

Algorithms: rnql (the paper's), rnql-robust (the robust preset as a batch of learners:
``make_batched_robust_learner``; ``--per_seed``: ``make_learner(..., preset="robust")`` per seed), bpql, dqn
(TorchRL) and sb3-dqn (Stable-Baselines3 DQN with rl-baselines3-zoo's hyperparameters).

    python benchmarks/suite.py --tasks CartPole-v1 --algos rnql-robust sb3-dqn --seeds $(seq 0 19) \
        --json benchmarks/results/suite.json --report docs/benchmarks.md
    python benchmarks/suite.py --json benchmarks/results/suite.json --report docs/benchmarks.md  # report only
    python benchmarks/suite.py --merge piece1.json piece2.json --json suite.json       # merge pieces
    python benchmarks/suite.py --drop rnql-robust --json suite.json                    # forget an algorithm's runs

A second call skips the runs already in ``--json`` (a run is one task, algo, seed), so the suite can
be run in pieces (one task or algorithm per call, even in parallel processes: writes are locked).
The robot tasks' modules go to ``<json stem>_modules/`` beside ``--json``; navigation reuses the
avoidance and goal-seeking modules of the same algorithm and seed (training them first where missing).
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import pathlib
import sys
import time

GYM_TASKS = ("CartPole-v1", "Acrobot-v1", "MountainCar-v0")
NAV_WORLDS = {"simple": [("simple", None)], "complex": [("complex", None)], "maze": [("maze", "near"), ("maze", "far")]}
NAV_TASKS = tuple(f"RNQL/Navigation-v0:{w}" for w in NAV_WORLDS)
ROBOT_KINDS = {"RNQL/Avoidance-v0": "avoidance", "RNQL/GoalSeeking-v0": "goal_seeking"}
TASKS = GYM_TASKS + tuple(ROBOT_KINDS) + NAV_TASKS
ALGOS = ("rnql", "rnql-robust", "bpql", "dqn", "sb3-dqn")
THRESHOLDS = {"CartPole-v1": 475.0, "Acrobot-v1": -100.0, "MountainCar-v0": -110.0}
"""gymnasium's ``reward_threshold`` of each task's registration (checked against the registry at run time)."""

NOT_APPLICABLE: dict = {}
"""(task, algo) pairs the suite cannot run, with the reason (none at present)."""

# rl-baselines3-zoo, hyperparams/dqn.yml (DLR-RM/rl-baselines3-zoo @ 019107eb14187e85dd4cc72076390376662609b4)
ZOO_DQN = {
    "CartPole-v1": dict(n_timesteps=200_000, learning_rate=2.5e-4, batch_size=512, buffer_size=100_000,
                        learning_starts=0, gamma=0.99, target_update_interval=5000, train_freq=16,
                        gradient_steps=4, exploration_fraction=0.06, exploration_final_eps=0.11),
    "Acrobot-v1": dict(n_timesteps=150_000, learning_rate=2.5e-4, batch_size=512, buffer_size=100_000,
                       learning_starts=0, gamma=0.99, target_update_interval=5000, train_freq=16,
                       gradient_steps=4, exploration_fraction=0.06, exploration_final_eps=0.11),
    "MountainCar-v0": dict(n_timesteps=120_000, learning_rate=4e-3, batch_size=128, buffer_size=10_000,
                           learning_starts=1000, gamma=0.98, target_update_interval=5000, train_freq=16,
                           gradient_steps=8, exploration_fraction=0.2, exploration_final_eps=0.07,
                           policy_kwargs=dict(net_arch=[256, 256])),
}
OUR_FRAMES = {"CartPole-v1": 25_000, "Acrobot-v1": 100_000, "MountainCar-v0": 120_000,
              "RNQL/Avoidance-v0": 15_000, "RNQL/GoalSeeking-v0": 5_000}
"""Default budgets (frames; learning steps on the robot tasks: the protocol's caps) of rnql/rnql-robust/bpql/dqn."""
EVAL_EPISODES = 10


def _sibling(name: str):
    """A module of benchmarks/ beside this file (importable however this file was loaded)."""
    import importlib

    here = str(pathlib.Path(__file__).resolve().parent)
    if here not in sys.path:
        sys.path.insert(0, here)
    return importlib.import_module(name)


class UsageError(Exception):
    """Bad input: one line on stderr, exit 2."""


def default_frames(task: str, algo: str) -> int:
    if algo == "sb3-dqn" and task in ZOO_DQN:
        return ZOO_DQN[task]["n_timesteps"]
    return OUR_FRAMES.get(task, 0)


def key(record: dict) -> tuple:
    return record["task"], record["algo"], int(record["seed"])


# ------------------------------------------------------------------------------------ the records
@contextlib.contextmanager
def _locked(path: pathlib.Path):
    import fcntl

    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def load_records(path) -> list[dict]:
    path = pathlib.Path(path)
    if not path.exists():
        return []
    try:
        records = json.loads(path.read_text())
        if not isinstance(records, list) or not all(isinstance(r, dict) and {"task", "algo", "seed"} <= set(r)
                                                    for r in records):
            raise ValueError("expected a list of run records")
    except ValueError as err:
        raise UsageError(f"--json {path}: not a suite record file ({' '.join(str(err).split())})") from None
    return records


def save_records(path, new: list[dict]) -> list[dict]:
    """Add ``new`` to the records in ``path`` (read again under a lock; a run already there is kept), atomically."""
    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

    path = pathlib.Path(path)
    with _locked(path):
        records = load_records(path)
        seen = {key(r) for r in records}
        for r in new:  # a run already there (or twice in new) is kept once, the first
            if key(r) not in seen:
                seen.add(key(r))
                records.append(r)
        atomic_write_bytes(path, lambda f: f.write(json.dumps(records, indent=1).encode()))
    return records


def drop_records(path, algos, tasks=None) -> list[dict]:
    """Remove every record of ``algos`` (on ``tasks`` only, if given) from ``path`` (under the lock,
    atomically): a changed algorithm is run again rather than mixed with its old records (they stay
    in the repository's history)."""
    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

    path = pathlib.Path(path)
    with _locked(path):
        records = [r for r in load_records(path) if r["algo"] not in algos or (tasks and r["task"] not in tasks)]
        atomic_write_bytes(path, lambda f: f.write(json.dumps(records, indent=1).encode()))
    return records


def meta() -> dict:
    """The command, the machine and the commit of a run (stored in each record; the report lists them)."""
    import platform
    import subprocess

    root = pathlib.Path(__file__).resolve().parents[1]

    def git(*args):
        try:
            return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    cpu = platform.processor() or ""
    with contextlib.suppress(OSError):
        cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")), cpu)
    import os

    return dict(command="python benchmarks/suite.py " + " ".join(sys.argv[1:]), commit=git("rev-parse", "HEAD")
                + ("-dirty" if git("status", "--porcelain", "--untracked-files=no") else ""),
                machine=f"{cpu}, {os.cpu_count()} CPUs, {platform.system()} {platform.release()}, "
                        f"Python {platform.python_version()}")


def record(task, algo, seed, *, solved, frames_to_solve, final, threshold, wall_s, curve, budget, **extra) -> dict:
    return dict(task=task, algo=algo, seed=int(seed), solved=bool(solved),
                frames_to_solve=None if frames_to_solve is None else int(frames_to_solve),
                final_greedy_return=None if final is None else float(final), threshold=float(threshold),
                wall_s=round(float(wall_s), 3), curve=[[int(f), float(v)] for f, v in curve], budget=int(budget),
                **extra)


# -------------------------------------------------------------------------------------- gym tasks
def greedy_mean(act, task: str, seed: int, episodes: int = EVAL_EPISODES) -> float:
    """Mean return of the greedy policy ``act(obs) -> int`` over ``episodes`` episodes (reset seeds
    10000 + 100 seed + i, as benchmarks/robust_cartpole.py)."""
    import gymnasium as gym

    env, total = gym.make(task), 0.0
    for ep in range(episodes):
        obs, _ = env.reset(seed=10_000 + 100 * seed + ep)
        done = False
        while not done:
            obs, r, term, trunc, _ = env.step(act(obs))
            total += float(r)
            done = term or trunc
    env.close()
    return total / episodes


def _net_act(net):
    import torch

    dtype = next(t.dtype for t in (*net.parameters(), *net.buffers()) if t.is_floating_point())

    def act(obs):
        with torch.no_grad():
            return int(net(torch.as_tensor(obs, dtype=dtype)).argmax())
    return act


def _gym_agent(task, algo, seed, spec, n_obs):
    """(learner, exploration, options) of rnql-robust on a gym task; the options are recorded."""
    from torchrl_rnql import make_learner, robust_exploration
    from torchrl_rnql.robust import INPUT_SCALES

    if algo != "rnql-robust":
        raise ValueError(f"{algo} runs as a batch of learners on the gym tasks (run_gym_batch)")
    scale = INPUT_SCALES.get(task)
    learner = make_learner("rnql", n_obs, spec, preset="robust", seed=seed, preset_options={"input_scale": scale})
    return learner, robust_exploration(spec), dict(preset="robust", input_scale=scale)


def run_gym(task, algo, seed, budget, eval_every, fpb, progress=True) -> dict:
    """One run of rnql-robust (its FittedQUpdater has no batched version): a TorchRL Collector of ``fpb``
    frames per batch, each batch to ``updater.step``; every ``eval_every`` frames the greedy evaluation
    (not in the wall time); stops when solved or at ``budget``."""
    import torch
    import tqdm
    from tensordict.nn import TensorDictSequential
    from torchrl.collectors import Collector
    from torchrl.envs import GymEnv

    torch.manual_seed(seed)
    env = GymEnv(task)
    env.set_seed(seed)
    spec, n_obs = env.action_spec, env.observation_spec["observation"].shape[-1]
    learner, explore, options = _gym_agent(task, algo, seed, spec, n_obs)
    collector = Collector(env, TensorDictSequential(learner.actor, explore), frames_per_batch=fpb,
                          total_frames=budget, auto_register_policy_transforms=False)
    act, threshold = _net_act(learner.net), THRESHOLDS[task]
    curve, solved_at, frame, wall, error = [], None, 0, 0.0, None
    bar = tqdm.tqdm(total=budget, desc=f"{task} {algo} seed {seed}", disable=not progress, mininterval=1.0, leave=False)
    t0 = time.perf_counter()
    try:
        for batch in collector:
            frame += batch.numel()
            learner.updater.step(batch)
            explore.step(batch.numel())
            bar.update(batch.numel())
            if frame % eval_every == 0 or frame >= budget:
                wall += time.perf_counter() - t0
                score = greedy_mean(act, task, seed)
                curve.append((frame, score))
                bar.set_postfix(greedy=f"{score:.1f}")
                t0 = time.perf_counter()
                if score >= threshold:
                    solved_at = frame
                    break
    except (ValueError, RuntimeError) as err:  # a diverged fit (non-finite targets or Q-values)
        error = " ".join(str(err).split())[:300]
    wall += time.perf_counter() - t0
    bar.close()
    collector.shutdown()
    return record(task, algo, seed, solved=solved_at is not None, frames_to_solve=solved_at,
                  final=curve[-1][1] if curve else None, threshold=threshold, wall_s=wall, curve=curve,
                  budget=budget, frames=frame, options=options, error=error)


BATCHED_GYM = {
    "rnql": dict(learner=dict(num_hidden=100, gamma=0.99, init_samples=100, alpha=1.0, covariance="shared")),
    "bpql": dict(learner=dict(num_hidden=100, gamma=0.99, lr=0.05)),
    "dqn": dict(learner=dict(gamma=0.99, lr=1e-3, dqn_cells=(128, 128), replay_size=50_000, batch_size=64,
                             target_update=500, max_grad_norm=10.0)),
}
"""The options of rnql / bpql / dqn on the gym tasks (:func:`run_gym_batch`): those of the per-seed runs
(:func:`_gym_agent`, benchmarks/cartpole_learning.py), one transition per update, Boltzmann exploration
for all three (T0 = 1, decay 0.999 per frame, T_min = 0.02): the batched pipeline's. Not tuned."""
BOLTZMANN = dict(temperature=1.0, temperature_min=0.02, decay=0.999)


def _robust_batch(task, n_obs, n_act, seeds, robust: dict):
    """(learner, exploration, options) of rnql-robust for a batch of seeds; ``robust`` overrides preset fields."""
    import dataclasses

    from torchrl_rnql.batched_robust import make_batched_robust_learner
    from torchrl_rnql.robust import INPUT_SCALES, ROBUST

    fields = dict(dict(input_scale=INPUT_SCALES.get(task)), **robust)
    learner, explore = make_batched_robust_learner(n_obs, n_act, seeds, **fields)
    options = dict(dataclasses.asdict(dataclasses.replace(ROBUST, **fields)), preset="robust", batched=True,
                   changed=sorted(robust))
    return learner, explore, options


BATCHED_FIELDS = {
    "rnql": ("num_hidden", "activation", "hidden_scale", "gamma", "init", "init_samples", "alpha", "eta",
             "covariance", "forgetting", "max_trace"),
    "bpql": ("num_hidden", "activation", "hidden_scale", "gamma", "lr"),
    "dqn": ("gamma", "lr", "dqn_cells", "replay_size", "batch_size", "target_update", "max_grad_norm"),
}
"""The ``make_batched_learner`` options of each algorithm that ``--set`` may change (with :data:`BOLTZMANN`'s)."""


def batched_options(task, algo, overrides=None, tuned=False) -> tuple[dict, dict, dict]:
    """``(learner options, Boltzmann options, recorded options)`` of rnql/bpql/dqn on a gym task: the
    untuned :data:`BATCHED_GYM` defaults, with ``tuned`` the configuration benchmarks/gym_tuning.py
    chose from the tuning records (on tasks it tuned), then ``overrides`` (``--set``)."""
    overrides, chosen = dict(overrides or {}), None
    if tuned:
        gym_tuning = _sibling("gym_tuning")
        if task in gym_tuning.TASKS:
            try:
                chosen, tuned_over = gym_tuning.choose(task, algo)
            except gym_tuning.TuningError as err:
                raise UsageError(f"--tuned: {err}") from None
            overrides = {**tuned_over, **overrides}
    learner = dict(BATCHED_GYM[algo]["learner"], **{k: v for k, v in overrides.items() if k not in BOLTZMANN})
    boltzmann = dict(BOLTZMANN, **{k: v for k, v in overrides.items() if k in BOLTZMANN})
    options = dict(learner, boltzmann=boltzmann, updates_per_frame=1, batched=True, changed=sorted(overrides))
    if tuned:
        options["tuned"] = chosen  # None: this task was not tuned (the defaults)
    return learner, boltzmann, options


def run_gym_batch(task, algo, seeds, budget, eval_every, progress=True, robust=None, overrides=None,
                  tuned=False) -> list[dict]:
    """The seeds of rnql/rnql-robust/bpql/dqn on a gym task as one batch of learners (``train_batch``'s pipeline).

    ``SeededVectorEnv`` (copy i reset first with seed i) -> ``make_batched_learner`` + ``BatchedBoltzmann``
    -> ``step_and_maybe_reset`` -> ``updater.step`` (one transition per learner per frame; dqn: into its
    replay, one minibatch step). Every ``eval_every`` frames each unsolved learner's frozen greedy
    policy plays :func:`greedy_mean`'s 10 episodes (not in the wall time); a learner that reaches the
    threshold is solved there and freezes. A learner's wall time is the batch's until it was solved
    (the learners share the loop), as on the robot tasks.
    """
    import torch
    import tqdm
    from tensordict.nn import TensorDictSequential

    from torchrl_rnql.batched import BatchedBoltzmann, make_batched_learner
    from torchrl_rnql.evaluation import GreedyQPolicy
    from torchrl_rnql.vector_env import SeededVectorEnv

    seeds, n = list(seeds), len(seeds)
    torch.manual_seed(seeds[0])
    env = SeededVectorEnv(task, seeds)
    n_obs, n_act = env.observation_spec["observation"].shape[-1], int(env.action_spec.space.n)
    if algo == "rnql-robust":  # the preset (and the task's input scale), epsilon-greedy per learner
        learner, explore, options = _robust_batch(task, n_obs, n_act, seeds, robust or {})
    else:
        fields, boltzmann, options = batched_options(task, algo, overrides, tuned)
        learner = make_batched_learner(algo, n_obs, n_act, seeds, **fields)
        explore = BatchedBoltzmann(seeds, **boltzmann)
    policy = TensorDictSequential(learner.actor, explore)
    threshold, active = THRESHOLDS[task], torch.ones(n, dtype=torch.bool)
    curves, solved_at, walls, frames = [[] for _ in seeds], [None] * n, [0.0] * n, [0] * n
    error, frame, wall = None, 0, 0.0
    bar = tqdm.tqdm(total=budget, desc=f"{task} {algo} x{n}", disable=not progress, mininterval=1.0, leave=False)
    td = env.reset()
    t0 = time.perf_counter()
    try:
        while frame < budget and bool(active.any()):
            frame += 1
            with torch.no_grad():
                td = policy(td)
            transition, td = env.step_and_maybe_reset(td)
            learner.updater.step(transition, active)
            explore.step(1, active)
            bar.update(1)
            if frame % eval_every == 0 or frame == budget:
                wall += time.perf_counter() - t0
                for i in active.nonzero().flatten().tolist():
                    score = greedy_mean(GreedyQPolicy(learner.net.learner(i)), task, seeds[i])
                    curves[i].append((frame, score))
                    walls[i], frames[i] = wall, frame
                    if score >= threshold:
                        solved_at[i] = frame
                        active[i] = False
                bar.set_postfix(solved=sum(s is not None for s in solved_at))
                t0 = time.perf_counter()
    except (ValueError, RuntimeError) as err:  # a diverged fit: the unsolved learners end here
        error = " ".join(str(err).split())[:300]
    bar.close()
    env.close()
    batch = dict(seeds=seeds, wall_s=round(max(walls), 3))  # the whole batch's training wall time
    return [record(task, algo, seed, solved=solved_at[i] is not None, frames_to_solve=solved_at[i],
                   final=curves[i][-1][1] if curves[i] else None, threshold=threshold, wall_s=walls[i],
                   curve=curves[i], budget=budget, frames=frames[i], options=options,
                   error=error if solved_at[i] is None else None, batch=batch)
            for i, seed in enumerate(seeds)]


def run_sb3(task, seed, budget, eval_every, progress=True) -> dict:
    """Stable-Baselines3 DQN with the zoo's hyperparameters, evaluated and stopped as :func:`run_gym`."""
    import gymnasium as gym
    import torch
    import tqdm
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


# ------------------------------------------------------------------------------------ robot tasks
def _protocol(budget: int, success_steps: int):
    from torchrl_rnql.experiments.protocol import Protocol

    return Protocol(avoidance_steps=budget, goal_steps=budget, success_steps=success_steps)


def run_robot(task, algo, seeds, budget, success_steps, modules, robust=None) -> list[dict]:
    """The seeds of ``(task, algo)`` as one batch of learners (the protocol's train_batch units and
    configuration, stop rule check_starts="all"); goal seeking then tests the train and test starts."""
    from torchrl_rnql.experiments.protocol import GOAL_TEST_STARTS, evaluate_trial, train_trial_batch

    kind, proto = ROBOT_KINDS[task], _protocol(budget, success_steps)
    if algo == "sb3-dqn":  # one seed at a time (benchmarks/sb3_robot.py), then tested as the others
        trials = [_sibling("sb3_robot").train_sb3(kind, s, proto, str(modules)) for s in seeds]
    else:
        trials = train_trial_batch(kind, algo, seeds, proto, str(modules),
                                   preset_options=(robust or None) if algo == "rnql-robust" else None)
    walls = [t["train_time_s"] if t["train_time_s"] == t["train_time_s"] else 0.0 for t in trials]
    # the batch's training wall time: its longest learner's (checks excluded, as in each learner's)
    batch = None if algo == "sb3-dqn" else dict(seeds=[int(s) for s in seeds], wall_s=round(max(walls), 3))
    out = []
    for trial, wall in zip(trials, walls):
        curve = trial["learning_curve"]
        common = dict(wall_s=wall, curve=curve, budget=budget, module=trial["checkpoint"],
                      error=trial.get("error") or None, frames=trial["train_steps"], **({"batch": batch} if batch else {}))
        if algo == "rnql-robust" and robust:
            common["options"] = dict(changed=sorted(robust), **robust)
        if algo == "sb3-dqn":
            common["options"] = dict(trial["sb3_options"], net_arch=trial["net_arch"], activation="tanh")
        if kind == "avoidance":
            out.append(record(task, algo, trial["seed"], solved=trial["converged"],
                              frames_to_solve=trial["train_steps"] if trial["converged"] else None,
                              final=curve[-1][1] if curve else 0, threshold=success_steps, **common))
            continue
        tests = evaluate_trial(trial, proto, str(modules))["tests"] if trial["checkpoint"] else {}
        reached = {s: bool(tests.get(s, {}).get("reached", False)) for s in ["train", *GOAL_TEST_STARTS]}
        solved = all(reached.values())
        out.append(record(task, algo, trial["seed"], solved=solved,
                          frames_to_solve=trial["train_steps"] if solved else None,
                          final=sum(reached.values()) / len(reached), threshold=1.0, reached=reached, **common))
    return out


def run_navigation(task, algo, seed, avoid, goal, modules, nav_steps=2000) -> dict:
    """The avoidance and goal-seeking modules of ``(algo, seed)`` switched by eq. 9 from every nav_* start
    (protocol.navigate_trial's runs, for one world); solved when every start reaches the goal."""
    from torchrl_rnql.experiments.checkpoints import load_module
    from torchrl_rnql.experiments.navigation import navigate_lean
    from torchrl_rnql.experiments.protocol import NAV_STARTS

    runs = []
    if avoid["module"] and goal["module"]:
        a, _ = load_module(pathlib.Path(modules) / avoid["module"], task="avoidance")
        g, _ = load_module(pathlib.Path(modules) / goal["module"], task="goal_seeking")
        for world, goal_name in NAV_WORLDS[task.split(":")[1]]:
            for start in NAV_STARTS:
                r, reached = navigate_lean(a, g, world, goal_name, start, max_steps=nav_steps)
                runs.append(dict(world=world, goal=goal_name or "goal", start=start, reached=reached,
                                 collision=bool(r.info["collision"]), steps=r.steps))
    frames = avoid["frames"] + goal["frames"]
    batch = {}  # both modules trained in batches: the two batches' wall times (the seeds of the avoidance one)
    if avoid.get("batch") and goal.get("batch"):
        batch = dict(batch=dict(seeds=avoid["batch"]["seeds"], wall_s=avoid["batch"]["wall_s"] + goal["batch"]["wall_s"]))
    frac = sum(r["reached"] for r in runs) / len(runs) if runs else 0.0
    return record(task, algo, seed, solved=bool(runs) and frac == 1.0, frames_to_solve=frames if frac == 1.0 else None,
                  final=frac, threshold=1.0, wall_s=avoid["wall_s"] + goal["wall_s"], curve=[(frames, frac)],
                  budget=avoid["budget"] + goal["budget"], runs=runs, frames=frames,
                  error=None if runs else "a module failed to start", **batch)


# ---------------------------------------------------------------------------------------- the CLI
class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        raise UsageError(message)


def parse(argv) -> argparse.Namespace:
    p = _Parser(prog="suite.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="*", default=[], help=f"any of {', '.join(TASKS)}")
    p.add_argument("--algos", nargs="*", default=[], help=f"any of {', '.join(ALGOS)}")
    p.add_argument("--seeds", nargs="*", type=int, default=[])
    p.add_argument("--frames", type=int, default=None,
                   help="budget of every run (default: per task and algorithm, see docs/benchmarks.md)")
    p.add_argument("--eval_every", type=int, default=1000, help="frames between greedy evaluations (gym tasks)")
    p.add_argument("--frames_per_batch", type=int, default=50, help="Collector batch of rnql/rnql-robust/bpql/dqn")
    p.add_argument("--success_steps", type=int, default=50_000,
                   help="avoidance: the collision-free greedy steps of the stop rule (the paper's 50,000)")
    p.add_argument("--json", required=True, help="the run records (read, extended, written atomically)")
    p.add_argument("--report", default=None, help="write the report (figures in <its folder>/figures/benchmarks/)")
    p.add_argument("--merge", nargs="+", default=[], help="add the records of these files to --json (no runs)")
    p.add_argument("--no_progress", action="store_true")
    p.add_argument("--drop", nargs="+", default=[], metavar="ALGO",
                   help="first remove every record of these algorithms (on --tasks, if given) from --json "
                        "(to run a changed one again)")
    p.add_argument("--robust", nargs="*", default=[], metavar="FIELD=VALUE",
                   help="rnql-robust: override fields of the preset (tuning runs; recorded in the options)")
    p.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE", dest="overrides",
                   help="rnql/bpql/dqn on the gym tasks: change an option (tuning runs; recorded in the options)")
    p.add_argument("--tuned", action="store_true",
                   help="rnql/bpql/dqn on the gym tasks: the configuration benchmarks/gym_tuning.py chose "
                        "from the tuning seeds' records")
    p.add_argument("--per_seed", action="store_true",
                   help="rnql-robust on a gym task: one Collector run per seed (make_learner) instead of a batch")
    ns = p.parse_args(argv)
    ns.robust = _robust_fields(ns.robust)
    ns.overrides = _batched_fields(ns.overrides, [a for a in ns.algos if a in BATCHED_FIELDS])
    for name, given, known in (("--tasks", ns.tasks, TASKS), ("--algos", ns.algos, ALGOS)):
        unknown = [x for x in given if x not in known]
        if unknown:
            raise UsageError(f"{name}: unknown {unknown}; choose from {list(known)}")
    if (ns.tasks or ns.algos or ns.seeds) and not (ns.tasks and ns.algos and ns.seeds):
        raise UsageError("a run needs --tasks, --algos and --seeds (give none of them to only merge or report)")
    if ns.seeds and (len(set(ns.seeds)) != len(ns.seeds) or min(ns.seeds) < 0):
        raise UsageError(f"--seeds: expected distinct seeds >= 0, got {ns.seeds}")
    for name in ("frames", "eval_every", "frames_per_batch", "success_steps"):
        value = getattr(ns, name)
        if value is not None and value < 1:
            raise UsageError(f"--{name}: must be >= 1, got {value}")
    if ns.eval_every % ns.frames_per_batch:
        raise UsageError(f"--eval_every ({ns.eval_every}) must be a multiple of --frames_per_batch ({ns.frames_per_batch})")
    for path in ns.merge:
        if not pathlib.Path(path).is_file():
            raise UsageError(f"--merge: no file {path}")
    unknown = [a for a in ns.drop if a not in ALGOS]
    if unknown:
        raise UsageError(f"--drop: unknown {unknown}; choose from {list(ALGOS)}")
    if ns.overrides and any(t not in GYM_TASKS for t in ns.tasks):
        raise UsageError("--set applies to the gym tasks (the robot tasks run the protocol's tuned options)")
    if ns.tuned and ns.overrides:
        raise UsageError("--tuned and --set: a tuning run (--set) starts from the untuned defaults")
    if ns.tuned and any(s >= 1000 for s in ns.seeds):
        raise UsageError("--tuned: seeds >= 1000 are the tuning seeds the choice was made on; report others")
    if not (ns.tasks or ns.merge or ns.report or ns.drop):
        raise UsageError("nothing to do: give --tasks/--algos/--seeds, --merge or --report")
    return ns


def _robust_fields(pairs) -> dict:
    """``FIELD=VALUE`` pairs as preset overrides (values parsed as JSON: numbers, lists, true/false)."""
    import dataclasses

    if not pairs:
        return {}

    from torchrl_rnql.robust import ROBUST

    known, out = {f.name for f in dataclasses.fields(ROBUST)}, {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or name not in known:
            raise UsageError(f"--robust: expected FIELD=VALUE with FIELD one of {sorted(known)}, got {pair!r}")
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:
            raise UsageError(f"--robust {name}: {value!r} is not a number, list or true/false") from None
        out[name] = tuple(parsed) if isinstance(parsed, list) else parsed
    from torchrl_rnql.robust import check_refit_options

    p = dataclasses.replace(ROBUST, **out)
    try:
        check_refit_options(ridge=p.ridge, refit_every=p.refit_every, refit_fraction=p.refit_fraction, sweeps=p.sweeps,
                            capacity=p.capacity, deferred_gram=True)
    except (ValueError, TypeError) as err:
        raise UsageError(f"--robust: {err}") from None
    return out


def _batched_fields(pairs, algos) -> dict:
    """``FIELD=VALUE`` pairs (values parsed as JSON) as options of every algorithm in ``algos``."""
    out = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        known = set(BOLTZMANN).union(*(BATCHED_FIELDS[a] for a in algos)) if algos else set()
        if not algos:
            raise UsageError(f"--set applies to {sorted(BATCHED_FIELDS)} on the gym tasks; --algos has none")
        if not sep or name not in known:
            raise UsageError(f"--set: expected FIELD=VALUE with FIELD one of {sorted(known)}, got {pair!r}")
        missing = [a for a in algos if name not in BOLTZMANN and name not in BATCHED_FIELDS[a]]
        if missing:
            raise UsageError(f"--set {name}: not an option of {missing}")
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:  # a bare word: a string option (covariance=per_action)
            parsed = value
        out[name] = tuple(parsed) if isinstance(parsed, list) else parsed
    if out:  # build each algorithm's learner once, tiny, so a bad value is a usage error now, not mid-run
        from torchrl_rnql.batched import BatchedBoltzmann, make_batched_learner

        for algo in algos:
            try:
                make_batched_learner(algo, 2, 2, [0], **{k: v for k, v in out.items() if k not in BOLTZMANN})
                BatchedBoltzmann([0], **{**BOLTZMANN, **{k: v for k, v in out.items() if k in BOLTZMANN}})
            except (ValueError, TypeError) as err:
                raise UsageError(f"--set ({algo}): {err}") from None
    return out


def _say(r: dict) -> None:
    solved = f"solved at {r['frames_to_solve']}" if r["solved"] else "not solved"
    print(f"{r['task']} {r['algo']} seed {r['seed']}: {solved}, final {r['final_greedy_return']}, "
          f"{r['wall_s']:.1f} s{'; error: ' + r['error'] if r.get('error') else ''}", flush=True)


def run(ns) -> list[dict]:
    import torch

    torch.set_num_threads(1)
    path = pathlib.Path(ns.json)
    modules = path.with_name(path.stem + "_modules")
    records, m, progress = load_records(path), meta(), not ns.no_progress

    def done(task, algo, seed):
        return any(key(r) == (task, algo, seed) for r in records)

    def keep(new):
        nonlocal records
        for r in new:
            r["meta"] = dict(m, load_avg=[round(x, 2) for x in os.getloadavg()])  # the machine's load at the end
            _say(r)
        records = save_records(path, new)

    def robot(task, algo, seeds):
        todo = [s for s in seeds if not done(task, algo, s)]
        if todo:
            keep(run_robot(task, algo, todo, ns.frames or default_frames(task, algo), ns.success_steps, modules,
                           ns.robust))

    for task in ns.tasks:
        for algo in ns.algos:
            if (task, algo) in NOT_APPLICABLE:
                print(f"{task} {algo}: not applicable ({NOT_APPLICABLE[(task, algo)]})")
                continue
            skipped = [s for s in ns.seeds if done(task, algo, s)]
            if skipped:
                print(f"{task} {algo}: seeds {skipped} already in {path}, skipped")
            todo = [s for s in ns.seeds if s not in skipped]
            if task in GYM_TASKS:
                import gymnasium as gym

                if gym.spec(task).reward_threshold != THRESHOLDS[task]:  # pragma: no cover - a gymnasium change
                    raise UsageError(f"{task}: gymnasium's reward_threshold is no longer {THRESHOLDS[task]}")
                budget = ns.frames or default_frames(task, algo)
                if (algo in BATCHED_GYM or algo == "rnql-robust" and not ns.per_seed) and todo:  # one batch
                    keep(run_gym_batch(task, algo, todo, budget, ns.eval_every, progress, ns.robust,
                                       ns.overrides, ns.tuned))
                    continue
                for s in todo:
                    keep([run_sb3(task, s, budget, ns.eval_every, progress) if algo == "sb3-dqn" else
                          run_gym(task, algo, s, budget, ns.eval_every, ns.frames_per_batch, progress)])
            elif task in ROBOT_KINDS:
                robot(task, algo, todo)
            elif todo:  # navigation: the two modules of each seed (trained here as batches when missing)
                for module_task in ROBOT_KINDS:
                    robot(module_task, algo, todo)
                by = {key(r): r for r in records}
                keep([run_navigation(task, algo, s, by[("RNQL/Avoidance-v0", algo, s)],
                                     by[("RNQL/GoalSeeking-v0", algo, s)], modules) for s in todo])
    return records


def main(argv=None) -> int:
    try:
        ns = parse(sys.argv[1:] if argv is None else list(argv))
        records = load_records(ns.json)
        if ns.drop:
            records = drop_records(ns.json, ns.drop, ns.tasks)
            print(f"{ns.json}: {len(records)} records after dropping {ns.drop}"
                  + (f" on {ns.tasks}" if ns.tasks else ""))
        if ns.merge:
            records = save_records(ns.json, [r for p in ns.merge for r in load_records(p)])
            print(f"{ns.json}: {len(records)} records")
        if ns.tasks:
            records = run(ns)
        if ns.report:
            print(f"wrote {_sibling('suite_report').write_report(records, ns.report, source=ns.json)}")
    except UsageError as err:
        print(f"suite.py: error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
