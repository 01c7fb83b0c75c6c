"""The online training loop of one behaviour module (``rnql-train``; docs/experiments.md).

One flat loop, CleanRL style, built on TorchRL pieces::

    GymEnv -> Collector(frames_per_batch=1) -> policy = QValueActor + BoltzmannModule (eq. 19-20)
           -> learner.updater.step(batch)   (RNQL: OSELMUpdater; BPQL: DQNLoss + SGD)
           -> every K steps a frozen greedy check (the stop rule) on the lean numpy path

Training time counts the loop (collection and learning), not the greedy checks.
"""
from __future__ import annotations

import collections
import dataclasses
import pathlib
import sys
import time
from typing import Optional

import numpy as np
import torch
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import GymEnv
from tqdm.auto import tqdm

from torchrl_rnql.evaluation import GreedyQPolicy
from torchrl_rnql.experiments.behaviours import TASKS, BehaviourTask
from torchrl_rnql.experiments.checkpoints import OutputError, check_fresh_output, save_module
from torchrl_rnql.experiments.config import PRESENTATION_OPTIONS, ConfigError, TrainConfig
from torchrl_rnql.experiments.run_state import check_run_state, load_run_state, restore_rng, save_run_state
from torchrl_rnql.experiments.signals import Interrupted, stop_signals
from torchrl_rnql.exploration import BoltzmannModule
from torchrl_rnql.learners import make_learner
from torchrl_rnql.modules import OSELMQNet
from torchrl_rnql.updaters import DivergenceError, divergence_message

__all__ = ["TrainResult", "TrainingInterrupted", "report", "state_path_for", "train"]


@dataclasses.dataclass
class TrainResult:
    """What a training run did: whether it converged, how long it took, and where its module is."""

    converged: bool
    train_steps: int
    train_time_s: float
    check_time_s: float
    checks: int
    collisions: int
    episodes: int
    lsqi_lambda: float
    checkpoint: str
    tensorboard: str
    net: OSELMQNet
    config: TrainConfig
    learning_curve: list = dataclasses.field(default_factory=list)
    """``(learning step, value)`` at each check: the steps the greedy run from the first check start
    moved before a collision, a stall or the cap (avoidance), or its steps to the goal, else the cap
    (goal seeking); ``BehaviourTask.curve``"""


class TrainingInterrupted(Interrupted):
    """Training stopped by SIGINT, SIGTERM or SIGHUP after saving its state; resume it from :attr:`state_path`."""

    def __init__(self, state_path: pathlib.Path, steps: int, signum: int = 2) -> None:
        import signal

        super().__init__(signum, f"{signal.Signals(signum).name} after {steps} learning steps; state saved to "
                                 f"{state_path}")
        self.state_path = pathlib.Path(state_path)
        self.steps = steps


def state_path_for(cfg: TrainConfig, out) -> pathlib.Path:
    """Where a run writes its resumable state: ``<out>/<run_name>.state.pt``."""
    return pathlib.Path(out) / f"{cfg.run_name}.state.pt"


class _ReplayThenPolicy(TensorDictModuleBase):
    """The training policy, preceded by a replay of recorded actions (to rebuild the env on resume).

    While actions remain, the actor computes its Q-values (no randomness) and the recorded action
    replaces the exploring one; afterwards the policy acts as usual.
    """

    def __init__(self, actor, policy, actions, action_spec) -> None:
        super().__init__()
        self.actor, self.policy = actor, policy
        self.in_keys, self.out_keys = policy.in_keys, policy.out_keys
        self.queue = collections.deque(actions)
        self._dtype, self._shape = action_spec.dtype, action_spec.shape
        self.armed = False  # the collector probes its policy when it is built: those calls replay nothing

    def forward(self, tensordict):
        if not self.queue or not self.armed:
            return self.policy(tensordict)
        tensordict = self.actor(tensordict)
        shape = (*tensordict.batch_size, *self._shape)
        tensordict.set("action", torch.full(shape, self.queue.popleft(), dtype=self._dtype))
        return tensordict


