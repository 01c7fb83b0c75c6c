"""Train the avoidance module (spec §7-8): no goal, repulsive-potential reward, terminal on collision.

Training episodes start at random collision-free poses of the training world (``simple``); every K
learning steps the frozen greedy policy runs from the world's ``nav_1`` start, and training stops
once it moves ``success_steps`` (50,000) steps without collision.

    python scripts/train_avoidance.py --algo rnql --init lsqi --seed 0
    python scripts/train_avoidance.py --algo bpql --seed 0 --logdir runs
    tensorboard --logdir runs
"""
from __future__ import annotations

import collections
import math

from train_behaviour import BehaviourTask, parse_config, report, train


class StallDetector:
    """True once the robot's net displacement over the last ``window`` steps is under
    ``min_displacement`` map units: it is spinning on the spot, not moving.

    "Continuous moving time without collision" (spec §8) presumes the robot moves. A policy that
    always turns at the sharpest rate circles a 3.8-unit radius forever and never collides; this ends
    its run, so it cannot pass the stop rule or score 50,000 in the tests. At speed 2 a robot covers
    200 units of path in 100 steps; 20 units of net displacement is a low bar for anything but spinning.
    """

    def __init__(self, window: int = 100, min_displacement: float = 20.0) -> None:
        self.window = window
        self.min_displacement = min_displacement
        self._xy = collections.deque(maxlen=window + 1)

    def __call__(self, info: dict) -> bool:
        pose = info["pose"]
        self._xy.append((float(pose[0]), float(pose[1])))
        if len(self._xy) <= self.window:
            return False
        (x0, y0), (x1, y1) = self._xy[0], self._xy[-1]
        return math.hypot(x1 - x0, y1 - y0) < self.min_displacement


def survived(rollout, cfg) -> bool:
    """Stop rule (spec §8): the greedy policy moved ``success_steps`` steps without a collision
    (and without stalling, see :class:`StallDetector`)."""
    return rollout.steps >= cfg.success_steps and not rollout.terminated


AVOIDANCE = BehaviourTask(
    name="avoidance",
    env_id="RNQL/Avoidance-v0",
    default_world="simple",
    train_start="random",
    check_start="nav_1",
    succeeded=survived,
    make_until=StallDetector,
)


def main(argv=None):
    cfg = parse_config(argv, description=__doc__)
    result = train(cfg, AVOIDANCE)
    report(result)
    return result


if __name__ == "__main__":
    main()
