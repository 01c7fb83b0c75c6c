"""N behaviour modules trained in one pipeline: the seeds of one configuration, side by side.

The one training loop: :func:`~torchrl_rnql.experiments.training.train` is :func:`train_batch` with one
learner (``N = 1``), for every algorithm and preset::

    SeededVectorEnv (N seeded env copies, one TorchRL env of batch [N])
        -> BatchedOSELMQNet + BatchedBoltzmann (N learners, each with its own RNG stream)
        -> env.step_and_maybe_reset -> batched updater (RNQL: BatchedRLS; BPQL: exact SGD;
           DQN: BatchedMLPQNet + BatchedDQNUpdater, replay, target network, Adam; checked once it learns)
        -> every K steps, each learning learner's frozen greedy check (the stop rule) on the lean path;
           a learner that passes freezes (its weights, covariance and schedule stop changing).

Learner ``i`` computes what the same code computes alone (``N = 1``) with its seed (docs/batched.md).
Its environment copy is reset first with its seed. The run ends when every learner has converged or
after ``max_train_steps`` steps. A learner's ``train_time_s`` is the batch's wall time until it
converged (the learners share the loop), without the greedy checks.
"""
from __future__ import annotations

import dataclasses
import hashlib
import pathlib
import time
from typing import Optional, Sequence

import torch
from tensordict.nn import TensorDictSequential
from tqdm.auto import tqdm

from torchrl_rnql.batched import BatchedBoltzmann, make_batched_learner
from torchrl_rnql.batched_robust import make_batched_robust_learner
from torchrl_rnql.evaluation import GreedyQPolicy
from torchrl_rnql.experiments.behaviours import TASKS, BehaviourTask
from torchrl_rnql.experiments.checkpoints import OutputError, check_fresh_output, save_module
from torchrl_rnql.experiments.config import PRESENTATION_OPTIONS, ConfigError, TrainConfig
from torchrl_rnql.experiments.run_state import check_run_state, load_run_state, restore_rng, save_run_state
from torchrl_rnql.errors import DivergenceError, divergence_message
from torchrl_rnql.experiments.signals import stop_signals
from torchrl_rnql.experiments.training import TrainingInterrupted, TrainResult, state_path_for
from torchrl_rnql.robust import preset_with
from torchrl_rnql.vector_env import SeededVectorEnv

__all__ = ["batch_state_path", "check_batchable", "train_batch"]

_PER_LEARNER = ("seed",)


def check_batchable(cfgs: Sequence[TrainConfig]) -> None:
    """Raise :class:`ConfigError` unless the configurations differ in their seeds only.

    Any ``forgetting`` in ``(0, 1]`` batches (the batched learners' regularised forgetting, with the
    default ``max_trace``, as :func:`~torchrl_rnql.experiments.training.train` runs it).
    """
    if not cfgs:
        raise ConfigError("a batch needs at least one configuration")
    first = {k: v for k, v in dataclasses.asdict(cfgs[0]).items() if k not in _PER_LEARNER}
    for cfg in cfgs[1:]:
        other = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in _PER_LEARNER}
        differ = sorted(k for k in first if first[k] != other[k])
        if differ:
            raise ConfigError(f"a batch's configurations may differ in their seeds only; these differ: {differ}")
    seeds = [c.seed for c in cfgs]
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"a batch's seeds must be distinct, got {seeds}")
    if not 0 < cfgs[0].forgetting <= 1:
        raise ConfigError(f"forgetting: must be in (0, 1], got {cfgs[0].forgetting}")


def batch_state_path(cfgs: Sequence[TrainConfig], out) -> pathlib.Path:
    """Where a batch writes its resumable state: one learner's is ``train``'s
    (``<out>/<run_name>.state.pt``), N learners' ``<out>/<run prefix>_batch<N>_<hash of the seeds>.state.pt``."""
    if len(cfgs) == 1:
        return state_path_for(cfgs[0], out)
    digest = hashlib.sha1(",".join(str(c.seed) for c in cfgs).encode()).hexdigest()[:8]
    return pathlib.Path(out) / f"{cfgs[0].run_name.rsplit('_seed', 1)[0]}_batch{len(cfgs)}_{digest}.state.pt"


