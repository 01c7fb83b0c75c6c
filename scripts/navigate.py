"""Combined navigation (spec §7-8, paper Figs. 13-17): two trained modules and the switching function.

Loads an avoidance and a goal-seeking checkpoint, combines them with `BehaviourSwitch` (eq. 9: the
avoidance module acts while the nearest range is below the safe distance, the goal-seeking module
otherwise; both greedy, no learning) and drives `RNQL/Navigation-v0` from each start through
TorchRL's `GymEnv.rollout`. It prints a table (success, steps, collisions, minimum clearance, the
share of avoidance steps) and saves the trajectory figure.

    python scripts/navigate.py --world maze --goal far
    python scripts/navigate.py --world simple --avoidance my_avoid.pt --goal-seeking my_goal.pt
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import pathlib
import sys

import numpy as np
import torch
from torchrl.envs import GymEnv
from torchrl.envs.gym_like import default_info_dict_reader

import rnql_envs
from torchrl_rnql import BehaviourSwitch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from train_behaviour import load_module  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parents[1]
SHIPPED = REPO / "checkpoints" / "shipped"


@dataclasses.dataclass
class NavigationResult:
    world: str
    goal: str
    start: str
    success: bool
    steps: int
    collision: bool
    min_clearance: float
    avoidance_share: float
    trajectory: np.ndarray


def load_behaviours(avoidance_path, goal_path):
    """The two trained modules, checked to be what their role needs: ``(avoidance, goal_seeking)``."""
    avoid, avoid_ckpt = load_module(avoidance_path)
    goal, goal_ckpt = load_module(goal_path)
    if avoid_ckpt["task"] != "avoidance":
        raise ValueError(f"{avoidance_path} holds a {avoid_ckpt['task']!r} module, not an avoidance module")
    if goal_ckpt["task"] != "goal_seeking":
        raise ValueError(f"{goal_path} holds a {goal_ckpt['task']!r} module, not a goal-seeking module")
    return avoid, goal


def navigate(world: str, goal: str | None, starts, *, avoidance, goal_seeking, safe_distance: float = 15.0,
             max_steps: int = 2000) -> list[NavigationResult]:
    """Drive the switched policy from each named start; one result per start."""
    avoid, goal_net = load_behaviours(avoidance, goal_seeking)
    results = []
    for start in starts:
        env = GymEnv("RNQL/Navigation-v0", world=world, goal=goal, start=start, safe_distance=safe_distance,
                     max_episode_steps=max_steps, categorical_action_encoding=True)
        env.set_info_dict_reader(default_info_dict_reader(["pose", "min_range", "collision", "goal_distance"]))
        base = env._env.unwrapped
        switch = BehaviourSwitch(avoid, goal_net, env.action_spec, num_ranges=len(base.sensor),
                                 sensor_range=base.sensor_range, safe_distance=safe_distance)
        env.set_seed(0)
        with torch.no_grad():
            td = env.rollout(max_steps, policy=switch, break_when_any_done=True)
        nxt = td["next"]
        poses = torch.cat([td["pose"][:1], nxt["pose"]]).numpy()
        collision = bool(nxt["collision"].any())
        reached = bool(nxt["terminated"][-1].item()) and not collision
        results.append(NavigationResult(
            world=world, goal=goal or "default", start=start, success=reached, steps=int(td.shape[0]),
            collision=collision, min_clearance=float(torch.cat([td["min_range"][:1], nxt["min_range"]]).min()),
            avoidance_share=float(td["behaviour"].float().mean()), trajectory=poses,
        ))
        env.close()
    return results


def navigate_lean(avoid, goal, world: str, goal_name, start, *, max_steps: int, record=None):
    """One switched greedy run on the lean numpy path (for tables of many runs); ``(rollout, reached)``.

    The same decisions as :func:`navigate` (``tests/test_evaluation.py`` checks that the numpy switch
    matches the TorchRL one), without the per-step tensordicts.
    """
    import gymnasium as gym
    from torchrl.data import Categorical

    from torchrl_rnql.evaluation import greedy_rollout

    env = gym.make("RNQL/Navigation-v0", world=world, goal=goal_name, start=start).unwrapped
    switch = BehaviourSwitch(avoid, goal, Categorical(env.action_space.n), num_ranges=len(env.sensor),
                             sensor_range=env.sensor_range, safe_distance=env.safe_distance)
    rollout = greedy_rollout(env, switch.numpy_policy(), max_steps=max_steps, record=record)
    return rollout, bool(rollout.terminated and not rollout.info["collision"])


def plot_results(results: list[NavigationResult], path, *, title: str = "") -> pathlib.Path:
    """One panel per start, in the style of the paper's Figs. 13-17."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(results)
    cols = min(n, 4)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 4.0 * rows), squeeze=False)
    for ax, res in zip(axes.flat, results):
        world = rnql_envs.World.load(res.world)
        goal_xy = world.goal(None if res.goal == "default" else res.goal)
        verdict = "reached" if res.success else ("collision" if res.collision else "not reached")
        rnql_envs.plot_trajectory(world, res.trajectory, start=res.trajectory[0], goal=goal_xy, ax=ax,
                                  title=f"{res.start}: {verdict}, {res.steps} steps")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def results_table(results: list[NavigationResult]) -> str:
    lines = ["| world | goal | start | reached | steps | collision | min clearance | avoidance steps |",
             "|---|---|---|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r.world} | {r.goal} | {r.start} | {'yes' if r.success else 'no'} | {r.steps} | "
                     f"{'yes' if r.collision else 'no'} | {r.min_clearance:.1f} | {100 * r.avoidance_share:.0f}% |")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--world", default="simple", help="world name or file (default: simple)")
    parser.add_argument("--goal", default=None, help="named goal of the world (default: its default goal)")
    parser.add_argument("--starts", nargs="+", default=None,
                        help="named starts (default: every nav_* start of the world)")
    parser.add_argument("--avoidance", default=str(SHIPPED / "avoidance_rnql.pt"), help="avoidance checkpoint")
    parser.add_argument("--goal-seeking", default=str(SHIPPED / "goal_seeking_rnql.pt"), help="goal-seeking checkpoint")
    parser.add_argument("--safe-distance", type=float, default=15.0, help="d_s of eq. 9, map units")
    parser.add_argument("--max-steps", type=int, default=2000)
    parser.add_argument("--figure", default=None, help="where to save the figure (default: outputs/navigate_<world>.png)")
    args = parser.parse_args(argv)

    world = rnql_envs.World.load(args.world)
    starts = args.starts or sorted(name for name in world.starts if name.startswith("nav_"))
    if not starts:
        parser.error(f"world {world.name!r} has no nav_* starts; pass --starts")
    unknown = [s for s in starts if s not in world.starts]
    if unknown:
        parser.error(f"unknown starts {unknown} for world {world.name!r}; it has {sorted(world.starts)}")
    results = navigate(args.world, args.goal, starts, avoidance=args.avoidance, goal_seeking=args.goal_seeking,
                       safe_distance=args.safe_distance, max_steps=args.max_steps)
    print(results_table(results))
    tag = world.name + (f"_{args.goal}" if args.goal else "")
    figure = plot_results(results, args.figure or REPO / "outputs" / f"navigate_{tag}.png",
                          title=f"Combined navigation in {world.name} (switching function, eq. 9)")
    reached = sum(r.success for r in results)
    print(f"\nreached the goal from {reached}/{len(results)} starts; figure saved to {figure}")
    return results


if __name__ == "__main__":
    main()
