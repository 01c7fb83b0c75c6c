"""What the suite runs: its tasks, algorithms, thresholds, budgets and the untuned options (docs/benchmarks.md).

Tasks: the gymnasium tasks CartPole-v1, Acrobot-v1, MountainCar-v0 and LunarLander-v3 (own reward;
solved when the greedy mean over 10 episodes reaches gymnasium's ``reward_threshold``: 475, -100, -110,
200; LunarLander-v3 needs Box2D, in the ``bench`` extra),
and the robot tasks RNQL/Avoidance-v0 (the honest stop rule), RNQL/GoalSeeking-v0 (the goal from
the training start and the four test starts) and RNQL/Navigation-v0:<world> (the two modules
switched by eq. 9, from every nav_* start of simple, complex or maze).

Algorithms: rnql (the paper's), rnql-robust (the robust preset as a batch of learners:
``make_batched_robust_learner``; ``--per_seed``: ``make_learner(..., preset="robust")`` per seed), bpql, dqn
(TorchRL), sb3-dqn and sb3-ppo (Stable-Baselines3 DQN and PPO with rl-baselines3-zoo's hyperparameters
at :data:`ZOO_COMMIT`).
"""
from __future__ import annotations

GYM_TASKS = ("CartPole-v1", "Acrobot-v1", "MountainCar-v0", "LunarLander-v3")
NAV_WORLDS = {"simple": [("simple", None)], "complex": [("complex", None)], "maze": [("maze", "near"), ("maze", "far")]}
NAV_TASKS = tuple(f"RNQL/Navigation-v0:{w}" for w in NAV_WORLDS)
ROBOT_KINDS = {"RNQL/Avoidance-v0": "avoidance", "RNQL/GoalSeeking-v0": "goal_seeking"}
TASKS = GYM_TASKS + tuple(ROBOT_KINDS) + NAV_TASKS
ALGOS = ("rnql", "rnql-robust", "bpql", "dqn", "sb3-dqn", "sb3-ppo")
THRESHOLDS = {"CartPole-v1": 475.0, "Acrobot-v1": -100.0, "MountainCar-v0": -110.0, "LunarLander-v3": 200.0}
"""gymnasium's ``reward_threshold`` of each task's registration (checked against the registry at run time)."""

ZOO_COMMIT = "22e3ff2450fd92033f7f032915e1f64894a09584"
"""The DLR-RM/rl-baselines3-zoo commit (2026-04-23) :data:`ZOO_DQN` and :data:`ZOO_PPO` are copied from
(``hyperparams/dqn.yml``, ``hyperparams/ppo.yml``); every new sb3-dqn/sb3-ppo gym record carries it in
``options.zoo_commit``. Records without it were made with the settings of zoo commit 019107e (June 2020)."""
ZOO_OLD_COMMIT = "019107eb14187e85dd4cc72076390376662609b4"
"""The zoo commit of the sb3-dqn records made before :data:`ZOO_COMMIT` (no ``options.zoo_commit``)."""


def zoo_url(commit: str = ZOO_COMMIT, algo: str = "dqn") -> str:
    """The zoo's ``hyperparams/<algo>.yml`` at ``commit`` on GitHub."""
    return f"https://github.com/DLR-RM/rl-baselines3-zoo/blob/{commit}/hyperparams/{algo}.yml"


_ZOO_DQN_TUNED = dict(n_timesteps=100_000, learning_rate=6.3e-4, batch_size=128, buffer_size=50_000, learning_starts=0,
                      gamma=0.99, target_update_interval=250, train_freq=4, gradient_steps=-1,
                      exploration_fraction=0.12, exploration_final_eps=0.1, policy_kwargs=dict(net_arch=[256, 256]))
