"""N robot environments stepped together behind gymnasium's ``VectorEnv`` API, in C where it is built.

:class:`RobotVectorEnv` holds N unwrapped robot envs (:class:`~rnql_envs.robot_env.RobotEnv`) and
steps them as one gymnasium vector env, as gymnasium's ``CartPoleVectorEnv`` does for CartPole.
``gymnasium.make_vec("RNQL/Avoidance-v0", num_envs=N, vectorization_mode="vector_entry_point")``
gives an :class:`AvoidanceVectorEnv` (each id has its class, registered as its
``vector_entry_point``). The avoidance step runs in C for all copies at once
(:mod:`rnql_envs._core`, an optional extension) where it is built and serves the copies'
options; elsewhere each copy takes its own Python step. Both give the same values bit for bit:
before it serves a configuration (task, world, sensors, actions, rewards, step limit) for the first
time in a process, the vector env runs a few hundred steps of that configuration both ways and
compares them; a disagreement warns, naming what disagrees and the configuration's options, and
those copies take the Python step. docs/worlds.md ("The robot's own vector env") shows the API.

Each copy is the very env object it holds (:attr:`RobotVectorEnv.envs`): reading it gives the state
its own steps would have left it in (the C step hands the state back on each read).
"""
from __future__ import annotations

import collections
import math
from typing import Any, Mapping, Sequence

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _fast
from .robot_env import RobotEnv
from .tasks import AvoidanceEnv, GoalSeekingEnv, NavigationEnv

__all__ = ["AvoidanceVectorEnv", "GoalSeekingVectorEnv", "NavigationVectorEnv", "RobotVectorEnv"]

