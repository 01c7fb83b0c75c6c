"""Greedy evaluation off the tensordict path: rollouts, stop rules and trial statistics.

The paper's protocol (docs/experiments.md) runs frozen greedy policies for up to 50,000 steps, many times per
trial. Through a TorchRL ``Collector`` each step builds tensordicts (about 1 ms a step here); through
a plain gymnasium loop with a numpy copy of the network it costs tens of microseconds. Training stays
on the TorchRL path; these frozen evaluations take the lean one. ``tests/test_evaluation.py`` checks
that both paths choose the same actions.

Any gymnasium environment with a discrete action space works. Lockstep runs of the robot envs step
as one :class:`rnql_envs.vector.RobotVectorEnv` (the avoidance step in C where it is built), with
the same results bit for bit.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Optional, Sequence

import numpy as np
import torch

__all__ = ["GreedyQPolicy", "Rollout", "TrialSummary", "greedy_rollout", "lockstep_rollouts", "summarize_trials"]


_NUMPY_ACTIVATIONS = {torch.nn.Tanh: np.tanh, torch.nn.ReLU: lambda z: np.maximum(z, 0.0),
                      torch.nn.Sigmoid: lambda z: 1.0 / (1.0 + np.exp(-z)), torch.nn.Identity: lambda z: z}


def _mlp_layers(net: torch.nn.Sequential) -> list:
    """``[(weight, bias, activation), ...]`` in float64 numpy; TypeError for anything but Linear + activations."""
    layers = []
    for module in net:
        if isinstance(module, torch.nn.Linear):
            bias = module.bias.detach().cpu().numpy().astype(np.float64) if module.bias is not None else 0.0
            layers.append([module.weight.detach().cpu().numpy().astype(np.float64), bias, _NUMPY_ACTIVATIONS[torch.nn.Identity]])
        elif type(module) in _NUMPY_ACTIVATIONS and layers:
            layers[-1][2] = _NUMPY_ACTIVATIONS[type(module)]
        else:
            raise TypeError(f"GreedyQPolicy copies Linear layers followed by Tanh, ReLU or Sigmoid, got {module!r}")
    if not layers:
        raise TypeError("GreedyQPolicy: the Sequential holds no Linear layer")
    return [tuple(layer) for layer in layers]


class GreedyQPolicy:
    """A frozen numpy copy of an :class:`~torchrl_rnql.OSELMQNet` acting greedily (eq. 18).

    ``policy(observation) -> int`` is ``argmax_a Q(s, a)`` (the first maximiser on ties), computed in
    float64 exactly as the network computes it. The weights are copied at construction: later
    training does not change this policy. A DQN's ``torchrl.modules.MLP`` (or any ``nn.Sequential``
    of ``Linear`` layers and tanh, ReLU or sigmoid activations) works too: its float32 weights in
    float64, so it takes the torch forward's actions except where two Q-values tie to float32
    rounding (docs/batched.md, "Batched DQN").

    Args:
        net: the Q-network (an ``OSELMQNet``, with fixed or trained hidden weights, or an MLP).

    Keyword Args:
        observation_slice: the part of the observation the network reads (the behaviour switch feeds
            each module its own slice of the navigation observation).
    """

    def __init__(self, net: torch.nn.Module, *, observation_slice: slice = slice(None)) -> None:
        self.observation_slice = observation_slice
        self.layers = None
        if not hasattr(net, "hidden") and isinstance(net, torch.nn.Sequential):
            self.layers = _mlp_layers(net)
            return
        hidden = net.hidden
        self.activation = hidden.activation
        self.weight = hidden.weight.detach().cpu().numpy().astype(np.float64)
        self.bias = hidden.bias.detach().cpu().numpy().astype(np.float64)
        self.beta = net.beta.detach().cpu().numpy().astype(np.float64)

    def q_values(self, observation: np.ndarray) -> np.ndarray:
        """``Q(s, .)`` for one observation (1-D) or a batch (2-D).

        Every row is computed exactly as it would be alone: the products are ``numpy.einsum``
        contractions (no BLAS), whose result for a row does not depend on the rows beside it, so a
        batch of lockstep runs (:func:`lockstep_rollouts`) takes the actions that each run takes by
        itself (``tests/test_evaluation.py`` checks this bit for bit).
        """
        x = np.asarray(observation, dtype=np.float64)[..., self.observation_slice]
        if self.layers is not None:
            for weight, bias, activation in self.layers:
                x = activation(np.einsum("...k,lk->...l", x, weight) + bias)
            return x
        if self.activation == "rbf":
            h = np.exp(-self.bias * ((x[..., None, :] - self.weight) ** 2).sum(-1))
        else:
            z = np.einsum("...k,lk->...l", x, self.weight) + self.bias
            h = 1.0 / (1.0 + np.exp(-z)) if self.activation == "sigmoid" else np.tanh(z)
        return np.einsum("...l,la->...a", h, self.beta)

    def actions(self, observations: np.ndarray) -> np.ndarray:
        """The greedy action of each row of a batch ``(B, obs)``, int64 ``(B,)``; row ``i`` is ``self(observations[i])``."""
        return np.argmax(self.q_values(observations), axis=-1)

    def __call__(self, observation: np.ndarray) -> int:
        return int(np.argmax(self.q_values(observation)))


@dataclasses.dataclass
class Rollout:
    """One greedy episode.

    Attributes:
        steps: environment steps taken.
        terminated: the episode ended in a terminal state (collision or goal).
        truncated: it hit ``max_steps`` (or the environment's own time limit).
        total_reward: the undiscounted return.
        info: the last ``info`` dict.
        trajectory: the recorded ``info[record]`` values, one row per state (start included), or None.
        stopped: the ``until`` condition of :func:`greedy_rollout` ended it (the experiments' stall
            rule), not the environment (``terminated`` is then True as well).
        ending: which test of ``until`` ended it, where ``until`` says (its ``ending``:
            :class:`~torchrl_rnql.experiments.behaviours.StallDetector`'s ``"stall"`` or ``"orbit"``).
        track: the compact trajectory ``until`` kept (its ``track``: ``[x, y]`` every
            ``sample_every`` steps), or None.
    """

    steps: int
    terminated: bool
    truncated: bool
    total_reward: float
    info: dict
    trajectory: Optional[np.ndarray] = None
    stopped: bool = False
    ending: Optional[str] = None
    track: Optional[list] = None

    @property
    def outcome(self) -> str:
        """How the run ended: ``"stall"`` (``until`` stopped it: a stall or an orbit, see ``ending``), ``"collision"`` (a terminal state
        whose ``info["collision"]`` is true), ``"reached"`` (any other terminal state: the goal) or
        ``"cap"`` (``max_steps`` or the environment's own time limit)."""
        if self.stopped:
            return "stall"
        if self.terminated:
            return "collision" if self.info.get("collision") else "reached"
        return "cap"


def greedy_rollout(
    env: Any,
    policy: Callable[[np.ndarray], int],
    *,
    max_steps: int,
    seed: Optional[int] = None,
    options: Optional[dict] = None,
    record: Optional[str] = None,
    until: Optional[Callable[[dict], bool]] = None,
) -> Rollout:
    """Run ``policy`` from ``env.reset(seed, options)`` until termination or ``max_steps`` steps.

    Args:
        env: a gymnasium environment (use ``env.unwrapped`` to skip wrapper overhead; ``max_steps``
            is the time limit then).
        policy: maps an observation to a discrete action index.

    Keyword Args:
        max_steps: the step cap (the paper's 50,000 s of moving time is 50,000 steps).
        seed, options: forwarded to ``env.reset``.
        record: an ``info`` key to record every step (e.g. ``"pose"`` for trajectory figures).
        until: an extra stop condition on ``info``, asked after each step that did not reach a
            terminal state (counts as terminated; the rollout's ``stopped`` says it fired).
    """
    obs, info = env.reset(seed=seed, options=options)
    trajectory = [np.array(info[record], dtype=np.float64)] if record else None
    total = 0.0
    terminated = truncated = stopped = False
    steps = 0
    step = env.step
    while steps < max_steps:
        obs, reward, terminated, truncated, info = step(policy(obs))
        steps += 1
        total += float(reward)
        if trajectory is not None:
            trajectory.append(np.array(info[record], dtype=np.float64))
        if until is not None and not terminated and until(info):
            terminated = stopped = True
        if terminated or truncated:
            break
    else:
        truncated = True
    return Rollout(
        steps=steps,
        terminated=bool(terminated),
        truncated=bool(truncated and not terminated),
        total_reward=total,
        info=info,
        trajectory=np.stack(trajectory) if trajectory is not None else None,
        stopped=stopped,
        **_until_fields(until, stopped),
    )


def _until_fields(until, stopped: bool) -> dict:
    """A run's ``ending`` and ``track`` from its ``until`` (where it keeps them)."""
    track = getattr(until, "track", None)
    return dict(ending=getattr(until, "ending", None) if stopped else None,
                track=list(track) if track is not None else None)


def lockstep_rollouts(
    envs: Sequence[Any],
    policy: Callable[[np.ndarray], int],
    *,
    max_steps: int,
    options: Optional[Sequence[Optional[dict]]] = None,
    untils: Optional[Sequence[Optional[Callable[[dict], bool]]]] = None,
    failed: Optional[Callable[[Rollout], bool]] = None,
    compiled: bool = True,
) -> list[Optional[Rollout]]:
    """Greedy runs of one frozen ``policy`` on several environments at once, advanced in lockstep.

    Run ``k`` is ``greedy_rollout(envs[k], policy, max_steps=max_steps, options=options[k],
    until=untils[k])`` step for step; the runs only share the policy's forward pass: each step asks
    ``policy.actions`` (:meth:`GreedyQPolicy.actions`) once for the observations of all running
    runs, where the policy has it (else ``policy`` once per run). That is what makes many long
    greedy runs cheap (docs/performance.md, "Greedy evaluation path").

    Args:
        envs: one gymnasium environment per run (``env.unwrapped`` for speed).
        policy: observation -> action index, optionally with ``actions(batch) -> indices``.

    Keyword Args:
        max_steps: the step cap of every run.
        options: ``env.reset`` options per run (None: none).
        untils: an extra stop condition per run, as ``greedy_rollout``'s ``until`` (fresh ones:
            they may keep state, as :class:`~torchrl_rnql.experiments.behaviours.StallDetector`).
        failed: asked of each run as it ends; once a run has failed, the runs stop after the step
            in which it ended, and those still running get ``None`` (the stop rule's early exit).
        compiled: where every env is an unwrapped robot env, ``policy`` has ``actions`` and every
            ``until`` is the same fresh stall rule (``stall_rule()``), step the envs as one
            :class:`rnql_envs.vector.RobotVectorEnv` (the avoidance step in C where it is built):
            the same runs, the same rewards and the envs left in the same state, bit for bit, at
            about twice the steps per second (docs/performance.md, "Greedy evaluation path").
            False: always each env's own ``step`` and the ``untils`` themselves.

    Returns:
        one :class:`Rollout` (or ``None``, see ``failed``) per environment, in order.
    """
    n = len(envs)
    options = list(options) if options is not None else [None] * n
    untils = list(untils) if untils is not None else [None] * n
    if len(options) != n or len(untils) != n:
        raise ValueError(f"lockstep_rollouts: {n} environments but {len(options)} options and {len(untils)} untils")
    batch = getattr(policy, "actions", None)
    if compiled and batch is not None and max_steps >= 1 and n:
        rules = [getattr(until, "stall_rule", lambda: None)() if until is not None else (0, 0.0) for until in untils]
        vec = _robot_vector_env(envs, rules) if all(r is not None for r in rules) else None
        if vec is not None:
            return _lockstep_vector(vec, batch, max_steps, options, failed, untils)
    obs, infos, totals = [None] * n, [None] * n, [0.0] * n
    for k, env in enumerate(envs):
        obs[k], infos[k] = env.reset(options=options[k])
    out: list[Optional[Rollout]] = [None] * n
    running, steps, stop = list(range(n)), 0, False
    while running and not stop and steps < max_steps:
        steps += 1
        if batch is not None:
            acts = batch(np.stack([obs[k] for k in running])).tolist()
        else:
            acts = [policy(obs[k]) for k in running]
        still = []
        for k, action in zip(running, acts):
            obs[k], reward, terminated, truncated, info = envs[k].step(action)
            totals[k] += float(reward)
            infos[k] = info
            stopped = False
            until = untils[k]
            if until is not None and not terminated and until(info):
                terminated = stopped = True
            if terminated or truncated:
                out[k] = Rollout(steps=steps, terminated=bool(terminated), truncated=bool(truncated and not terminated),
                                 total_reward=totals[k], info=info, stopped=stopped, **_until_fields(until, stopped))
                stop = stop or (failed is not None and failed(out[k]))
            else:
                still.append(k)
        running = still
    if not stop:
        for k in running:  # the cap, as greedy_rollout ends a run that reaches max_steps
            out[k] = Rollout(steps=steps, terminated=False, truncated=True, total_reward=totals[k], info=infos[k],
                             **_until_fields(untils[k], False))
    return out


def _robot_vector_env(envs, rules) -> Optional[Any]:
    """``envs`` as one robot vector env (:class:`rnql_envs.vector.RobotVectorEnv`, which steps
    them in C where it applies) with the stall rule ``rules``, or None unless every env is an
    unwrapped robot env and every rule the same; ``rnql_envs`` is imported only for its own envs."""
    if not all(type(env).__module__.startswith("rnql_envs.") for env in envs) or len(set(rules)) != 1:
        return None
    from gymnasium.vector import AutoresetMode
    from rnql_envs.vector import RobotVectorEnv

    if not all(RobotVectorEnv.accepts(env) for env in envs):
        return None
    window, min_displacement = rules[0]
    return RobotVectorEnv(envs=envs, autoreset_mode=AutoresetMode.DISABLED, copy=False,
                          stall_rule=(window, min_displacement) if window else None)


def _lockstep_vector(vec, batch, max_steps, options, failed, untils) -> list[Optional[Rollout]]:
    """:func:`lockstep_rollouts` on one robot vector env: the same runs, step for step and bit for
    bit (``tests/test_fast_core.py``); a stall (its ``stall_rule``) is the ``until`` that fired, and
    every ``sample_every`` steps each running copy's position goes to its ``until.sample`` (the
    orbit test of :class:`~torchrl_rnql.experiments.behaviours.StallDetector`), which may end it."""
    n = vec.num_envs
    obs = np.empty((n, *vec.single_observation_space.shape), dtype=vec.single_observation_space.dtype)
    for k, option in enumerate(options):  # each run's own options: one masked reset per run
        mask = np.zeros(n, dtype=bool)
        mask[k] = True
        obs[k] = vec.reset(options={**(option or {}), "reset_mask": mask})[0][k]
    totals = np.zeros(n)  # float64 sums in step order: the same values as a Python float's
    out: list[Optional[Rollout]] = [None] * n
    running, steps, stop = np.arange(n), 0, False
    actions = np.zeros(n, dtype=np.int64)
    done = 0  # runs ended so far
    every = {getattr(u, "sample_every", None) for u in untils if u is not None}
    every = every.pop() if len(every) == 1 and None not in every else None  # one stride, else none
    orbit = np.zeros(n, dtype=bool)
    while running.size and not stop and steps < max_steps:
        steps += 1
        if running.size == n:
            actions = batch(obs)
        else:
            actions[running] = batch(obs[running])
        obs, rewards, terminated, truncated, infos = vec.step(actions)
        totals += rewards  # an ended run's reward is 0 (DISABLED autoreset) and its total already taken
        if every and steps % every == 0:  # as StallDetector.__call__: on steps the run did not end
            for k in running[~(terminated | truncated)[running]].tolist():
                if untils[k].sample(*vec.position(k)):
                    vec.end(k)
                    orbit[k] = True
        ends = terminated | truncated
        if np.count_nonzero(ends) == done:
            continue
        ended = ends[running]
        done += int(np.count_nonzero(ended))
        stalled = infos.get("stalled")
        for k in running[ended].tolist():
            stopped = (stalled is not None and bool(stalled[k]) and not terminated[k]) or bool(orbit[k])
            end = bool(terminated[k]) or stopped
            if stopped and untils[k] is not None and getattr(untils[k], "ending", "") is None:
                untils[k].ending = "stall"  # the C step's stall test fired
            out[k] = Rollout(steps=steps, terminated=end, truncated=bool(truncated[k]) and not end,
                             total_reward=float(totals[k]), info=vec.copy_info(k), stopped=stopped,
                             **_until_fields(untils[k], stopped))
            stop = stop or (failed is not None and failed(out[k]))
        running = running[~ended]
    if not stop:
        for k in running.tolist():  # the cap, as greedy_rollout ends a run that reaches max_steps
            out[k] = Rollout(steps=steps, terminated=False, truncated=True, total_reward=float(totals[k]),
                             info=vec.copy_info(k), **_until_fields(untils[k], False))
    vec.envs  # hands every env its state back  # noqa: B018
    return out


@dataclasses.dataclass
class TrialSummary:
    """Mean, standard deviation and the trial closest to the mean (the paper's Table 2-4 columns)."""

    n: int
    mean: float
    std: float
    closest_index: int
    closest_value: float

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def summarize_trials(values: Sequence[float]) -> TrialSummary:
    """Summarise one measure over trials: mean, sample standard deviation (ddof=1), closest trial.

    Ties for the closest trial go to the lowest index. NaN values (a trial that did not produce the
    measure) are left out; if all are NaN the summary is NaN.
    """
    arr = np.asarray(list(values), dtype=np.float64)
    ok = np.flatnonzero(~np.isnan(arr))
    if ok.size == 0:
        return TrialSummary(n=0, mean=math.nan, std=math.nan, closest_index=-1, closest_value=math.nan)
    vals = arr[ok]
    mean = float(vals.mean())
    std = float(vals.std(ddof=1)) if vals.size > 1 else 0.0
    idx = int(ok[int(np.argmin(np.abs(vals - mean)))])
    return TrialSummary(n=int(vals.size), mean=mean, std=std, closest_index=idx, closest_value=float(arr[idx]))
