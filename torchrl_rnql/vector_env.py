"""N copies of a gymnasium environment, each with its own seed, as one batched TorchRL env.

:class:`SeededVectorEnv` is a lean :class:`~torchrl.envs.EnvBase` of ``batch_size=[N]``. It holds N
gymnasium envs built by ``gymnasium.make(env_id, **kwargs)`` and steps them in a plain Python loop
in the calling process, writing into preallocated numpy arrays that are turned into tensors once per
step. There are no worker processes, no per-copy tensordicts and no gymnasium vector wrapper, so a
batched step costs N raw ``env.step`` calls plus one TorchRL step's overhead.
``benchmarks/batched_env.py`` compares it with ``SerialEnv``, ``ParallelEnv`` and gymnasium's
``SyncVectorEnv`` behind ``GymWrapper``.

Semantics, per copy ``i`` (``tests/test_vector_env.py`` checks them against ``GymEnv``):

* its first reset is ``reset(seed=seeds[i])``; later resets pass no seed, so the copy continues its
  own ``np_random`` exactly as one gymnasium env would (``set_seed`` or ``reset(seed=...)`` make new
  seeds pending for the next reset of each copy);
* by default the copy is used ``.unwrapped`` and truncated by this class after
  ``max_episode_steps`` steps (the registered limit unless given), the rule of gymnasium's
  ``TimeLimit``: ``truncated`` becomes true at the limit, even on a terminal step;
  ``unwrapped=False`` keeps ``gymnasium.make``'s wrappers (and their ``TimeLimit``) instead;
* a ``"_reset"`` mask resets only the marked copies (TorchRL's partial-reset convention, which
  ``Collector`` and ``step_and_maybe_reset`` use); the other copies keep their state;
* stepping a copy that is done and was not reset raises a ``RuntimeError``, and an action outside
  ``[0, n)`` a ``ValueError``, both before any copy steps;
* an unwrapped copy with a ``step_without_info(action)`` method is stepped with it when no
  ``info_keys`` are asked for: the same step, without building ``info``;
* unwrapped copies of an id registered with a robot vector env (``RNQL/*``: its
  ``vector_entry_point`` is in :mod:`rnql_envs.vector`) are the copies of one
  ``gymnasium.make_vec(env_id, vectorization_mode="vector_entry_point", autoreset_mode=DISABLED)``,
  reset through its ``reset_mask`` with per-copy seeds and stepped together; it takes the avoidance
  step in C where that is built, with the same values bit for bit (docs/worlds.md, "The robot's
  own vector env").

Keys, as ``GymEnv``: ``observation`` ``[N, *obs_shape]``, ``reward`` ``[N, 1]`` float32,
``done``/``terminated``/``truncated`` ``[N, 1]`` bool, ``action`` ``[N]`` int64 (or one-hot
``[N, n]``). ``info_keys`` adds named ``info`` entries as extra outputs (their shape and dtype are
read from one reset of a probe env at construction).

Any env id with a ``Box`` observation and a ``Discrete`` action space works.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl._utils import seed_generator
from torchrl.data import Bounded, Categorical, Composite, OneHot, Unbounded
from torchrl.envs import EnvBase

__all__ = ["SeededVectorEnv", "seed_chain"]

_ROBOT_VECTOR_ENVS = "rnql_envs.vector:"
"""The vector entry points of the ids whose copies one robot vector env steps (rnql_envs.vector)."""


def _robot_vector_env(env_id: str, n: int, env_kwargs: dict) -> Any:
    """``gymnasium.make_vec``'s robot vector env of ``n`` copies (no time limit of its own, copies
    reset by mask), or None for an id registered without one."""
    entry = gym.spec(env_id).vector_entry_point
    if not (isinstance(entry, str) and entry.startswith(_ROBOT_VECTOR_ENVS)):
        return None
    from gymnasium.vector import AutoresetMode

    return gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", max_episode_steps=None,
                        autoreset_mode=AutoresetMode.DISABLED, copy=False, **env_kwargs)


def seed_chain(seed: int, n: int) -> list[int]:
    """``[seed, g(seed), g(g(seed)), ...]`` (``n`` seeds), ``g`` being TorchRL's ``seed_generator``.

    The seeds ``SerialEnv(n, ...).set_seed(seed)`` gives its sub-envs, in order.
    """
    seeds = []
    for _ in range(n):
        seeds.append(int(seed))
        seed = seed_generator(seed)
    return seeds


def _box_spec(space: gym.spaces.Box, batch: torch.Size) -> Bounded | Unbounded:
    dtype = torch.from_numpy(np.empty(0, dtype=space.dtype)).dtype
    shape = torch.Size([*batch, *space.shape])
    low = np.array(np.broadcast_to(space.low, space.shape))
    high = np.array(np.broadcast_to(space.high, space.shape))
    if np.isfinite(low).all() and np.isfinite(high).all():
        low = torch.as_tensor(low, dtype=dtype).expand(shape).clone()
        high = torch.as_tensor(high, dtype=dtype).expand(shape).clone()
        return Bounded(low, high, shape=shape, dtype=dtype)
    return Unbounded(shape=shape, dtype=dtype)


_PLAIN_WRAPPERS = (gym.wrappers.TimeLimit, gym.wrappers.OrderEnforcing, gym.wrappers.PassiveEnvChecker)
"""The wrappers ``gymnasium.make`` adds that change no observation, reward or end: safe to drop."""


def _wrapper_chain(env: gym.Env) -> list[gym.Wrapper]:
    chain = []
    while isinstance(env, gym.Wrapper):
        chain.append(env)
        env = env.env
    return chain


class SeededVectorEnv(EnvBase):
    """N separately seeded copies of ``gymnasium.make(env_id, **kwargs)`` as one TorchRL env.

    Args:
        env_id: a gymnasium id (with a ``Box`` observation space and a ``Discrete`` action space).
        seeds: one seed per copy (an ``int`` or None for an unseeded copy); the number of copies
            is ``len(seeds)``. Give ``num_envs`` instead for N unseeded copies.

    Keyword Args:
        num_envs: the number of copies when ``seeds`` is None.
        max_episode_steps: the per-copy step limit, with gymnasium ``TimeLimit``'s rule (default
            ``-1``: the id's registered ``max_episode_steps``; None: no limit, but with
            ``unwrapped=False`` None means the registered limit, as in ``gymnasium.make``).
        unwrapped: step ``env.unwrapped`` (default, the fast path) or the env with the wrappers of
            ``gymnasium.make`` (which then also applies ``max_episode_steps`` itself). Only
            ``TimeLimit``, ``OrderEnforcing`` and ``PassiveEnvChecker`` may be dropped: an id whose
            ``gymnasium.make`` adds any other wrapper needs ``unwrapped=False``.
        categorical_action_encoding: int64 actions of shape ``[N]`` (default) or one-hot ``[N, n]``.
        info_keys: names of ``info`` entries to return as extra outputs, e.g.
            ``("pose", "collision", "min_range")``; bools stay bool, numbers keep their numpy dtype.
        device: where the output tensors go (default: CPU).
        env_kwargs: further keyword arguments, passed to every ``gymnasium.make``.

    Examples:
        >>> import gymnasium as gym
        >>> env = SeededVectorEnv("CartPole-v1", seeds=[0, 1, 2])
        >>> td = env.reset()
        >>> td["observation"].shape
        torch.Size([3, 4])
        >>> bool((td["observation"][1].numpy() == gym.make("CartPole-v1").reset(seed=1)[0]).all())
        True
        >>> td["action"] = torch.tensor([0, 1, 1])
        >>> data, td = env.step_and_maybe_reset(td)  # resets only the copies that are done
        >>> data["next", "reward"].shape, data["next", "done"].shape
        (torch.Size([3, 1]), torch.Size([3, 1]))
    """

    def __init__(self, env_id: str, seeds: Sequence[int | None] | None = None, *, num_envs: int | None = None,
                 max_episode_steps: int | None = -1, unwrapped: bool = True,
                 categorical_action_encoding: bool = True, info_keys: Sequence[str] = (),
                 device: Any = None, **env_kwargs: Any) -> None:
        if seeds is None:
            if num_envs is None or isinstance(num_envs, bool) or int(num_envs) < 1:
                raise ValueError(f"give seeds (one per copy) or a positive num_envs, got num_envs={num_envs!r}")
            seeds = [None] * int(num_envs)
        seeds = [None if s is None else int(s) for s in seeds]
        if not seeds or (num_envs is not None and num_envs != len(seeds)):
            raise ValueError(f"seeds must hold one seed per copy (num_envs={num_envs!r}), got {len(seeds)}")
        n = len(seeds)
        super().__init__(batch_size=torch.Size([n]), device=device)
        self.env_id = env_id
        self.env_kwargs = dict(env_kwargs)
        self._use_unwrapped = bool(unwrapped)
        if max_episode_steps == -1:
            max_episode_steps = gym.spec(env_id).max_episode_steps
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        if self.max_episode_steps is not None and self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be a positive int or None, got {max_episode_steps!r}")
        make_kwargs = {} if self._use_unwrapped else {"max_episode_steps": self.max_episode_steps}
        self.info_keys = tuple(info_keys)
        # the robot ids' own vector env (rnql_envs.vector), which steps every copy in one call
        self._vec = (_robot_vector_env(env_id, n, {**self.env_kwargs, "info_keys": self.info_keys})
                     if self._use_unwrapped else None)
        wrapped = ([self._vec] if self._vec is not None
                   else [gym.make(env_id, **make_kwargs, **self.env_kwargs) for _ in range(n)])
        if self._use_unwrapped and self._vec is None:
            extra = [type(w).__name__ for w in _wrapper_chain(wrapped[0]) if not isinstance(w, _PLAIN_WRAPPERS)]
            if extra:
                raise ValueError(f"{env_id}: unwrapped=True would drop the wrappers {extra} that gymnasium.make "
                                 "adds; pass unwrapped=False to keep them")
        self._envs: list[gym.Env] = ([] if self._vec is not None else
                                     [e.unwrapped for e in wrapped] if self._use_unwrapped else wrapped)
        self._wrapped = wrapped  # closed by close()
        vec = self._vec
        obs_space = wrapped[0].observation_space if vec is None else vec.single_observation_space
        act_space = wrapped[0].action_space if vec is None else vec.single_action_space
        if not isinstance(obs_space, gym.spaces.Box) or not isinstance(act_space, gym.spaces.Discrete):
            raise TypeError(f"{env_id}: SeededVectorEnv needs a Box observation and a Discrete action space, "
                            f"got {obs_space} and {act_space}")
        self.num_actions = int(act_space.n)
        self._action_start = int(act_space.start)
        self.categorical_action_encoding = bool(categorical_action_encoding)
        reserved = {"observation", "reward", "done", "terminated", "truncated", "action"} & set(self.info_keys)
        if reserved:
            raise ValueError(f"info_keys must not reuse the env's own keys {sorted(reserved)}")
        # an env's step_without_info (same step, no info dict), where it has one and no info is read
        lean = [getattr(e, "step_without_info", None) for e in self._envs]
        self._steps_without_info = (lean if self._use_unwrapped and not self.info_keys and lean and all(lean)
                                    else None)
        self._pending_seeds: list[int | None] = list(seeds)
        self.seeds = list(seeds)

        batch = self.batch_size
        self._obs = np.zeros((n, *obs_space.shape), dtype=obs_space.dtype)
        self._reward = np.zeros((n, 1), dtype=np.float32)
        self._terminated = np.zeros((n, 1), dtype=bool)
        self._truncated = np.zeros((n, 1), dtype=bool)
        self._elapsed = np.zeros((n, 1), dtype=np.int64)
        self._needs_reset = np.ones(n, dtype=bool)
        self._info_bufs = {key: np.zeros((n, *shape), dtype=dtype) for key, (shape, dtype) in self._probe_info().items()}

        obs_specs = {"observation": _box_spec(obs_space, batch)}
        for key, buf in self._info_bufs.items():
            shape = torch.Size([n, *buf.shape[1:]])
            obs_specs[key] = (Categorical(2, shape=shape, dtype=torch.bool) if buf.dtype == bool
                              else Unbounded(shape=shape, dtype=torch.from_numpy(buf[:0]).dtype))
        self.observation_spec = Composite(obs_specs, shape=batch)
        if self.categorical_action_encoding:
            action = Categorical(self.num_actions, shape=batch, dtype=torch.int64)
        else:
            action = OneHot(self.num_actions, shape=torch.Size([n, self.num_actions]), dtype=torch.int64)
        self.action_spec = action
        self.reward_spec = Unbounded(shape=torch.Size([n, 1]), dtype=torch.float32)
        self.done_spec = Composite(
            done=Categorical(2, shape=torch.Size([n, 1]), dtype=torch.bool),
            terminated=Categorical(2, shape=torch.Size([n, 1]), dtype=torch.bool),
            truncated=Categorical(2, shape=torch.Size([n, 1]), dtype=torch.bool),
            shape=batch,
        )
        self.is_closed = False

    def _probe_info(self) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
        """Shape and dtype of each ``info_keys`` entry, from one reset of a throw-away env."""
        if not self.info_keys:
            return {}
        probe = gym.make(self.env_id, **self.env_kwargs)
        try:
            _, info = probe.reset(seed=0)
        finally:
            probe.close()
        missing = [k for k in self.info_keys if k not in info]
        if missing:
            raise KeyError(f"{self.env_id}: info has no {missing} (it has {sorted(info)})")
        out = {}
        for key in self.info_keys:
            value = np.asarray(info[key])
            if value.dtype.kind not in "biuf":
                raise TypeError(f"info[{key!r}] must be a bool or a number array, got dtype {value.dtype}")
            out[key] = (value.shape, value.dtype)
        return out

    # ------------------------------------------------------------------------------ TorchRL API
    def _set_seed(self, seed: int | None) -> None:
        """Make ``seed_chain(seed, N)`` the seeds of each copy's next reset (None: unseeded)."""
        self._pending_seeds = [None] * self.batch_size[0] if seed is None else seed_chain(seed, self.batch_size[0])
        self.seeds = list(self._pending_seeds)

    def set_seed(self, seed: int | None = None, static_seed: bool = False) -> int | None:
        """Seed copy i with ``seed_chain(seed, N)[i]`` at its next reset; returns the seed after the chain.

        The same seeds as ``SerialEnv(N, ...).set_seed(seed)`` gives its sub-envs, but applied at
        the next reset, not by a reset now (``GymEnv.set_seed`` resets at once).
        """
        self._set_seed(seed)
        if seed is None or static_seed:
            return seed
        return seed_generator(self.seeds[-1])

    def _reset(self, tensordict: TensorDictBase | None = None, *, seed: int | Sequence[int] | None = None,
               options: Mapping | None = None, **kwargs: Any) -> TensorDictBase:
        if kwargs:
            raise TypeError(f"SeededVectorEnv.reset got unexpected keyword arguments {sorted(kwargs)}")
        if seed is not None:
            if isinstance(seed, (int, np.integer)):
                self._set_seed(int(seed))
            else:
                if len(seed) != self.batch_size[0]:
                    raise ValueError(f"reset(seed=...) needs {self.batch_size[0]} seeds, got {len(seed)}")
                self._pending_seeds = [None if s is None else int(s) for s in seed]
                self.seeds = list(self._pending_seeds)
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None:
            indices = range(self.batch_size[0])
        else:
            indices = mask.reshape(self.batch_size[0]).nonzero().squeeze(-1).tolist()
        self._reset_copies(indices, options)
        return self._output(reset=True)

    @property
    def envs(self) -> list[gym.Env]:
        """The copies (the unwrapped envs by default), each in the state its own steps leave it in
        (not this class's truncation, which the envs do not know of)."""
        return self._envs if self._vec is None else self._vec.envs

    def _reset_copies(self, indices, options: Mapping | None = None) -> None:
        """Reset the copies ``indices``, each with its pending seed (if any), into the buffers."""
        envs, pending, obs, info_bufs = self._envs, self._pending_seeds, self._obs, self._info_bufs
        if self._vec is not None:
            indices = list(indices)
            if not indices:
                return
            mask = np.zeros(len(pending), dtype=bool)
            mask[indices] = True
            seeds = [pending[i] if mask[i] else None for i in range(len(pending))]
            out, infos = self._vec.reset(seed=seeds, options={**(options or {}), "reset_mask": mask})
            obs[indices] = out[indices]
            for key, buf in info_bufs.items():
                buf[indices] = infos[key][indices]
            for i in indices:
                pending[i] = None
            self._needs_reset[indices] = False
            self._elapsed[indices] = 0
            return
        for i in indices:
            seed_i = pending[i]
            if seed_i is not None:
                pending[i] = None
                o, info = envs[i].reset(seed=seed_i, options=options)
            else:
                o, info = envs[i].reset(options=options)
            obs[i] = o
            for key, buf in info_bufs.items():
                buf[i] = info[key]
            self._needs_reset[i] = False
            self._elapsed[i] = 0

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        """:meth:`EnvBase.maybe_reset <torchrl.envs.EnvBase.maybe_reset>`, computed directly.

        Resets the copies whose ``done`` is set and writes their reset entries into ``tensordict``
        (the output of ``step_mdp``); like EnvBase's partial reset it sets every other entry of a
        reset copy to 0 (``where(..., pad=0)``) and leaves the other copies' entries alone. Same
        result, entry for entry (``tests/test_vector_env.py``), without the generic ``_reset`` mask
        round trip: about 60 us a step at N = 20 on the avoidance task (docs/performance.md).
        """
        done = tensordict.get("done", None)
        if done is None or self.run_type_checks:
            return super().maybe_reset(tensordict)
        if not bool(done.any()):
            return tensordict
        mask = done.reshape(self.batch_size[0])
        self._reset_copies(mask.nonzero().flatten().tolist())
        reset = self._output(reset=True)
        written = set(reset.keys(True, True))
        for key in list(tensordict.keys(True, True)):
            if key not in written:
                value = tensordict.get(key)
                tensordict.set(key, value.masked_fill(mask.view(-1, *[1] * (value.ndim - 1)), 0))
        return tensordict.update(reset)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        step_mask = tensordict.get("_step", None)
        if step_mask is not None and not bool(step_mask.all()):
            raise NotImplementedError("SeededVectorEnv steps every copy at once (no partial '_step' mask)")
        if self._needs_reset.any():
            raise RuntimeError(f"SeededVectorEnv: copies {np.flatnonzero(self._needs_reset).tolist()} are done "
                               "(or never reset); reset them (a '_reset' mask) before stepping")
        action = tensordict.get("action")
        if not self.categorical_action_encoding:
            action = action.argmax(-1)
        actions = action.reshape(-1).tolist()
        if len(actions) != self.batch_size[0] or min(actions) < 0 or max(actions) >= self.num_actions:
            # checked before any copy steps, so a bad action leaves every copy as it was
            raise ValueError(f"SeededVectorEnv: expected {self.batch_size[0]} actions in [0, {self.num_actions}), got {actions}")
        if self._action_start:
            actions = [a + self._action_start for a in actions]
        obs, reward, terminated, truncated = self._obs, self._reward, self._terminated, self._truncated
        if self._vec is not None:  # every copy in one call (in C where it applies), the same values bit for bit
            obs[:], reward[:, 0], terminated[:, 0], truncated[:, 0], infos = self._vec.step(
                np.asarray(actions, dtype=np.int64))
            for key, buf in self._info_bufs.items():
                buf[:] = infos[key]
        else:
            lean = self._steps_without_info
            results = ([step(a) for step, a in zip(lean, actions)] if lean is not None
                       else [env.step(a) for env, a in zip(self._envs, actions)])
            # one numpy assignment per buffer (the values the per-copy assignments would write), not four per copy
            obs[:] = [res[0] for res in results]
            reward[:, 0] = [res[1] for res in results]
            terminated[:, 0] = [res[2] for res in results]
            truncated[:, 0] = [res[3] for res in results]
            for key, buf in self._info_bufs.items():
                buf[:] = [res[4][key] for res in results]
        if self._use_unwrapped and self.max_episode_steps is not None:
            self._elapsed += 1
            np.logical_or(truncated, self._elapsed >= self.max_episode_steps, out=truncated)
        done = terminated | truncated
        self._needs_reset |= done[:, 0]
        return self._output(done=done)

    def _step_proc_data(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        # EnvBase's version reshapes the reward and fills in missing done keys; _output already
        # writes every key in its spec's shape, so only the optional type checks are left to run.
        # Skipping the rest saved about 45 us of a 350 us step at N=1 (2-core dev VM, under load).
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict)
        return next_tensordict

    def _output(self, *, reset: bool = False, done: np.ndarray | None = None) -> TensorDictBase:
        n = self.batch_size[0]
        source = {"observation": torch.from_numpy(self._obs.copy())}
        for key, buf in self._info_bufs.items():
            source[key] = torch.from_numpy(buf.copy())
        if reset:
            false = torch.zeros((n, 1), dtype=torch.bool)
            source["done"], source["terminated"], source["truncated"] = false, false.clone(), false.clone()
        else:
            source["reward"] = torch.from_numpy(self._reward.copy())
            source["done"] = torch.from_numpy(done)
            source["terminated"] = torch.from_numpy(self._terminated.copy())
            source["truncated"] = torch.from_numpy(self._truncated.copy())
        out = TensorDict._new_unsafe(source, batch_size=self.batch_size)
        if self.device is not None and self.device.type != "cpu":
            out = out.to(self.device)
        return out

    def close(self, *, raise_if_closed: bool = True) -> None:
        for env in self._wrapped:
            env.close()
        self.is_closed = True

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({self.env_id!r}, num_envs={self.batch_size[0]}, "
                f"max_episode_steps={self.max_episode_steps}, unwrapped={self._use_unwrapped})")