def train(cfg: TrainConfig, out="outputs/train", *, task: Optional[BehaviourTask] = None,
          env_kwargs: Optional[dict] = None, resume=None, overwrite: bool = False) -> TrainResult:
    """Train one behaviour module online until the stop rule holds or ``cfg.max_train_steps`` pass.

    Writes ``<out>/<run_name>.pt`` (the module) and, with ``cfg.tensorboard``,
    ``<out>/tensorboard/<run_name>/``. Every ``cfg.checkpoint_every`` steps (and on SIGINT) it writes
    its whole state to ``<out>/<run_name>.state.pt``; ``resume=`` that file continues the run
    exactly as if it had not stopped (the same final weights), and the file is removed when the run
    ends. On SIGINT, SIGTERM or SIGHUP it saves, then raises :class:`TrainingInterrupted`. A fresh
    run (no ``resume``) into an ``out`` that holds this run name's module or state is refused
    (:class:`~torchrl_rnql.experiments.checkpoints.OutputError`) unless ``overwrite``; ``out`` is
    probed for writing before anything trains (docs/reliability.md). ``task`` overrides
    ``cfg.task`` (for custom tasks). ``algo="dqn"`` trains through
    :func:`~torchrl_rnql.experiments.batched_training.train_batch` (one learner), not here.
    """
    if cfg.algo == "dqn" or cfg.preset != "none":
        raise ConfigError(f"{'algo dqn' if cfg.algo == 'dqn' else 'preset ' + cfg.preset}: train() runs rnql and "
                          "bpql; it trains through train_batch([cfg], out) (rnql-train does that; docs/batched.md)")
    task = task or TASKS[cfg.task]
    out = pathlib.Path(out)
    state_path = state_path_for(cfg, out)
    module_path = out / f"{cfg.run_name}.pt"
    state = None
    world = cfg.world or task.default_world
    env_kwargs = task.env_options(cfg, env_kwargs)
    if resume is not None:
        state = load_run_state(resume)
        recorded = state["config"]
        differ = sorted(k for k, v in dataclasses.asdict(cfg).items()
                        if k not in PRESENTATION_OPTIONS and recorded.get(k) != v)
        if differ:
            raise ConfigError(f"--resume: {resume} was recorded with other options: "
                              + ", ".join(f"{k}={recorded.get(k)!r} (not {getattr(cfg, k)!r})" for k in differ))
        check_run_state(resume, state, world=world, env_kwargs=env_kwargs, task=task.name)
    check_fresh_output(out, [module_path] + ([state_path] if state is None else []), overwrite=overwrite or state is not None,
                       resume_hint=state_path if state is None and state_path.exists() else None)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    check_env = task.check_env(world, cfg, env_kwargs)
    env = GymEnv(task.env_id, world=world, start=task.train_start, max_episode_steps=cfg.max_episode_steps,
                 categorical_action_encoding=True, **env_kwargs)
    env.set_seed(cfg.seed)
    n_obs = env.observation_spec["observation"].shape[-1]

    # The paper's setting: bootstrap from the online network (no target copy), one row at a time.
    learner = make_learner(
        cfg.algo, n_obs, env.action_spec, num_hidden=cfg.num_hidden, activation=cfg.activation,
        hidden_scale=cfg.hidden_scale, seed=cfg.seed, gamma=cfg.gamma, delay_value=False, init=cfg.init,
        init_samples=cfg.init_samples, alpha=cfg.alpha, eta=cfg.eta, forgetting=cfg.forgetting,
        covariance=cfg.covariance, chunk_size=1, lr=cfg.lr,
    )
    net, updater = learner.net, learner.updater
    exploration = BoltzmannModule(env.action_spec, temperature=cfg.temperature,
                                  temperature_min=cfg.temperature_min, decay=cfg.temperature_decay)
    policy = TensorDictSequential(learner.actor, exploration)
    if state is not None and (state["observation_size"] != n_obs or state["num_actions"] != net.num_actions):
        raise ConfigError(f"--resume: {resume} holds a {state['observation_size']}-input, {state['num_actions']}-action "
                          f"learner; this task has {n_obs} inputs and {net.num_actions} actions")
    actions: list[int] = [int(a) for a in state["actions"].tolist()] if state is not None else []
    replay = _ReplayThenPolicy(learner.actor, policy, actions, env.action_spec)

    run_name = cfg.run_name
    logger = None
    tb_dir = ""
    if cfg.tensorboard:
        from torchrl.record.loggers import get_logger

        tb_dir = str(out / "tensorboard")
        logger = get_logger("tensorboard", logger_name=tb_dir, experiment_name=run_name)
        if state is None:
            logger.log_hparams({k: v for k, v in dataclasses.asdict(cfg).items() if not isinstance(v, bool)})

    counters = dict(steps=0, collisions=0, episodes=0, checks=0, episode_return=0.0, check_time=0.0,
                    train_time=0.0, learning_curve=[])

    def restore() -> None:
        learner.loss.load_state_dict(state["loss"])
        updater.load_state_dict(state["updater"])
        exploration.load_state_dict(state["exploration"])
        counters.update(state["counters"])
        restore_rng(state["rng"])

    saved_at = [int(state["counters"]["steps"]) if state is not None else None]

    def save_state() -> pathlib.Path:
        try:
            path = save_run_state(
                state_path, config=dataclasses.asdict(cfg), algo=cfg.algo, task=task.name, observation_size=n_obs,
                num_actions=net.num_actions, loss=learner.loss, updater=updater, exploration=exploration,
                counters={**counters, "train_time": counters["train_time"] + time.perf_counter() - t_start - check_time},
                actions=actions, world=world, env_kwargs=env_kwargs)
        except (OSError, RuntimeError) as err:  # a full disk: torch.save raises RuntimeError ("unexpected pos")
            last = (f"the last good state is {state_path} (step {saved_at[0]})" if saved_at[0] is not None
                    else "no state was saved before")
            raise OutputError(f"could not write the run state {state_path} at learning step {counters['steps']}: "
                              f"{' '.join(str(err).split()) or type(err).__name__}; {last}") from None
        saved_at[0] = counters["steps"]
        return path

    collector = Collector(env, replay, frames_per_batch=1, total_frames=cfg.max_train_steps,
                          auto_register_policy_transforms=False)
    replay.armed = True
    to_replay = len(actions)
    if state is not None and to_replay == 0:
        restore()
    bar = tqdm(total=cfg.max_train_steps, initial=to_replay, desc=run_name, disable=not cfg.progress, mininterval=0.5)
    converged = False
    metrics = {}
    check_time = 0.0
    t_start = time.perf_counter()
    t_window, steps_window = t_start, counters["steps"]
    signals = stop_signals()
    stop = signals.__enter__()
    try:
        for batch in collector:
            if to_replay:
                to_replay -= 1
                if to_replay == 0:
                    restore()  # the env is where it was; the learner, schedule and RNGs are restored
                    t_start, check_time = time.perf_counter(), 0.0
                    t_window, steps_window = t_start, counters["steps"]
                continue
            metrics = updater.step(batch)
            exploration.step(1)
            actions.append(int(batch["action"].reshape(-1)[0]))
            counters["steps"] += 1
            steps = counters["steps"]
            nxt = batch["next"]
            counters["episode_return"] += float(nxt["reward"].sum())
            if bool(nxt["done"].any()):
                counters["episodes"] += 1
                if bool(nxt["terminated"].any()) and task.name == "avoidance":
                    counters["collisions"] += 1
                if logger is not None:
                    logger.log_scalar("charts/episodic_return", counters["episode_return"], step=steps)
                counters["episode_return"] = 0.0
            if logger is not None and steps % 100 == 0:
                now = time.perf_counter()
                logger.log_scalar("charts/SPS", (steps - steps_window) / max(now - t_window, 1e-9), step=steps)
                t_window, steps_window = now, steps
                logger.log_scalar("losses/td_loss", float(metrics["td_loss"]), step=steps)
                if "q_values" in metrics.keys():
                    logger.log_scalar("losses/q_values", float(metrics["q_values"]), step=steps)
                if "trace_P" in metrics.keys():
                    logger.log_scalar("rnql/lsqi_lambda", float(metrics["lsqi_lambda"]), step=steps)
                    logger.log_scalar("rnql/trace_P", float(metrics["trace_P"]), step=steps)
                logger.log_scalar("charts/temperature", exploration.temperature, step=steps)
                logger.log_scalar("charts/collisions", counters["collisions"], step=steps)
            if learner.ready and steps % cfg.check_every == 0:
                t_check = time.perf_counter()
                check = task.check(check_env, GreedyQPolicy(net), cfg)
                check_time += time.perf_counter() - t_check
                counters["checks"] += 1
                counters["learning_curve"].append([steps, check.curve_steps])
                if logger is not None:
                    logger.log_scalar("charts/greedy_check_steps", check.curve_steps, step=steps)
                bar.set_postfix(T=f"{exploration.temperature:.3f}", check=check.curve_steps,
                                collisions=counters["collisions"], refresh=False)
                if check.passed:
                    converged = True
                    break
            bar.update(1)
            if stop.requested:
                save_state()
                raise TrainingInterrupted(state_path, steps, stop.signum)
            if cfg.checkpoint_every and steps % cfg.checkpoint_every == 0:
                save_state()
    except DivergenceError as err:
        if err.step is not None:
            raise
        # the policy's Q-values overflowed (finite but huge weights), before the next update saw them
        steps = counters["steps"]
        message = (divergence_message("the Q-values", steps, cfg.lr) if cfg.algo == "bpql" else
                   f"the Q-values became NaN or inf at learning step {steps}: the weights overflowed")
        raise DivergenceError(message, step=steps) from None
    finally:
        signals.__exit__(None, None, None)
        bar.close()
        collector.shutdown()
        env.close()
        if logger is not None:
            logger.experiment.flush()
    train_time = counters["train_time"] + time.perf_counter() - t_start - check_time
    steps = counters["steps"]
    lam = float(updater.rls.lam) if hasattr(updater, "rls") else 0.0
    if logger is not None:
        logger.log_scalar("charts/converged", float(converged), step=steps)
        logger.experiment.flush()

    try:
        path = save_module(module_path, net, task=task.name, algo=cfg.algo, config=dataclasses.asdict(cfg),
                           train_steps=steps, converged=converged)
    except (OSError, RuntimeError) as err:
        try:
            save_state()
            kept = f"its state is saved in {state_path}: resume it once there is room"
        except OutputError as again:
            kept = str(again)
        raise OutputError(f"could not write the module {module_path}: "
                          f"{' '.join(str(err).split()) or type(err).__name__}; {kept}") from None
    state_path.unlink(missing_ok=True)  # the run is over: its module is the result
    return TrainResult(converged=converged, train_steps=steps, train_time_s=train_time,
                       check_time_s=counters["check_time"] + check_time, checks=counters["checks"],
                       collisions=counters["collisions"], episodes=counters["episodes"], lsqi_lambda=lam,
                       checkpoint=str(path), tensorboard=tb_dir, net=net, config=cfg,
                       learning_curve=[(int(a), int(b)) for a, b in counters["learning_curve"]])


def report(result: TrainResult, out=None) -> None:
    """One paragraph on a finished run: status, steps, times, and what it wrote (to ``out``, default stdout)."""
    out = sys.stdout if out is None else out
    cfg = result.config
    algo = f"{cfg.algo}/{cfg.init}" if cfg.algo == "rnql" else cfg.algo
    algo = f"{cfg.algo} (preset {cfg.preset})" if cfg.preset != "none" else algo
    status = "converged" if result.converged else "did NOT converge"
    print(f"{cfg.task} {algo} seed {cfg.seed}: {status} after {result.train_steps} learning steps, "
          f"{result.train_time_s:.1f} s of training (+{result.check_time_s:.1f} s in {result.checks} greedy "
          f"checks), {result.collisions} collisions", file=out)
    print(f"wrote {result.checkpoint}", file=out)
    if result.tensorboard:
        print(f"wrote TensorBoard logs to {result.tensorboard} (tensorboard --logdir {result.tensorboard})", file=out)
