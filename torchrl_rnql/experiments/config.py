"""The options of one behaviour-module training run, validated by type and by range.

This module imports neither torch nor TorchRL, so that a command's ``--help`` answers at once.
"""
from __future__ import annotations

import dataclasses
import math
import typing
from typing import Any, Literal, Optional

from torchrl_rnql.defaults import BOLTZMANN, LEARNERS, learner_defaults

__all__ = ["DOMAINS", "FORGETTING_MIN", "SEED_MAX", "SWAP_DOMAINS", "ConfigError", "Domain", "SwapArgs", "TrainConfig",
           "check_seed", "check_swap_args", "check_type", "make_config", "make_swap_args"]

SEED_MAX = 2**32 - 1
"""Seeds are in [0, SEED_MAX]: numpy's ``np.random.seed`` and gymnasium's reset seeds take no others."""
FORGETTING_MIN = 1e-3
"""The smallest RLS forgetting factor a run accepts: below it P grows by 1/forgetting per update
faster than the regulariser bounds it in float64 (docs/reliability.md, "Every option validated")."""


_RNQL, _DQN = LEARNERS["rnql"], LEARNERS["dqn"]


class ConfigError(ValueError):
    """An unknown key, a value of the wrong type or a value out of range; the message names the key."""


@dataclasses.dataclass
class TrainConfig:
    """Options of one behaviour-module training run (``rnql-train``; docs/experiments.md).

    Every field is a command-line flag (``--num_hidden 30``) and a key of a ``--config`` YAML file.
    """

    task: Literal["avoidance", "goal_seeking"] = "avoidance"
    """the behaviour to learn: avoidance (no goal, terminal on collision) or goal_seeking (no obstacles)"""
    algo: Literal["rnql", "bpql", "dqn"] = "rnql"
    """rnql (OS-ELM output weights in closed form), bpql (every weight by backpropagation) or dqn (TorchRL's DQN: MLP, replay, target network, Adam; trained by train_batch)"""
    preset: Literal["none", "robust"] = "none"
    """rnql only: robust = the robust preset (docs/robust.md): fitted-Q refits of beta over a replay (L = 512, hidden scale 4, ridge 1, refits every max(100, 5% of the replay) steps, epsilon-greedy 1 -> 0.05 over 10k steps), trained by train_batch; of the learner's options only gamma applies"""
    init: Literal["lsqi", "original"] = _RNQL["init"]
    """RNQL start: lsqi (least squares with ||beta|| <= alpha, eq. 13) or original (OS-ELM's pseudo-inverse)"""
    seed: int = 0
    """seed of the hidden weights, the exploration and the environment"""
    world: str = ""
    """world name or YAML file ('' = the task's default: simple for avoidance, open for goal_seeking)"""
    num_hidden: int = _RNQL["num_hidden"]
    """L, the number of hidden nodes"""
    activation: Literal["sigmoid", "tanh", "rbf"] = _RNQL["activation"]
    """hidden nodes: sigmoid or tanh (additive) or rbf"""
    hidden_scale: float = _RNQL["hidden_scale"]
    """spread of the random hidden weights: a_i, b_i ~ U[-s, s]"""
    init_samples: int = _RNQL["init_samples"]
    """N0, the random-action transitions of RNQL's initialisation phase"""
    alpha: float = _RNQL["alpha"]
    """the LSQI bound on ||beta||_F (eq. 13)"""
    eta: float = _RNQL["eta"]
    """learning rate of the Q-value target (eq. 14), in (0, 1]"""
    gamma: float = _RNQL["gamma"]
    """discount factor, in (0, 1)"""
    forgetting: float = _RNQL["forgetting"]
    """RLS forgetting factor in (0, 1] (1 = plain OS-ELM, the paper)"""
    covariance: Literal["per_action", "shared"] = _RNQL["covariance"]
    """RNQL: one P per action (per_action) or one P for every action (shared, plain OS-ELM, the paper)"""
    lr: Optional[float] = None
    """BPQL: SGD learning rate on 0.5 (Q_new - Q)^2; DQN: Adam learning rate (unset: the algorithm's default, BPQL 0.1, DQN 1e-3)"""
    dqn_cells: int = _DQN["dqn_cells"][0]
    """DQN: width of the MLP's two tanh hidden layers"""
    replay_size: int = _DQN["replay_size"]
    """DQN: transitions each learner's replay buffer holds (a ring buffer), >= batch_size"""
    batch_size: int = _DQN["batch_size"]
    """DQN: minibatch of each gradient step; learning starts once the buffer holds this many transitions"""
    target_update: int = _DQN["target_update"]
    """DQN: gradient steps between hard copies of the online network into the target network"""
    temperature: float = BOLTZMANN["temperature"]
    """Boltzmann exploration: initial temperature T0 (eq. 19-20)"""
    temperature_min: float = BOLTZMANN["temperature_min"]
    """Boltzmann exploration: the temperature's floor"""
    temperature_decay: float = BOLTZMANN["decay"]
    """Boltzmann exploration: the temperature's decay per step, in (0, 1]"""
    check_every: int = 250
    """K: learning steps between greedy checks of the stop rule"""
    success_steps: int = 50_000
    """avoidance: collision-free greedy steps that end training; goal_seeking: the step cap of a check"""
    check_starts: Literal["all", "first"] = "all"
    """avoidance stop rule: all (greedy runs from all four named starts of the training world must survive) or first (nav_1 only, the paper's rule)"""
    forward_reward: float = 0.1
    """avoidance reward of a straight step, scaled by 1 - (turn angle) / (max turn angle); 0 leaves the repulsive term alone; >= 0"""
    max_train_steps: int = 20_000
    """give up after this many learning steps (the run is then reported as not converged)"""
    max_episode_steps: int = 1000
    """training episodes are truncated after this many steps"""
    checkpoint_every: int = 1000
    """write the run's resumable state to <out>/<run>.state.pt every this many steps (0 = only on Ctrl-C)"""
    tensorboard: bool = True
    """log to TensorBoard under <out>/tensorboard/"""
    progress: bool = True
    """show a progress bar"""

    @property
    def run_name(self) -> str:
        """``<task>_<algo>[_<init>]_seed<seed>``: the RNQL start appears only for RNQL (``<algo>-<preset>`` with a preset)."""
        if self.preset != "none":
            return f"{self.task}_{self.algo}-{self.preset}_seed{self.seed}"
        init = f"_{self.init}" if self.algo == "rnql" else ""
        return f"{self.task}_{self.algo}{init}_seed{self.seed}"


