"""rnql, rnql-robust, bpql and dqn on the gymnasium control tasks (docs/benchmarks.md, "How the runs were made").

The seeds of one algorithm run as one batch of learners (:func:`run_gym_batch`); rnql-robust can also
run one seed at a time through a TorchRL ``Collector`` (:func:`run_gym`, ``--per_seed``). Every
``eval_every`` frames a learner's frozen greedy policy plays :func:`greedy_mean`'s episodes (not in
the wall time); a learner is solved at the first evaluation that reaches its task's threshold.
Under ``protocol="v2"`` (``rnql-bench run --protocol v2``; :mod:`.protocol_v2`) no run stops at a solve:
each trains its whole budget and is judged by :func:`final_score` (:func:`~.records.v2_record`).
"""
from __future__ import annotations

import time

from torchrl_rnql.bench.records import BenchError, record, v2_record
from torchrl_rnql.errors import DivergenceError
from torchrl_rnql.bench.tasks import BATCHED_GYM, BOLTZMANN, EVAL_EPISODES, FINAL_EPISODES, THRESHOLDS


EVAL_SEED_BASE, EVAL_SEED_BLOCK, FINAL_SEED_OFFSET = 10_000, 100, 50
"""Run seed ``s`` owns the reset seeds 10000 + 100 s + [0, 100): its in-training evaluations take the
offsets 0-9 (:func:`greedy_mean`), its held-out :func:`final_score` 50-69, disjoint from the in-training
seeds of every run."""


def reset_seeds(seed: int, episodes: int = EVAL_EPISODES, offset: int = 0) -> list[int]:
    """The evaluation reset seeds 10000 + 100 ``seed`` + ``offset`` + i, i < ``episodes`` (within the run's block)."""
    if not (0 <= offset and offset + episodes <= EVAL_SEED_BLOCK):
        raise ValueError(f"reset seeds beyond the run's block of {EVAL_SEED_BLOCK} (offset {offset}, {episodes} episodes)")
    return [EVAL_SEED_BASE + EVAL_SEED_BLOCK * seed + offset + i for i in range(episodes)]


def greedy_mean(act, task: str, seed: int, episodes: int = EVAL_EPISODES, offset: int = 0) -> float:
    """Mean return of the greedy policy ``act(obs) -> int`` over ``episodes`` episodes of ``task``
    (:func:`~torchrl_rnql.greedy_rollout` each, to the task's own time limit; :func:`reset_seeds`: the
    same 10 at every in-training evaluation of a run)."""
    import gymnasium as gym

    from torchrl_rnql.evaluation import greedy_rollout

    seeds = reset_seeds(seed, episodes, offset)
    env = gym.make(task)
    cap = env.spec.max_episode_steps  # the task's own time limit ends each episode
    total = sum(greedy_rollout(env, act, max_steps=cap, seed=s).total_reward for s in seeds)
    env.close()
    return total / episodes


def final_score(act, task: str, seed: int) -> float:
    """The held-out score of a trained run (suite v2): :func:`greedy_mean` over ``FINAL_EPISODES`` (20)
    episodes whose reset seeds no in-training evaluation uses (:data:`FINAL_SEED_OFFSET`)."""
    return greedy_mean(act, task, seed, FINAL_EPISODES, offset=FINAL_SEED_OFFSET)


def net_act(net, dtype=None, scale=None):
    """The greedy action ``argmax_a Q(obs / scale, a)`` of the torch network ``net`` (eq. 18; the first
    maximiser on ties) as a function of one observation, computed in ``dtype`` (default: the network's)."""
    import torch

    if dtype is None:
        dtype = next(t.dtype for t in (*net.parameters(), *net.buffers()) if t.is_floating_point())

    def act(obs):
        with torch.no_grad():
            return int(net(torch.as_tensor(obs if scale is None else obs / scale, dtype=dtype)).argmax())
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