ZOO_DQN = {  # hyperparams/dqn.yml @ ZOO_COMMIT, every field of the entry but ``policy: 'MlpPolicy'``
    "CartPole-v1": dict(n_timesteps=50_000, learning_rate=2.3e-3, batch_size=64, buffer_size=100_000,
                        learning_starts=1000, gamma=0.99, target_update_interval=10, train_freq=256,
                        gradient_steps=128, exploration_fraction=0.16, exploration_final_eps=0.04,
                        policy_kwargs=dict(net_arch=[256, 256])),
    "Acrobot-v1": dict(_ZOO_DQN_TUNED),  # the zoo's Acrobot-v1 and LunarLander-v3 entries are the same
    "MountainCar-v0": dict(n_timesteps=120_000, learning_rate=4e-3, batch_size=128, buffer_size=10_000,
                           learning_starts=1000, gamma=0.98, target_update_interval=600, train_freq=16,
                           gradient_steps=8, exploration_fraction=0.2, exploration_final_eps=0.07,
                           policy_kwargs=dict(net_arch=[256, 256])),
    "LunarLander-v3": dict(_ZOO_DQN_TUNED),
}
"""SB3 ``DQN`` options (and the zoo's ``n_timesteps``, the sb3-dqn budget). ``gradient_steps=-1``: as many
gradient steps as environment steps in the rollout (SB3's meaning)."""
ZOO_PPO = {  # hyperparams/ppo.yml @ ZOO_COMMIT, every field of the entry but ``policy: 'MlpPolicy'``
    "CartPole-v1": dict(n_envs=8, n_timesteps=100_000, n_steps=32, batch_size=256, gae_lambda=0.8, gamma=0.98,
                        n_epochs=20, ent_coef=0.0, learning_rate="lin_0.001", clip_range="lin_0.2"),
    "Acrobot-v1": dict(normalize=True, n_envs=16, n_timesteps=1_000_000, n_steps=256, gae_lambda=0.94, gamma=0.99,
                       n_epochs=4, ent_coef=0.0),
    "MountainCar-v0": dict(normalize=True, n_envs=16, n_timesteps=1_000_000, n_steps=16, gae_lambda=0.98,
                           gamma=0.99, n_epochs=4, ent_coef=0.0),
    "LunarLander-v3": dict(n_envs=16, n_timesteps=1_000_000, n_steps=1024, batch_size=64, gae_lambda=0.98,
                           gamma=0.999, n_epochs=4, ent_coef=0.01),
}
"""The zoo's PPO entries as written there (``lin_X``: a linear schedule from X to 0; a field the entry
omits takes SB3's default, e.g. Acrobot/MountainCar: ``batch_size=64``, ``learning_rate=3e-4``,
``clip_range=0.2``); ``normalize``: a ``VecNormalize`` with the entry's ``gamma`` (:mod:`.sb3`)."""
PPO_FRAME_CAP = 200_000
"""sb3-ppo's default budget: the zoo's ``n_timesteps`` up to this; a shorter run records
``options.budget_capped_from`` (the zoo's)."""
ZOO_ALGOS = {"sb3-dqn": ZOO_DQN, "sb3-ppo": ZOO_PPO}

OUR_FRAMES = {"CartPole-v1": 25_000, "Acrobot-v1": 100_000, "MountainCar-v0": 120_000, "LunarLander-v3": 200_000,
              "RNQL/Avoidance-v0": 15_000, "RNQL/GoalSeeking-v0": 5_000}
"""Default budgets (frames; learning steps on the robot tasks: the protocol's caps) of rnql/rnql-robust/bpql/dqn
under the v1 protocol."""
OUR_FRAMES_V2 = dict(OUR_FRAMES, **{"Acrobot-v1": 50_000})
"""The same under suite v2: the budgets of its targets (:data:`~torchrl_rnql.bench.protocol_v2.TARGETS`;
Acrobot-v1 50,000 frames, was 100,000)."""
EVAL_EPISODES = 10
FINAL_EPISODES = 20
"""Episodes of the held-out final score (:func:`~torchrl_rnql.bench.gym_runs.final_score`)."""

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


def default_frames(task: str, algo: str, protocol: str = "v1") -> int:
    """The budget of ``(task, algo)`` when ``--frames`` is not given (sb3-dqn: the zoo's ``n_timesteps``;
    sb3-ppo: the zoo's up to :data:`PPO_FRAME_CAP`; ours: :data:`OUR_FRAMES`, under ``protocol="v2"``
    :data:`OUR_FRAMES_V2`)."""
    if algo == "sb3-dqn" and task in ZOO_DQN:
        return ZOO_DQN[task]["n_timesteps"]
    if algo == "sb3-ppo" and task in ZOO_PPO:
        return min(ZOO_PPO[task]["n_timesteps"], PPO_FRAME_CAP)
    return (OUR_FRAMES_V2 if protocol == "v2" else OUR_FRAMES).get(task, 0)