PRESENTATION_OPTIONS = ("progress", "tensorboard", "checkpoint_every")
"""Options that change how a run is shown or saved, not what it computes: a resumed run may change them."""

@dataclasses.dataclass(frozen=True)
class Domain:
    """The interval of an option's values: ``[low, high]``, either end open or unbounded.

    Examples:
        >>> str(Domain(0, 1, low_open=True)), str(Domain(1))
        ('in (0, 1]', '>= 1')
        >>> Domain(1).check("num_hidden", 0)
        Traceback (most recent call last):
        ...
        torchrl_rnql.experiments.config.ConfigError: num_hidden: must be >= 1, got 0
    """

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False

    def __str__(self) -> str:
        if self.high == math.inf:
            return f"{'>' if self.low_open else '>='} {self.low:g}"
        return f"in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}{')' if self.high_open else ']'}"

    def contains(self, value: float) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return bool(above and below)

    def check(self, name: str, value: Any) -> Any:
        """``value`` if it lies in the domain; else ConfigError naming ``name`` and the domain."""
        if not self.contains(value):
            raise ConfigError(f"{name}: must be {self}, got {value}")
        return value


_AT_LEAST_1, _AT_LEAST_0, _POSITIVE, _UNIT = Domain(1), Domain(0), Domain(0, low_open=True), Domain(0, 1, low_open=True)

DOMAINS: dict[str, Domain] = {
    **{name: _AT_LEAST_1 for name in ("num_hidden", "init_samples", "check_every", "success_steps", "max_train_steps",
                                      "max_episode_steps", "dqn_cells", "replay_size", "batch_size", "target_update")},
    "checkpoint_every": _AT_LEAST_0,  # 0 = only on Ctrl-C
    **{name: _POSITIVE for name in ("alpha", "lr", "temperature", "temperature_min", "hidden_scale")},
    "gamma": Domain(0, 1, low_open=True, high_open=True),
    "eta": _UNIT,
    "temperature_decay": _UNIT,
    "forgetting": Domain(FORGETTING_MIN, 1),
    "forward_reward": _AT_LEAST_0,
}
"""The one table of the numeric options' domains: :func:`make_config` (``rnql-train``) checks
:class:`TrainConfig` against it, and :data:`SWAP_DOMAINS` takes its entries for the same quantities."""