def run_gym(task, algo, seed, budget, eval_every, fpb, progress=True, protocol="v1") -> dict:
    """One run of rnql-robust through TorchRL's Collector (``--per_seed``): :func:`collector_run` of the
    preset with the task's input scale; stops when solved or at ``budget`` (``protocol="v2"``: trains
    the whole ``budget``, then :func:`final_score`; a :func:`~torchrl_rnql.bench.records.v2_record`)."""
    import torch
    from torchrl.envs import GymEnv

    torch.manual_seed(seed)
    env = GymEnv(task)
    env.set_seed(seed)
    spec, n_obs = env.action_spec, env.observation_spec["observation"].shape[-1]
    learner, explore, options = _gym_agent(task, algo, seed, spec, n_obs)
    v2 = protocol == "v2"
    curve, solved_at, frame, wall, error = collector_run(env, learner, explore, task, seed, budget, eval_every, fpb,
                                                         progress=progress, desc=f"{task} {algo} seed {seed}",
                                                         stop_at_solve=not v2)
    error = None if error is None else " ".join(error.split())[:300]
    if v2:
        return v2_record(task, algo, seed, curve=curve, final_score=final_score(net_act(learner.net), task, seed),
                         threshold=THRESHOLDS[task], wall_s=wall, budget=budget, frames=frame, alone=True,
                         options=options, error=error)
    return record(task, algo, seed, solved=solved_at is not None, frames_to_solve=solved_at,
                  final=curve[-1][1] if curve else None, threshold=THRESHOLDS[task], wall_s=wall, curve=curve,
                  budget=budget, frames=frame, options=options, error=error)


def collector_run(env, learner, explore, task, seed, budget, eval_every, fpb, *, progress=False, desc="",
                  evaluate_at_budget=True, act=None, stop_at_solve=True):
    """Train ``learner`` through a TorchRL ``Collector`` of ``fpb`` frames per batch, each batch to
    ``learner.updater.step``; every ``eval_every`` frames (and at ``budget`` if ``evaluate_at_budget``)
    :func:`greedy_mean` of ``act`` (default: :func:`net_act` of ``learner.net``), not in the wall time;
    stop at the first evaluation that reaches the task's threshold (``stop_at_solve``; else train the whole
    ``budget``, ``solved_at`` the first evaluation that reached it). A diverged fit (``ValueError`` or
    ``RuntimeError``: non-finite targets or Q-values) ends the run with its message.

    Returns ``(curve, solved_at, frames, wall_s, error)``: ``curve`` the ``(frame, greedy mean)`` pairs.
    """
    import tqdm
    from tensordict.nn import TensorDictSequential
    from torchrl.collectors import Collector

    collector = Collector(env, TensorDictSequential(learner.actor, explore), frames_per_batch=fpb,
                          total_frames=budget, auto_register_policy_transforms=False)
    act, threshold = act or net_act(learner.net), THRESHOLDS[task]
    curve, solved_at, frame, wall, error = [], None, 0, 0.0, None
    bar = tqdm.tqdm(total=budget, desc=desc, disable=not progress, mininterval=1.0, leave=False)
    t0 = time.perf_counter()
    try:
        for batch in collector:
            frame += batch.numel()
            learner.updater.step(batch)
            explore.step(batch.numel())
            bar.update(batch.numel())
            if frame % eval_every == 0 or (evaluate_at_budget and frame >= budget):
                wall += time.perf_counter() - t0
                score = greedy_mean(act, task, seed)
                curve.append((frame, score))
                bar.set_postfix(greedy=f"{score:.1f}")
                t0 = time.perf_counter()
                if score >= threshold and solved_at is None:
                    solved_at = frame
                    if stop_at_solve:
                        break
    except (ValueError, RuntimeError) as err:
        error = str(err)
    wall += time.perf_counter() - t0
    bar.close()
    collector.shutdown()
    return curve, solved_at, frame, wall, error


def _robust_batch(task, space, n_act, seeds, robust: dict, protocol: str = "v1"):
    """(learner, exploration, options) of rnql-robust for a batch of seeds; ``robust`` overrides preset fields.

    The input scale: under suite v2 the rule with no per-task constant (``"auto"``, docs/robust.md, "Input
    scales without a table"); under v1, as its records were made, the task's ``INPUT_SCALES`` entry."""
    import dataclasses

    from torchrl_rnql.batched_robust import make_batched_robust_learner
    from torchrl_rnql.robust import INPUT_SCALES, ROBUST

    fields = dict(dict(input_scale="auto" if protocol == "v2" else INPUT_SCALES.get(task)), **robust)
    # input_scale="auto" (no per-task constant) reads the space's bounds, then the replay
    learner, explore = make_batched_robust_learner(space.shape[-1], n_act, seeds,
                                                   observation_bounds=(space.low, space.high), **fields)
    options = dict(dataclasses.asdict(dataclasses.replace(ROBUST, **fields)), preset="robust", batched=True,
                   changed=sorted(robust))
    return learner, explore, options