class RobotVectorEnv(VectorEnv):
    """N robot environments as one gymnasium ``VectorEnv``, stepped in C where it applies.

    Args:
        num_envs: the number of copies of ``env_class(**env_kwargs)`` (not with ``envs``).

    Keyword Args:
        envs: the copies themselves, unwrapped robot envs of one observation and action shape
            (e.g. one per start or world); each stays the object given, and ends each step in the
            state its own steps would give it.
        max_episode_steps: truncate a copy's episode after this many steps, with the rule of
            gymnasium's ``TimeLimit`` (``truncated`` at the limit even on a terminal step), which the
            copy itself does not know of; None (default): no limit beyond the envs' own.
            ``gymnasium.make_vec`` passes the id's registered limit unless given one.
        autoreset_mode: gymnasium's ``AutoresetMode`` (or its value), in ``metadata``:
            ``NEXT_STEP`` (default, gymnasium's), ``SAME_STEP`` (``final_obs``/``final_info`` in the
            infos) or ``DISABLED``: ``reset(options={"reset_mask": mask})`` restarts the marked
            copies, and a copy that has ended is not stepped until then (its action is ignored,
            its reward is 0 and its ``terminated``/``truncated`` stay set).
        info_keys: the ``info`` entries to return every step (gymnasium's infos: ``infos[key]`` of
            shape ``(N, ...)`` and the mask ``infos["_" + key]``); default none, as
            ``CartPoleVectorEnv``. Info keys are served by the Python step.
        stall_rule: ``(window, min_displacement)``: a copy whose net displacement over its last
            ``window`` steps is under ``min_displacement`` map units is stalled (spinning on the
            spot): its episode is truncated and ``infos["stalled"]`` marks it.
        compiled: take the C step where it is built and agrees (default), or always the Python one.
        copy: ``step`` returns copies of its arrays (default), or (False) its own buffers, which the
            next ``step`` or ``reset`` overwrites (as ``SyncVectorEnv``'s ``copy``).
        env_kwargs: options of each copy, as for ``gymnasium.make`` (only with ``num_envs``).

    Examples:
        >>> import gymnasium as gym
        >>> import rnql_envs
        >>> envs = gym.make_vec("RNQL/Avoidance-v0", num_envs=3, vectorization_mode="vector_entry_point")
        >>> obs, infos = envs.reset(seed=[0, 1, 2])
        >>> obs.shape, envs.metadata["autoreset_mode"].name
        ((3, 5), 'NEXT_STEP')
        >>> obs, rewards, terminated, truncated, infos = envs.step(np.array([2, 2, 2]))
        >>> single = gym.make("RNQL/Avoidance-v0").unwrapped  # copy 1 is this env, reset with seed 1
        >>> _ = single.reset(seed=1)
        >>> o, r, *_ = single.step(2)
        >>> bool((obs[1] == o).all() and rewards[1] == r)
        True
        >>> envs.close()
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}
    env_class: type | None = None
    """The task of ``num_envs`` copies (set by the registered subclasses)."""

    def __init__(self, num_envs: int | None = None, *, envs: Sequence[RobotEnv] | None = None,
                 max_episode_steps: int | None = None, autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 info_keys: Sequence[str] = (), stall_rule: tuple[int, float] | None = None, compiled: bool = True,
                 copy: bool = True, **env_kwargs: Any) -> None:
        if envs is None:
            if self.env_class is None:
                raise TypeError("RobotVectorEnv needs envs=[...] (or use a task's class, e.g. AvoidanceVectorEnv)")
            if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
                raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
            envs = [self.env_class(**env_kwargs) for _ in range(int(num_envs))]
        else:
            envs = list(envs)
            if env_kwargs or (num_envs is not None and num_envs != len(envs)) or not envs:
                raise ValueError(f"envs=[...] takes no env options and num_envs must be None or {len(envs)}, "
                                 f"got num_envs={num_envs!r} and options {sorted(env_kwargs)}")
        for env in envs:
            if not self.accepts(env):
                raise TypeError(f"RobotVectorEnv steps unwrapped robot envs whose step and reset are RobotEnv's, "
                                f"got {type(env).__name__} (use env.unwrapped)")
            if (env.observation_space.shape, env.action_space) != (envs[0].observation_space.shape, envs[0].action_space):
                raise ValueError("RobotVectorEnv: every copy needs the same observation shape and action space")
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        if max_episode_steps is not None and (isinstance(max_episode_steps, bool) or int(max_episode_steps) < 1):
            raise ValueError(f"max_episode_steps must be a positive int or None, got {max_episode_steps!r}")
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        if stall_rule is not None:
            window, min_displacement = stall_rule
            if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
                raise ValueError(f"stall_rule window must be a positive int, got {window!r}")
            stall_rule = (int(window), float(min_displacement))
        self.stall_rule = stall_rule
        self.info_keys = tuple(info_keys)
        self.copy = bool(copy)
        self._envs = envs
        n = self.num_envs = len(envs)
        self.single_observation_space = envs[0].observation_space
        self.single_action_space = envs[0].action_space
        self._batched_spaces = None  # (observation_space, action_space), made on first use
        self.render_mode = None
        self._discrete = not envs[0].continuous
        self._action_shape = (n,) if self._discrete else (n, 2)
        self._obs = np.zeros((n, *self.single_observation_space.shape), dtype=self.single_observation_space.dtype)
        self._rewards = np.zeros(n)
        self._terminated, self._truncated = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        self._collided, self._stalled = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        self._ended = np.ones(n, dtype=bool)  # no episode to step (before the first reset, or over)
        self._elapsed = np.zeros(n, dtype=np.int64)
        self._flags = np.zeros(n, dtype=np.uint8)  # of each copy's last C step: its env's own ends
        self._stale = np.zeros(n, dtype=bool)  # copies whose episode their core holds (since their reset)
        self._subsets: dict = {}  # live copies -> (their cores, obs, rewards and flags buffers, their mask)
        self._every = np.ones(n, dtype=bool)
        self._live: dict = {}  # the ended mask's bytes -> the copies still running (DISABLED autoreset)
        self._rings = [collections.deque(maxlen=stall_rule[0] + 1) if stall_rule else None for _ in envs]
        self._cores = self._c_cores(envs) if compiled and not self.info_keys else None
        if self._cores is not None and stall_rule is not None:
            for core in self._cores:
                core.set_stall(*stall_rule)

    @staticmethod
    def accepts(env: Any) -> bool:
        """Whether ``env`` can be a copy: an unwrapped robot env whose ``step`` and ``reset`` are
        :class:`~rnql_envs.robot_env.RobotEnv`'s (a subclass may change its observation and reward)."""
        return isinstance(env, RobotEnv) and all(getattr(type(env), m) is getattr(RobotEnv, m)
                                                 for m in ("step", "step_without_info", "reset"))

    @staticmethod
    def _c_cores(envs, check: bool = True):
        cores = [_fast.core_for(env) for env in envs]
        if not all(core is not None for core in cores):
            return None
        if check:
            configurations = {}
            for env in envs:
                configurations.setdefault(_fast.config_key(env), env)
            if not all(_fast.agrees(key, env) for key, env in configurations.items()):
                return None
        return cores

    @property
    def observation_space(self):
        """The batched observation space, ``gymnasium.vector.utils.batch_space`` of the copies'."""
        return self._spaces()[0]

    @property
    def action_space(self):
        """The batched action space (``MultiDiscrete`` of N discrete actions, or N wheel-speed boxes)."""
        return self._spaces()[1]

    def _spaces(self) -> tuple:
        if self._batched_spaces is None:  # batch_space deep-copies: not for every lockstep evaluation
            self._batched_spaces = (batch_space(self.single_observation_space, self.num_envs),
                                    batch_space(self.single_action_space, self.num_envs))
        return self._batched_spaces

    @property
    def compiled(self) -> bool:
        """Whether the copies step in C (else each takes its own Python step; the values are the same)."""
        return self._cores is not None

    @property
    def envs(self) -> list[RobotEnv]:
        """The copies, each in the state its own steps would have left it in."""
        self._sync(range(self.num_envs))
        return self._envs

    def _sync(self, indices) -> None:
        """Hand the episodes of copies ``indices`` back from their C cores to the envs (idempotent)."""
        for i in indices:
            if self._stale[i]:
                flag = int(self._flags[i])
                _fast.store(self._cores[i], self._envs[i], bool(flag & _fast._core.TERMINATED),
                            bool(flag & _fast._core.TRUNCATED))

    def copy_info(self, index: int) -> dict:
        """The ``info`` dict that copy ``index``'s last step (or reset) returned, as its env's ``step`` gives it."""
        self._sync([index])
        collided = self._flags[index] & _fast._core.TERMINATED if self._cores is not None else self._collided[index]
        return self._envs[index]._info(bool(collided))

    def position(self, index: int) -> tuple[float, float]:
        """Copy ``index``'s ``(x, y)`` now (its C core's, else its env's pose): the values its
        ``info["pose"]`` would give, without building the info."""
        if self._cores is not None and self._stale[index]:
            x, y = self._cores[index].state()[:2]
            return x, y
        pose = self._envs[index].pose
        return float(pose[0]), float(pose[1])

    def end(self, index: int) -> None:
        """Truncate copy ``index``'s episode now, for a stop rule applied outside the env (the
        orbit test of lockstep runs): it no longer steps (DISABLED autoreset) until a reset, and
        its env keeps the state of its last step."""
        if self._ended[index]:
            raise RuntimeError(f"RobotVectorEnv.end: copy {index} has no running episode")
        self._truncated[index] = self._ended[index] = True

    # ------------------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: Mapping | None = None):
        """Reset every copy, or those of ``options["reset_mask"]`` (a bool array of shape ``(N,)``).

        ``seed``: an int seeds copy ``i`` with ``seed + i`` (gymnasium's rule); a list gives one seed
        (or None: the copy continues its own ``np_random``) per copy. Other ``options`` (``"start"``,
        ``"goal"``) go to each copy's ``reset``. Returns ``(obs, infos)``, all copies' observations.
        """
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        n = self.num_envs
        if mask is None:
            mask = np.ones(n, dtype=bool)
        elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (n,) and mask.any()):
            raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},) with a True, got {mask!r}")
        if seed is None or isinstance(seed, (int, np.integer)):
            seeds = [None if seed is None else int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"reset(seed=...) needs {n} seeds, got {len(seeds)}")
        indices = np.flatnonzero(mask).tolist()
        self._live.clear()
        self._sync(indices)  # what reset keeps (the last turn fraction) is the env's own
        infos: dict = {}
        for i in indices:
            env = self._envs[i]
            self._obs[i], info = env.reset(seed=seeds[i], options=options or None)
            self._ended[i] = self._terminated[i] = self._truncated[i] = self._collided[i] = self._stalled[i] = False
            self._flags[i] = 0
            self._elapsed[i] = 0
            if self._rings[i] is not None:
                self._rings[i].clear()
            if self._cores is not None:
                _fast.load(self._cores[i], env)
                self._stale[i] = True  # the core holds the episode from now on (the same state, until it steps)
            if self.info_keys:
                infos = self._add_info(infos, {k: info[k] for k in self.info_keys}, i)
        return (self._obs.copy() if self.copy else self._obs), infos

    def step(self, actions):
        """Step every running copy with its action: ``(obs, rewards, terminated, truncated, infos)``."""
        actions = np.asarray(actions)
        if actions.shape != self._action_shape or (
                actions.dtype.kind not in "iu" or (self._cores is None and (
                    actions.min() < 0 or actions.max() >= self.single_action_space.n))
                if self._discrete else not np.isfinite(actions).all()):
            # checked before any copy steps (the C step checks the range itself), so a bad action
            # leaves every copy as it was
            raise ValueError(f"RobotVectorEnv.step: actions must lie in {self.action_space}, got {actions!r}")
        mode, ended = self.autoreset_mode, self._ended
        live, infos = None, {}  # None: every copy steps
        if ended.any():
            if mode == AutoresetMode.NEXT_STEP:
                done = ended.copy()
                _, infos = self.reset(options={"reset_mask": done})
                self._rewards[done] = 0.0
                live = np.flatnonzero(~done)
            elif mode == AutoresetMode.DISABLED:
                live = self._live.get(ended.tobytes())
                if live is None:
                    if len(self._live) > 16:
                        self._live.clear()
                    live = self._live[ended.tobytes()] = np.flatnonzero(~ended)
                    # ended copies only grow between resets (which clear this cache), so a new key
                    # is the first step after some copies ended: their rewards become 0 from now on
                    self._rewards[ended] = 0.0
            else:
                raise RuntimeError(f"RobotVectorEnv: copies {np.flatnonzero(ended).tolist()} were never reset")
        if live is None or live.size:
            infos = self._advance(live, actions, infos)
        if mode == AutoresetMode.SAME_STEP and ended.any():  # as SyncVectorEnv: final_obs, final_info, then reset
            mask = ended.copy()
            ends = self._terminated.copy(), self._truncated.copy()
            finals = [(i, self._obs[i].copy(), {k: np.copy(infos[k][i]) if infos[k].dtype != object else infos[k][i]
                                                for k in self.info_keys}) for i in np.flatnonzero(mask)]
            _, reset_infos = self.reset(options={"reset_mask": mask})
            for key in self.info_keys:
                infos[key][mask] = reset_infos[key][mask]
            for i, final_obs, final_info in finals:
                infos = self._add_info(infos, {"final_obs": final_obs, "final_info": final_info}, i)
            return self._obs.copy(), self._rewards.copy(), *ends, infos  # the reset copies' obs, their step's ends
        if not self.copy:
            return self._obs, self._rewards, self._terminated, self._truncated, infos
        return self._obs.copy(), self._rewards.copy(), self._terminated.copy(), self._truncated.copy(), infos

    def _advance(self, live: np.ndarray | None, actions: np.ndarray, infos: dict) -> dict:
        """One step of the copies ``live`` (None: all; their C step, else their own), into the buffers.

        The copies that step were running, so their ends were all false before it: where no C flag
        is set (most steps), nothing but the observations and rewards changes.
        """
        terminated, truncated, stalled, collided = self._terminated, self._truncated, self._stalled, self._collided
        sel = slice(None) if live is None else live  # a view where every copy steps: the common case, kept cheap
        if live is None:
            stepped = self._every
        else:  # the same few subsets step for many steps (lockstep runs that have ended): keep their buffers
            subset = self._subsets.get(live.tobytes())
            if subset is None:
                if len(self._subsets) > 16:
                    self._subsets.clear()
                m = live.size
                subset = self._subsets[live.tobytes()] = (
                    None if self._cores is None else [self._cores[i] for i in live],
                    np.empty((m, *self._obs.shape[1:]), self._obs.dtype), np.empty(m), np.empty(m, np.uint8),
                    np.isin(np.arange(self.num_envs), live))
            stepped = subset[4]
        changed = True
        if self._cores is not None:
            c = _fast._core
            cores, obs, rewards, flags = ((self._cores, self._obs, self._rewards, self._flags) if live is None
                                          else subset[:4])
            acts = np.ascontiguousarray(actions if live is None else actions[live], dtype=np.int64)
            changed = c.advance(cores, acts, obs, rewards, flags) > 0
            if live is not None:  # (a running copy's end flags were 0: its flags change only if one is set)
                self._obs[live], self._rewards[live] = obs, rewards
                if changed:
                    self._flags[live] = flags
            if changed:
                terminated[sel] = flags & c.TERMINATED != 0
                truncated[sel] = flags & c.TRUNCATED != 0
                if self.stall_rule is not None:
                    stalled[sel] = flags & c.STALLED != 0
                    near = np.flatnonzero(flags & c.STALL_NEAR)
                    for i in (near if live is None else live[near]).tolist():  # within 1e-9: math.hypot decides
                        x0, y0, x1, y1 = self._cores[i].stall_ends()
                        stalled[i] = math.hypot(x1 - x0, y1 - y0) < self.stall_rule[1]
        else:
            envs, rings, keys = self._envs, self._rings, self.info_keys
            indices = range(self.num_envs) if live is None else live.tolist()
            results = []
            for i, action in zip(indices, actions[sel].tolist() if self._discrete else list(actions[sel])):
                env = envs[i]
                res = env._advance(action)  # (obs, reward, terminated, truncated, collided)
                results.append(res)
                ring = rings[i]
                if ring is not None:  # as the C step: no stall test on a collision
                    ring.append(env.pose[:2])
                    (x0, y0), (x1, y1) = ring[0], ring[-1]
                    stalled[i] = (not res[2] and len(ring) == ring.maxlen
                                  and math.hypot(x1 - x0, y1 - y0) < self.stall_rule[1])
                if keys:
                    info = env._info(res[4])
                    infos = self._add_info(infos, {k: info[k] for k in keys}, i)
            # one numpy assignment per buffer, not five per copy
            self._obs[sel] = [res[0] for res in results]
            self._rewards[sel] = [res[1] for res in results]
            terminated[sel] = [res[2] for res in results]
            truncated[sel] = [res[3] for res in results]
            collided[sel] = [res[4] for res in results]
        if self.stall_rule is not None:
            if changed:
                truncated[sel] |= stalled[sel]
            infos["stalled"], infos["_stalled"] = (stalled.copy(), stepped.copy()) if self.copy else (stalled, stepped)
        if self.max_episode_steps is not None:
            self._elapsed[sel] += 1
            limit = self._elapsed[sel] >= self.max_episode_steps
            if limit.any():
                truncated[sel] |= limit
                changed = True
        if changed:
            if live is None:
                np.logical_or(terminated, truncated, out=self._ended)
            else:
                self._ended[live] = terminated[live] | truncated[live]
        return infos

    def close_extras(self, **kwargs: Any) -> None:
        self._sync(range(self.num_envs))
        for env in self._envs:
            env.close()

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(num_envs={self.num_envs}, compiled={self.compiled}, "
                f"autoreset_mode={self.autoreset_mode.name})")


class AvoidanceVectorEnv(RobotVectorEnv):
    """``RNQL/Avoidance-v0``'s vector env: ``num_envs`` copies of :class:`~rnql_envs.AvoidanceEnv`."""

    env_class = AvoidanceEnv


class GoalSeekingVectorEnv(RobotVectorEnv):
    """``RNQL/GoalSeeking-v0``'s vector env (the Python step): copies of :class:`~rnql_envs.GoalSeekingEnv`."""

    env_class = GoalSeekingEnv


class NavigationVectorEnv(RobotVectorEnv):
    """``RNQL/Navigation-v0``'s vector env (the Python step): copies of :class:`~rnql_envs.NavigationEnv`."""

    env_class = NavigationEnv