SWAP_DOMAINS: dict[str, Domain] = {
    **{name: DOMAINS[name] for name in ("num_hidden", "init_samples", "batch_size", "alpha", "forgetting", "lr")},
    **{name: _AT_LEAST_1 for name in ("total_frames", "frames_per_batch", "eval_episodes")},
    "replay_size": _AT_LEAST_0,  # 0: no replay buffer
    "target_update": _AT_LEAST_0,  # 0: no target network
    "learning_starts": _AT_LEAST_0,
    "gamma": Domain(0, 1),  # TorchRL's TD(0) on an episodic gymnasium task: 0 and 1 both run
}
"""The domains of :class:`SwapArgs`' numeric options (``rnql-swap-dqn``), checked by :func:`check_swap_args`."""


def check_type(name: str, value: Any, hint: Any) -> Any:
    """``value`` if it is of type ``hint`` (int, float, bool, str or a Literal); else ConfigError.

    An int is accepted for a float (and returned as a float); a bool is never a number, a float
    never an int.
    """
    if typing.get_origin(hint) is typing.Union and type(None) in typing.get_args(hint):  # Optional[X]
        inner = [h for h in typing.get_args(hint) if h is not type(None)]
        return None if value is None else check_type(name, value, inner[0])
    if typing.get_origin(hint) is Literal:
        choices = typing.get_args(hint)
        if value not in choices or type(value) is not type(choices[0]):
            raise ConfigError(f"{name}: expected one of {list(choices)}, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name}: expected a bool (true or false), got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name}: expected an int, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{name}: expected a float, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{name}: expected a finite float, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name}: expected a str, got {value!r}")
        return value
    raise TypeError(f"unsupported option type {hint!r} for {name}")  # pragma: no cover - a programming error


def check_seed(name: str, value: Any) -> int:
    """``value`` if it is an int seed in [0, 2**32 - 1]; else ConfigError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{name}: expected an int seed, got {value!r}")
    if not 0 <= value <= SEED_MAX:
        raise ConfigError(f"{name}: a seed must be in [0, 2**32 - 1], got {value}")
    return value


def _check_domains(options, domains: dict):
    """``options`` (a TrainConfig or SwapArgs) if each field of ``domains`` lies in its domain, DQN's lr
    fits float32, the seed is a seed and a preset goes with rnql; else ConfigError naming the option."""
    for name, domain in domains.items():
        domain.check(name, getattr(options, name))
    _check_float32_lr(options.algo, options.lr)
    check_seed("seed", options.seed)
    if options.preset != "none" and options.algo != "rnql":
        raise ConfigError(f"preset: {options.preset!r} is a preset of rnql; use algo rnql (got {options.algo!r})")
    return options


def make_config(**values: Any) -> TrainConfig:
    """A validated :class:`TrainConfig`: an unknown key, a wrong type or a value out of range raises
    :class:`ConfigError` naming the key.

    Examples:
        >>> make_config(num_hidden=30).num_hidden
        30
        >>> make_config(num_hidden="thirty")
        Traceback (most recent call last):
        ...
        torchrl_rnql.experiments.config.ConfigError: num_hidden: expected an int, got 'thirty'
    """
    hints = typing.get_type_hints(TrainConfig)
    unknown = sorted(set(values) - set(hints))
    if unknown:
        raise ConfigError(f"unknown option(s) {unknown}; valid options are {sorted(hints)}")
    checked = {name: check_type(name, value, hints[name]) for name, value in values.items()}
    if checked.get("lr") is None:  # the one field whose default is per algorithm (RNQL has none: BPQL's)
        checked["lr"] = learner_defaults(checked.get("algo", "rnql")).get("lr", LEARNERS["bpql"]["lr"])
    cfg = _check_domains(TrainConfig(**checked), DOMAINS)
    if cfg.forward_reward < 0:
        raise ConfigError(f"forward_reward: must be >= 0, got {cfg.forward_reward}")
    if cfg.replay_size < cfg.batch_size:
        raise ConfigError(f"replay_size: must be >= batch_size ({cfg.batch_size}), got {cfg.replay_size}")
    if cfg.temperature_min > cfg.temperature:
        raise ConfigError(f"temperature_min: must be <= temperature ({cfg.temperature}), got {cfg.temperature_min}")
    return cfg


@dataclasses.dataclass
class SwapArgs:
    """Options of ``rnql-swap-dqn``: one TorchRL DQN pipeline with the algorithm swapped in."""

    algo: Literal["dqn", "rnql", "bpql"] = "dqn"
    """dqn (MLP + DQNLoss + Adam), rnql (OSELMQNet + RNQLLoss + OSELMUpdater) or bpql (the same network, every weight by SGD)"""
    preset: Literal["none", "robust"] = "none"
    """rnql only: robust = make_learner's robust preset (docs/robust.md): ScaledOSELMQNet + FittedQUpdater, its own replay (refits every 100 frames), epsilon-greedy 1 -> 0.05 over 10k frames; frames_per_batch 1 becomes 50 and replay_size, learning_starts, target_update, num_hidden, init_samples, alpha, forgetting, lr do not apply"""
    env: str = "CartPole-v1"
    """a gymnasium id with a Discrete action space"""
    seed: int = 0
    """seed of torch, the env and the hidden layer, in [0, 2**32 - 1]"""
    total_frames: int = 20_000
    """frames to collect, >= 1"""
    frames_per_batch: int = 1
    """1: the paper's online regime (one update per transition); more: batched collection; in [1, total_frames]"""
    replay_size: int = 10_000
    """0: no replay buffer, learn from the collected batch itself; >= 0"""
    batch_size: int = 64
    """replay batch (a chunk for RNQL), >= 1"""
    learning_starts: int = 1_000
    """frames collected before learning from the replay buffer, >= 0"""
    gamma: float = 0.99
    """discount factor, in [0, 1]"""
    target_update: int = 500
    """hard target-network update every N updates (0: no target network); >= 0"""
    num_hidden: int = 100
    """L for rnql/bpql, >= 1"""
    init_samples: int = 100
    """RNQL: N0 of the initialisation phase, >= 1"""
    alpha: float = 1.0
    """RNQL: LSQI norm bound, > 0"""
    forgetting: float = 1.0
    """RNQL: RLS forgetting factor, in [1e-3, 1]"""
    lr: float = 1e-3
    """DQN (Adam) / BPQL (SGD) learning rate, > 0"""
    eval_episodes: int = 5
    """greedy episodes of the final evaluation, >= 1"""
    out: str = "outputs/swap-dqn"
    """where the TensorBoard logs and result.json go"""
    device: str = "auto"
    """torch device: auto (cuda when available, else cpu), cpu, cuda, cuda:1, ... (one this machine has)"""