def batched_options(task, algo, overrides=None, tuned=False, tuning_dir=None) -> tuple[dict, dict, dict]:
    """``(learner options, Boltzmann options, recorded options)`` of rnql/bpql/dqn on a gym task: the
    untuned :data:`~torchrl_rnql.bench.tasks.BATCHED_GYM` defaults, with ``tuned`` the configuration
    :func:`torchrl_rnql.bench.tuning.choose` picks from the tuning records in ``tuning_dir`` (on tasks
    it tuned), then ``overrides`` (``--set``)."""
    overrides, chosen = dict(overrides or {}), None
    if tuned:
        from torchrl_rnql.bench import tuning

        if task in tuning.TASKS:
            try:
                chosen, tuned_over = tuning.choose(task, algo, tuning.TUNE_DIR if tuning_dir is None else tuning_dir)
            except tuning.TuningError as err:
                raise BenchError(f"--tuned: {err}") from None
            overrides = {**tuned_over, **overrides}
    learner = dict(BATCHED_GYM[algo]["learner"], **{k: v for k, v in overrides.items() if k not in BOLTZMANN})
    boltzmann = dict(BOLTZMANN, **{k: v for k, v in overrides.items() if k in BOLTZMANN})
    options = dict(learner, boltzmann=boltzmann, updates_per_frame=1, batched=True, changed=sorted(overrides))
    if tuned:
        options["tuned"] = chosen  # None: this task was not tuned (the defaults)
    return learner, boltzmann, options


def _new_learners(err, stopped) -> bool:
    """Whether the :class:`~torchrl_rnql.errors.DivergenceError` ``err`` names learners not yet ``stopped``."""
    return bool(err.learners) and not bool(stopped[err.learners].all())


def _act(actor, explore, td, stopped, stop):
    """The batch's actions: ``actor`` then ``explore``. A learner whose Q-values overflow (exploration's
    :class:`~torchrl_rnql.errors.DivergenceError`) is stopped by ``stop(err, learners)``, and a stopped
    learner's Q-values are read as zeros, so the others go on; exploration draws nothing before it
    checks, so the retry takes the draws the failed try would have."""
    import torch

    td = actor(td)
    key = explore.action_value_key
    while True:
        if bool(stopped.any()):
            q = td.get(key)
            td.set(key, torch.where(stopped.view(-1, *[1] * (q.ndim - 1)), torch.zeros_like(q), q))
        try:
            return explore(td)
        except DivergenceError as err:
            if not _new_learners(err, stopped):
                raise
            stop(err, err.learners)


