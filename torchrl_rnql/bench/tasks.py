"""What the suite runs: its tasks, algorithms, thresholds, budgets and the untuned options (docs/benchmarks.md).

Tasks: the gymnasium control tasks CartPole-v1, Acrobot-v1 and MountainCar-v0 (own reward; solved
when the greedy mean over 10 episodes reaches gymnasium's ``reward_threshold``: 475, -100, -110),
and the robot tasks RNQL/Avoidance-v0 (the honest stop rule), RNQL/GoalSeeking-v0 (the goal from
the training start and the four test starts) and RNQL/Navigation-v0:<world> (the two modules
switched by eq. 9, from every nav_* start of simple, complex or maze).

Algorithms: rnql (the paper's), rnql-robust (the robust preset as a batch of learners:
``make_batched_robust_learner``; ``--per_seed``: ``make_learner(..., preset="robust")`` per seed), bpql, dqn
(TorchRL) and sb3-dqn (Stable-Baselines3 DQN with rl-baselines3-zoo's hyperparameters).
"""
from __future__ import annotations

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

BATCHED_GYM = {
    "rnql": dict(learner=dict(num_hidden=100, gamma=0.99, init_samples=100, alpha=1.0, covariance="shared")),
    "bpql": dict(learner=dict(num_hidden=100, gamma=0.99, lr=0.05)),
    "dqn": dict(learner=dict(gamma=0.99, lr=1e-3, dqn_cells=(128, 128), replay_size=50_000, batch_size=64,
                             target_update=500, max_grad_norm=10.0)),
}
"""The options of rnql / bpql / dqn on the gym tasks (:func:`~torchrl_rnql.bench.gym_runs.run_gym_batch`):
one transition per update, Boltzmann exploration for all three (T0 = 1, decay 0.999 per frame,
T_min = 0.02): the batched pipeline's. Not tuned."""
BOLTZMANN = dict(temperature=1.0, temperature_min=0.02, decay=0.999)

BATCHED_FIELDS = {
    "rnql": ("num_hidden", "activation", "hidden_scale", "gamma", "init", "init_samples", "alpha", "eta",
             "covariance", "forgetting", "max_trace"),
    "bpql": ("num_hidden", "activation", "hidden_scale", "gamma", "lr"),
    "dqn": ("gamma", "lr", "dqn_cells", "replay_size", "batch_size", "target_update", "max_grad_norm"),
}
"""The ``make_batched_learner`` options of each algorithm that ``--set`` may change (with :data:`BOLTZMANN`'s)."""


def default_frames(task: str, algo: str) -> int:
    """The budget of ``(task, algo)`` when ``--frames`` is not given (sb3-dqn: the zoo's ``n_timesteps``)."""
    if algo == "sb3-dqn" and task in ZOO_DQN:
        return ZOO_DQN[task]["n_timesteps"]
    return OUR_FRAMES.get(task, 0)