def _learner(cfg: TrainConfig, n_obs: int, n_actions: int, seeds):
    """The batched rnql/bpql/dqn learner of ``cfg`` and its Boltzmann exploration."""
    learner = make_batched_learner(cfg.algo, n_obs, n_actions, seeds, num_hidden=cfg.num_hidden,
                                   activation=cfg.activation, hidden_scale=cfg.hidden_scale, gamma=cfg.gamma,
                                   init=cfg.init, init_samples=cfg.init_samples, alpha=cfg.alpha, eta=cfg.eta,
                                   covariance=cfg.covariance, forgetting=cfg.forgetting, lr=cfg.lr,
                                   dqn_cells=(cfg.dqn_cells,) * 2,
                                   replay_size=cfg.replay_size, batch_size=cfg.batch_size,
                                   target_update=cfg.target_update)
    return learner, BatchedBoltzmann(seeds, temperature=cfg.temperature, temperature_min=cfg.temperature_min,
                                     decay=cfg.temperature_decay)


def train_batch(cfgs: Sequence[TrainConfig], out="outputs/train", *, task: Optional[BehaviourTask] = None,
                env_kwargs: Optional[dict] = None, preset_options: Optional[dict] = None,
                overwrite: bool = False, resume=None) -> list[TrainResult]:
    """Train the seeds of one configuration as ``N = len(cfgs)`` learners; one result per learner.

    ``preset_options`` (with ``preset="robust"`` only) override fields of the preset (a tuning run;
    ``gamma`` among them replaces the task's); they are saved in each module's checkpoint.

    Writes ``<out>/<run_name>.pt`` per learner and, with ``tensorboard``, one TensorBoard run per
    learner under ``<out>/tensorboard/``. Every
    ``checkpoint_every`` steps and on SIGINT, SIGTERM or SIGHUP it writes the batch's whole state
    (:func:`batch_state_path`; a signal then raises
    :class:`~torchrl_rnql.experiments.training.TrainingInterrupted`), ``resume=`` that file continues
    the batch bit for bit (the recorded actions are replayed into the environment copies), and a
    fresh batch into an ``out`` that holds its modules or state is refused unless ``overwrite``
    (docs/reliability.md).
    """
    check_batchable(cfgs)
    cfg = cfgs[0]
    if preset_options and cfg.preset != "robust":
        raise ValueError(f"preset_options apply to preset='robust', got preset={cfg.preset!r}")
    preset_options = dict(preset_options or {})
    preset_with(preset_options)  # an unknown field raises before anything is built
    task = task or TASKS[cfg.task]
    out = pathlib.Path(out)
    seeds = [c.seed for c in cfgs]
    n = len(seeds)
    world = cfg.world or task.default_world
    env_kwargs = task.env_options(cfg, env_kwargs)
    state_path = batch_state_path(cfgs, out)
    record = {**dataclasses.asdict(cfg), "seeds": seeds, "preset_options": preset_options}
    state = None
    if resume is not None:
        state = load_run_state(resume)
        recorded = state["config"]
        differ = sorted(k for k, v in record.items() if k not in PRESENTATION_OPTIONS and recorded.get(k) != v)
        if differ:
            raise ConfigError(f"--resume: {resume} was recorded with other options: "
                              + ", ".join(f"{k}={recorded.get(k)!r} (not {record[k]!r})" for k in differ))
        check_run_state(resume, state, world=world, env_kwargs=env_kwargs, task=task.name)
    check_fresh_output(out, [out / f"{c.run_name}.pt" for c in cfgs] + ([state_path] if state is None else []),
                       overwrite=overwrite or state is not None,
                       resume_hint=state_path if state is None and state_path.exists() else None)
    check_env = task.check_env(world, cfg, env_kwargs)
    env = SeededVectorEnv(task.env_id, seeds, max_episode_steps=cfg.max_episode_steps, world=world,
                          start=task.train_start, **env_kwargs)
    n_obs = env.observation_spec["observation"].shape[-1]
    n_actions = int(env.action_spec.space.n)
    if cfg.preset == "robust":  # docs/robust.md: the preset's learner and epsilon-greedy, the task's gamma
        space = env.envs[0].observation_space  # its bounds serve input_scale="auto"
        learner, exploration = make_batched_robust_learner(n_obs, n_actions, seeds,
                                                           observation_bounds=(space.low, space.high),
                                                           **{"gamma": cfg.gamma, **preset_options})
    else:
        learner, exploration = _learner(cfg, n_obs, n_actions, seeds)
    policy = TensorDictSequential(learner.actor, exploration)
    updater = learner.updater
    writers = []
    if cfg.tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writers = [SummaryWriter(str(out / "tensorboard" / c.run_name)) for c in cfgs]

    active = torch.ones(n, dtype=torch.bool)
    steps = torch.zeros(n, dtype=torch.int64)
    collisions = torch.zeros(n, dtype=torch.int64)
    episodes = torch.zeros(n, dtype=torch.int64)
    episode_return = torch.zeros(n, dtype=torch.float64)
    converged = [False] * n
    checks = [0] * n
    curves: list[list[tuple[int, int]]] = [[] for _ in range(n)]
    tracks: list[dict] = [{} for _ in range(n)]  # the last check's compact trajectories, by start
    train_time = [0.0] * n
    check_time = 0.0
    td = env.reset()
    actions: list[torch.Tensor] = []  # every step's actions, (N,): what rebuilds the env copies on resume
    first = 1
    if state is not None:
        if state["observation_size"] != n_obs or state["num_actions"] != n_actions:
            raise ConfigError(f"--resume: {resume} holds {state['observation_size']}-input, {state['num_actions']}-action "
                              f"learners; this task has {n_obs} inputs and {n_actions} actions")
        recorded_actions = state["actions"]
        if recorded_actions.dim() != 2 or recorded_actions.shape[1] != n:
            raise ConfigError(f"--resume: {resume} records actions of shape {tuple(recorded_actions.shape)}, "
                              f"not (steps, {n})")
        for row in recorded_actions.to(torch.int64):  # replay: the env copies go where they were
            td.set("action", row.reshape(env.action_spec.shape).to(env.action_spec.dtype))
            _, td = env.step_and_maybe_reset(td)
            actions.append(row.to(torch.int8).clone())
        c = state["counters"]
        learner.net.load_state_dict(state["loss"])
        updater.load_state_dict(state["updater"])
        exploration.load_state_dict(state["exploration"])
        restore_rng(state["rng"])
        first = c["steps"] + 1
        active = torch.tensor(c["active"], dtype=torch.bool)
        steps = torch.tensor(c["learner_steps"], dtype=torch.int64)
        collisions = torch.tensor(c["collisions_per_learner"], dtype=torch.int64)
        episodes = torch.tensor(c["episodes_per_learner"], dtype=torch.int64)
        episode_return = torch.tensor(c["episode_return"], dtype=torch.float64)
        converged, checks = list(c["converged"]), list(c["checks_per_learner"])
        curves = [[(int(a), int(b)) for a, b in curve] for curve in c["curves"]]
        train_time, check_time = list(c["train_time"]), float(c["check_time"])
    saved_at = [first - 1 if state is not None else None]

    def save_state(step: int) -> None:
        counters = dict(steps=step, collisions=0, episodes=0, checks=0, active=active.tolist(),
                        learner_steps=steps.tolist(), collisions_per_learner=collisions.tolist(),
                        episodes_per_learner=episodes.tolist(), episode_return=episode_return.tolist(),
                        converged=list(converged), checks_per_learner=list(checks),
                        curves=[[list(pt) for pt in curve] for curve in curves], train_time=list(train_time),
                        check_time=check_time, elapsed=time.perf_counter() - t_start - check_time)
        try:
            save_run_state(state_path, config=record, algo=cfg.algo, task=task.name, observation_size=n_obs,
                           num_actions=n_actions, loss=learner.net, updater=updater, exploration=exploration,
                           counters=counters, actions=torch.stack(actions) if actions else torch.zeros(0, n),
                           world=world, env_kwargs=env_kwargs)
        except (OSError, RuntimeError) as err:
            last = (f"the last good state is {state_path} (step {saved_at[0]})" if saved_at[0] is not None
                    else "no state was saved before")
            raise OutputError(f"could not write the {'run' if n == 1 else 'batch'} state {state_path} at learning step {step}: "
                              f"{' '.join(str(err).split()) or type(err).__name__}; {last}") from None
        saved_at[0] = step
    bar = tqdm(total=cfg.max_train_steps, desc=f"{cfg.run_name.rsplit('_seed', 1)[0]} x{n}",
               disable=not cfg.progress, mininterval=0.5)
    t_start = time.perf_counter()
    t_window = t_start  # charts/SPS: frames per second over the last 100 steps
    if state is not None:  # the time already spent counts
        t_start -= float(state["counters"]["elapsed"]) + check_time
        bar.update(first - 1)
    step = first - 1
    with stop_signals() as stop:
        for step in range(first, cfg.max_train_steps + 1):
            with torch.no_grad():
                try:
                    td = policy(td)
                except DivergenceError as err:  # the Q-values overflowed (finite but huge weights)
                    if err.step is not None:
                        raise
                    what = err.what or "the Q-values"
                    raise DivergenceError(divergence_message(what, step - 1, cfg.lr) if cfg.algo != "rnql" else
                                          f"{what} became NaN or inf at learning step {step - 1}: the weights "
                                          "overflowed", step=step - 1, what=what) from None
            actions.append(td["action"].reshape(n).to(torch.int8).clone())
            transition, td = env.step_and_maybe_reset(td)
            metrics = updater.step(transition, active)
            exploration.step(1, active)
            steps += active
            nxt = transition["next"]
            reward = nxt["reward"].reshape(n).to(torch.float64)
            done = nxt["done"].reshape(n) & active
            terminated = nxt["terminated"].reshape(n) & active
            episode_return += reward * active
            if task.name == "avoidance":
                collisions += terminated
            for i in done.nonzero().flatten().tolist():
                episodes[i] += 1
                if writers:
                    writers[i].add_scalar("charts/episodic_return", float(episode_return[i]), int(steps[i]))
                episode_return[i] = 0.0
            if writers and step % 100 == 0:
                boltzmann = hasattr(exploration, "temperature")  # else the robust preset's epsilon-greedy
                temps = (exploration.temperature if boltzmann else exploration.eps).tolist()
                now = time.perf_counter()
                sps, t_window = 100 / max(now - t_window, 1e-9), now
                trace = torch.diagonal(updater.rls.P, dim1=-2, dim2=-1).reshape(n, -1).sum(1).tolist() \
                    if hasattr(updater, "rls") else None
                for i in active.nonzero().flatten().tolist():
                    writers[i].add_scalar("losses/td_loss", float(metrics["td_error"][i]) ** 2, int(steps[i]))
                    writers[i].add_scalar("losses/q_values", float(metrics["q_value"][i]), int(steps[i]))
                    writers[i].add_scalar("charts/temperature" if boltzmann else "charts/epsilon", temps[i], int(steps[i]))
                    writers[i].add_scalar("charts/collisions", int(collisions[i]), int(steps[i]))
                    writers[i].add_scalar("charts/SPS", sps, int(steps[i]))
                    if trace is not None:
                        writers[i].add_scalar("rnql/trace_P", trace[i], int(steps[i]))
                        writers[i].add_scalar("rnql/lsqi_lambda", float(updater.rls.lam[i]), int(steps[i]))
            if step % cfg.check_every == 0:
                ready = active if cfg.algo == "bpql" else active & updater.initialized.reshape(n).cpu()
                t_check = time.perf_counter()
                for i in ready.nonzero().flatten().tolist():
                    check = task.check(check_env, GreedyQPolicy(learner.net.learner(i)), cfg)
                    checks[i] += 1
                    curves[i].append((int(steps[i]), check.curve_steps))
                    tracks[i] = {s: r.track for s, r in check.rollouts.items() if r.track is not None}
                    if writers:
                        writers[i].add_scalar("charts/greedy_check_steps", check.curve_steps, int(steps[i]))
                    if check.passed:
                        converged[i] = True
                        active[i] = False
                        train_time[i] = time.perf_counter() - t_start - check_time
                check_time += time.perf_counter() - t_check
                bar.set_postfix(converged=sum(converged), refresh=False)
            bar.update(1)
            if not bool(active.any()):
                break
            if stop.requested:
                save_state(step)
                bar.close()
                env.close()
                for w in writers:
                    w.close()
                raise TrainingInterrupted(state_path, step, stop.signum)
            if cfg.checkpoint_every and step % cfg.checkpoint_every == 0:
                save_state(step)
    elapsed = time.perf_counter() - t_start - check_time
    bar.close()
    env.close()
    results = []
    for i, c in enumerate(cfgs):
        net = learner.net.learner(i)
        if writers:
            writers[i].add_scalar("charts/converged", float(converged[i]), int(steps[i]))
            writers[i].close()
        module_path = out / f"{c.run_name}.pt"
        try:
            path = save_module(module_path, net, task=task.name, algo=c.algo, config=dataclasses.asdict(c),
                               train_steps=int(steps[i]), converged=converged[i],
                               **({"preset_options": preset_options} if preset_options else {}))
        except (OSError, RuntimeError) as err:  # a full disk: torch.save raises RuntimeError ("unexpected pos")
            try:
                save_state(step)
                kept = f"the run's state is saved in {state_path}: resume it once there is room"
            except OutputError as again:
                kept = str(again)
            raise OutputError(f"could not write the module {module_path}: "
                              f"{' '.join(str(err).split()) or type(err).__name__}; {kept}") from None
        lam = float(updater.rls.lam[i]) if hasattr(updater, "rls") else 0.0
        results.append(TrainResult(
            converged=converged[i], train_steps=int(steps[i]), train_time_s=train_time[i] if converged[i] else elapsed,
            check_time_s=check_time, checks=checks[i], collisions=int(collisions[i]), episodes=int(episodes[i]),
            lsqi_lambda=lam, checkpoint=str(path), tensorboard=str(out / "tensorboard") if writers else "",
            net=net, config=c, learning_curve=curves[i], check_tracks=tracks[i]))
    state_path.unlink(missing_ok=True)  # the batch is over: its modules are the result
    return results