def run_gym_batch(task, algo, seeds, budget, eval_every, progress=True, robust=None, overrides=None,
                  tuned=False, tuning_dir=None, protocol="v1", alone=False) -> list[dict]:
    """The seeds of rnql/rnql-robust/bpql/dqn on a gym task as one batch of learners (``train_batch``'s pipeline).

    ``SeededVectorEnv`` (copy i reset first with seed i) -> ``make_batched_learner`` + ``BatchedBoltzmann``
    -> ``step_and_maybe_reset`` -> ``updater.step`` (one transition per learner per frame; dqn: into its
    replay, one minibatch step). Every ``eval_every`` frames each unsolved learner's frozen greedy
    policy plays :func:`greedy_mean`'s 10 episodes (not in the wall time); a learner that reaches the
    threshold is solved there and freezes. A learner's wall time is the batch's until it was solved
    (the learners share the loop), as on the robot tasks. A learner that diverges (its Q-values
    overflow, or its robust refit is not finite) stops there, with its ``error``, and the others go
    on; a diverged gradient step (bpql, dqn) still ends the batch's unsolved learners.
    """
    import torch
    import tqdm

    from torchrl_rnql.batched import BatchedBoltzmann, make_batched_learner
    from torchrl_rnql.evaluation import GreedyQPolicy
    from torchrl_rnql.vector_env import SeededVectorEnv

    seeds, n = list(seeds), len(seeds)
    torch.manual_seed(seeds[0])
    env = SeededVectorEnv(task, seeds)
    n_obs, n_act = env.observation_spec["observation"].shape[-1], int(env.action_spec.space.n)
    if algo == "rnql-robust":  # the preset (and the task's input scale), epsilon-greedy per learner
        learner, explore, options = _robust_batch(task, env.envs[0].observation_space, n_act, seeds, robust or {}, protocol)
    else:
        fields, boltzmann, options = batched_options(task, algo, overrides, tuned, tuning_dir)
        learner = make_batched_learner(algo, n_obs, n_act, seeds, **fields)
        explore = BatchedBoltzmann(seeds, **boltzmann)
    threshold, active = THRESHOLDS[task], torch.ones(n, dtype=torch.bool)
    curves, solved_at, walls, frames = [[] for _ in seeds], [None] * n, [0.0] * n, [0] * n
    error, frame, wall = None, 0, 0.0
    stopped, errors = torch.zeros(n, dtype=torch.bool), [None] * n  # learners that diverged, and why
    ended = [None] * n  # (frames, wall) where a diverged learner stopped

    def stop(err, learners) -> None:
        for i in learners:
            errors[i] = f"frame {frame}: " + " ".join(str(err).split())[:300]
            ended[i] = (frame - 1, wall + time.perf_counter() - t0)  # its last step was frame - 1
        stopped[learners], active[learners] = True, False
    bar = tqdm.tqdm(total=budget, desc=f"{task} {algo} x{n}", disable=not progress, mininterval=1.0, leave=False)
    td = env.reset()
    t0 = time.perf_counter()
    try:
        while frame < budget and bool(active.any()):
            frame += 1
            with torch.no_grad():
                td = _act(learner.actor, explore, td, stopped, stop)
            transition, td = env.step_and_maybe_reset(td)
            try:
                learner.updater.step(transition, active)
            except DivergenceError as err:  # the robust refit's: the step was not applied, for any learner
                if algo != "rnql-robust" or not _new_learners(err, stopped):
                    raise
                stop(err, err.learners)
                if bool(active.any()):
                    learner.updater.step(transition, active)
            explore.step(1, active)
            bar.update(1)
            if frame % eval_every == 0 or frame == budget:
                wall += time.perf_counter() - t0
                for i in active.nonzero().flatten().tolist():
                    score = greedy_mean(GreedyQPolicy(learner.net.learner(i)), task, seeds[i])
                    curves[i].append((frame, score))
                    walls[i], frames[i] = wall, frame
                    if score >= threshold and solved_at[i] is None:
                        solved_at[i] = frame
                        active[i] = protocol == "v2"  # v2: a solved learner keeps learning
                bar.set_postfix(solved=sum(s is not None for s in solved_at))
                t0 = time.perf_counter()
    except (ValueError, RuntimeError) as err:  # a diverged gradient step: the unsolved learners end here
        error = " ".join(str(err).split())[:300]
    bar.close()
    env.close()
    if protocol == "v2":
        if error:  # a diverged fit stopped the batch: its training since the last evaluation counts
            wall += time.perf_counter() - t0
        batch = dict(seeds=seeds, n=n, wall_s=round(wall, 3))
        return [v2_record(task, algo, seed, curve=curves[i], threshold=threshold, wall_s=(ended[i] or (0, wall))[1],
                          budget=budget, frames=(ended[i] or (frame,))[0], alone=alone, batch=batch, options=options,
                          error=errors[i] or error,
                          final_score=final_score(GreedyQPolicy(learner.net.learner(i)), task, seed))
                for i, seed in enumerate(seeds)]
    batch = dict(seeds=seeds, wall_s=round(max(walls), 3))  # the whole batch's training wall time
    return [record(task, algo, seed, solved=solved_at[i] is not None, frames_to_solve=solved_at[i],
                   final=curves[i][-1][1] if curves[i] else None, threshold=threshold, wall_s=walls[i],
                   curve=curves[i], budget=budget, frames=frames[i], options=options,
                   error=errors[i] or (error if solved_at[i] is None else None), batch=batch)
            for i, seed in enumerate(seeds)]