FLOAT32_MAX = 3.4028234663852886e38
"""The largest float32: DQN's network is float32, and Adam cannot apply a learning rate beyond it."""


def _check_float32_lr(algo: str, lr: float) -> None:
    if algo == "dqn" and lr > FLOAT32_MAX:
        raise ConfigError(f"lr: DQN's network is float32, so its learning rate must be <= {FLOAT32_MAX:.7g}, got {lr:g}")


ROBUST_FRAMES_PER_BATCH = 50
"""``rnql-swap-dqn --preset robust``: the Collector batch that ``frames_per_batch`` 1 becomes (docs/robust.md)."""


def check_swap_args(args: SwapArgs) -> SwapArgs:
    """``args`` if every option lies in its domain (:data:`SWAP_DOMAINS`, the seed, the preset, the batch
    within ``total_frames``); else :class:`ConfigError` naming the option. Needs neither torch nor the env."""
    _check_domains(args, SWAP_DOMAINS)
    frames = swap_frames_per_batch(args)
    if frames > args.total_frames:
        given = "" if frames == args.frames_per_batch else " (the robust preset's batch for frames_per_batch 1)"
        raise ConfigError(f"frames_per_batch: must be <= total_frames ({args.total_frames}), got {frames}{given}")
    return args


def swap_frames_per_batch(args: SwapArgs) -> int:
    """The Collector batch of a swap run: ``frames_per_batch``, or 50 for the robust preset's default 1."""
    return ROBUST_FRAMES_PER_BATCH if args.preset == "robust" and args.frames_per_batch == 1 else args.frames_per_batch


def make_swap_args(**values: Any) -> SwapArgs:
    """A validated :class:`SwapArgs` (types by :func:`check_type`, ranges by :func:`check_swap_args`);
    an unknown key, a wrong type or a value out of its domain raises :class:`ConfigError` naming the key.

    Examples:
        >>> make_swap_args(gamma=1.5)
        Traceback (most recent call last):
        ...
        torchrl_rnql.experiments.config.ConfigError: gamma: must be in [0, 1], got 1.5
    """
    hints = typing.get_type_hints(SwapArgs)
    unknown = sorted(set(values) - set(hints))
    if unknown:
        raise ConfigError(f"unknown option(s) {unknown}; valid options are {sorted(hints)}")
    return check_swap_args(SwapArgs(**{name: check_type(name, value, hints[name]) for name, value in values.items()}))
