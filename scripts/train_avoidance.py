"""Train the avoidance module (spec §7-8): no goal, repulsive-potential reward, terminal on collision.

Training episodes start at random collision-free poses of the training world (``simple``); every K
learning steps the frozen greedy policy runs from the world's ``nav_1`` start, and training stops
once it moves ``success_steps`` (50,000) steps without collision.

    python scripts/train_avoidance.py --algo rnql --init lsqi --seed 0
    python scripts/train_avoidance.py --algo bpql --seed 0 --logdir runs
    tensorboard --logdir runs
"""
from __future__ import annotations

from train_behaviour import BehaviourTask, parse_config, report, train


def survived(rollout, cfg) -> bool:
    """Stop rule (spec §8): the greedy policy moved ``success_steps`` steps without a collision."""
    return rollout.steps >= cfg.success_steps and not rollout.terminated


AVOIDANCE = BehaviourTask(
    name="avoidance",
    env_id="RNQL/Avoidance-v0",
    default_world="simple",
    train_start="random",
    check_start="nav_1",
    succeeded=survived,
)


def main(argv=None):
    cfg = parse_config(argv, description=__doc__)
    result = train(cfg, AVOIDANCE)
    report(result)
    return result


if __name__ == "__main__":
    main()
