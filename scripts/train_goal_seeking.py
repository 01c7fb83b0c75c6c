"""Train the goal-seeking module (spec §7-8): no obstacles, attractive-potential reward.

Training episodes start at (49, 52, 0) in the ``open`` world (the paper's Fig. 8); every K learning
steps the frozen greedy policy runs from the same start, and training stops once it reaches the goal
(within ``success_steps`` steps).

    python scripts/train_goal_seeking.py --algo rnql --seed 0
"""
from __future__ import annotations

from train_behaviour import BehaviourTask, parse_config, report, train


def reached_goal(rollout, cfg) -> bool:
    """Stop rule (spec §8): the greedy policy reached the goal from the training start."""
    return rollout.terminated and not rollout.info["collision"]


GOAL_SEEKING = BehaviourTask(
    name="goal_seeking",
    env_id="RNQL/GoalSeeking-v0",
    default_world="open",
    train_start="train",
    check_start="train",
    succeeded=reached_goal,
)


def main(argv=None):
    cfg = parse_config(argv, description=__doc__)
    result = train(cfg, GOAL_SEEKING)
    report(result)
    return result


if __name__ == "__main__":
    main()
