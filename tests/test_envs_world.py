"""World files, their validation, the shipped layouts and the procedural generators."""

import json
import math

import numpy as np
import pytest
import yaml

from rnql_envs import NavigationEnv
from rnql_envs.robot import RobotBody
from rnql_envs.obstacles import Circle, Polygon, Segment
from rnql_envs.world import World
from rnql_envs.world_file import WorldFileError, available_worlds

# Every start pose the paper quotes, by world and name: (x, y, heading in degrees).
QUOTED_STARTS = {
    "open": {"train": (49, 52, 0), "test_1": (41, 38, 0), "test_2": (248, 157, 0), "test_3": (106, 147, 90), "test_4": (97, 108, 180)},
    "simple": {"nav_1": (96, 176, 0), "nav_2": (31, 32, 0), "nav_3": (180, 41, 0), "nav_4": (28, 219, 90)},
    "complex": {"nav_1": (27, 28, 0), "nav_2": (48, 165, 0), "nav_3": (30, 338, 90), "nav_4": (256, 55, 90)},
    "maze": {"nav_1": (25, 327, -90), "nav_2": (26, 58, 90), "nav_3": (101, 237, 90), "nav_4": (253, 23, 90)},
}


def obstacle_boundary(ob, n=200):
    """Points on an obstacle's outline (for gap measurements)."""
    if isinstance(ob, Polygon):
        v = np.asarray(ob.vertices)
        t = np.linspace(0, 1, 50)[:, None]
        return np.vstack([a + (b - a) * t for a, b in zip(v, np.roll(v, -1, axis=0))])
    if isinstance(ob, Circle):
        t = np.linspace(0, 2 * np.pi, n)
        return np.c_[ob.center[0] + ob.radius * np.cos(t), ob.center[1] + ob.radius * np.sin(t)]
    a, b = np.asarray(ob.a), np.asarray(ob.b)
    d = b - a
    normal = np.array([-d[1], d[0]]) / np.linalg.norm(d) * ob.radius
    t = np.linspace(0, 1, 80)[:, None]
    c = np.linspace(0, 2 * np.pi, 40)
    caps = [np.c_[p[0] + ob.radius * np.cos(c), p[1] + ob.radius * np.sin(c)] for p in (a, b)]
    return np.vstack([a + d * t + normal, a + d * t - normal, *caps])


def narrow_gaps(world, minimum=30.0):
    """Gaps between two obstacles, or an obstacle and a wall, that are open but narrower than ``minimum``."""
    found = []
    outlines = [(world.obstacle_origin[i], obstacle_boundary(ob)) for i, ob in enumerate(world.obstacles)]
    for i, (origin_i, p) in enumerate(outlines):
        for wall, gap in (("left", p[:, 0].min()), ("right", world.width - p[:, 0].max()),
                          ("bottom", p[:, 1].min()), ("top", world.height - p[:, 1].max())):
            if 0.5 < gap < minimum:
                found.append((origin_i, wall, gap))
        for origin_j, q in outlines[i + 1:]:
            if origin_j == origin_i:
                continue  # parts of one polyline
            gap = np.sqrt(((p[:, None, :] - q[None, :, :]) ** 2).sum(-1)).min()
            if 0.5 < gap < minimum:
                found.append((origin_i, origin_j, gap))
    return found


def test_shipped_worlds():
    assert set(available_worlds()) >= {"open", "simple", "complex", "maze"}
    for name in ("open", "simple", "complex", "maze"):
        world = World.load(name)
        assert (world.width, world.height) == (270, 350)  # 270, not 260: docs/worlds.md, "The four worlds"
        assert world.walls
        assert world.name == name
    assert len(World.load("open").obstacles) == 0
    assert len(World.load("simple").obstacles) == 4
    complex_world = World.load("complex")
    assert len(complex_world.obstacles) >= 8
    assert {type(ob) for ob in complex_world.obstacles} == {Polygon, Circle, Segment}
    assert set(World.load("maze").goals) == {"near", "far"}


@pytest.mark.parametrize("name", sorted(QUOTED_STARTS))
def test_every_quoted_start_is_named_and_collision_free(name):
    world = World.load(name)
    space = world.build_space()
    body = RobotBody()
    for key, (x, y, heading) in QUOTED_STARTS[name].items():
        sx, sy, theta = world.start(key)
        assert (sx, sy) == (x, y)
        assert theta == pytest.approx(math.radians(heading))
        assert not body.collides(space, sx, sy, theta)
        assert world.clearance(sx, sy, space) > body.circumradius


@pytest.mark.parametrize("name", ["open", "simple", "complex", "maze"])
def test_goals_stand_at_the_specified_distance_from_obstacles(name):
    world = World.load(name)
    space = world.build_space()
    for key, goal in world.goals.items():
        clearance = world.clearance(*goal, space)
        if name == "maze" and key == "near":
            assert 20 <= clearance <= 30, clearance  # paper Fig. 15: close to the walls
        else:
            assert 40 <= clearance <= 80, (key, clearance)
    assert world.default_goal in world.goals


@pytest.mark.parametrize("name", ["simple", "complex", "maze"])
def test_corridors_are_at_least_30_units_wide(name):
    assert narrow_gaps(World.load(name)) == []


def _switching_heuristic(obs, env):
    """A hand-written navigator: turn away from the nearer side under d_s, else steer to the goal."""
    n = len(env.sensor)
    ranges = obs[:n] * env.sensor_range
    if ranges.min() < env.safe_distance:
        left, right = ranges[3] + ranges[4], ranges[0] + ranges[1]
        sharp = ranges[2] < env.safe_distance or min(ranges[1], ranges[3]) < env.safe_distance
        return (4 if left >= right else 0) if sharp else (3 if left >= right else 1)
    theta_e = obs[n] * math.pi
    return int(np.argmin(np.abs(np.radians(env.actions_deg) - theta_e)))


@pytest.mark.parametrize("name", ["simple", "complex", "maze"])
def test_every_goal_is_reachable_from_every_start(name):
    """A reactive avoid-or-seek navigator (eq. 9 with a hand-written avoider) reaches every goal."""
    world = World.load(name)
    for goal in world.goals:
        for start in world.starts:
            env = NavigationEnv(world, start=start, goal=goal, max_episode_steps=2000)
            obs, info = env.reset(seed=0)
            terminated = truncated = False
            while not (terminated or truncated):
                obs, _, terminated, truncated, info = env.step(_switching_heuristic(obs, env))
            assert not info["collision"], (goal, start, info["pose"])
            assert info["goal_distance"] < env.goal_radius, (goal, start)


# ------------------------------------------------------------------------------ world files


def _minimal(**extra):
    data = {"name": "t", "size": [100, 100], "obstacles": [{"type": "circle", "center": [50, 50], "radius": 10}],
            "starts": {"s": {"x": 20, "y": 20, "heading_deg": 0}}, "goals": {"g": {"x": 80, "y": 80}}}
    data.update(extra)
    return data


def test_load_from_user_paths_yaml_and_json(tmp_path):
    data = _minimal()
    (tmp_path / "mine.yaml").write_text(yaml.safe_dump(data))
    (tmp_path / "mine.json").write_text(json.dumps(data))
    for path in (tmp_path / "mine.yaml", tmp_path / "mine.json", str(tmp_path / "mine.yaml")):
        world = World.load(path)
        assert world.obstacles == (Circle((50.0, 50.0), 10.0),)
        assert world.start("s") == (20.0, 20.0, 0.0)
        assert world.goal() == (80.0, 80.0)


def test_save_and_load_round_trip(tmp_path):
    for name in ("simple", "complex", "maze"):
        world = World.load(name)
        again = World.load(world.save(tmp_path / f"{name}.yaml"))
        assert again.obstacles == world.obstacles
        assert again.goals == world.goals
        for key, pose in world.starts.items():
            assert again.starts[key] == pytest.approx(pose)


@pytest.mark.parametrize(
    "data, field, words",
    [
        (_minimal(colour="red"), "colour", "unknown key"),
        (_minimal(obstacles=[{"type": "circle", "center": [50, 50], "radius": 10, "rotation": 3}]), "obstacles[0].rotation", "unknown key"),
        (_minimal(obstacles=[{"type": "polygon", "vertices": [[10, 10], [60, 10], [35, 20], [35, 60]]}]), "obstacles[0].vertices", "not convex"),
        (_minimal(obstacles=[{"type": "polygon", "vertices": [[50, 90], [62, 12], [10, 62], [90, 62], [38, 12]]}]), "obstacles[0].vertices", "self-intersecting"),
        (_minimal(obstacles=[{"type": "hexagon", "center": [50, 50]}]), "obstacles[0].type", "expected one of"),
        (_minimal(obstacles=[{"type": "circle", "center": [50, 50], "radius": -1}]), "obstacles[0].radius", "> 0"),
        (_minimal(obstacles=[{"type": "circle", "center": [50], "radius": 3}]), "obstacles[0].center", "point"),
        (_minimal(starts={"s": {"x": 45, "y": 50, "heading_deg": 0}}), "starts.s", "overlaps obstacles[0]"),
        (_minimal(starts={"s": {"x": 2, "y": 50}}), "starts.s", "overlaps"),
        (_minimal(starts={"s": {"x": 20, "y": 20, "theta": 0}}), "starts.s.theta", "unknown key"),
        (_minimal(goals={"g": {"x": 50, "y": 52}}), "goals.g", "inside obstacles[0]"),
        (_minimal(goals={"g": {"x": 150, "y": 50}}), "goals.g", "outside the arena"),
        (_minimal(default_goal="nope"), "default_goal", "not one of goals"),
        (_minimal(size=[100]), "size", "width, height"),
        (_minimal(walls="yes"), "walls", "true or false"),
        ({"obstacles": []}, "size", "missing"),
    ],
)
def test_malformed_world_file_names_the_file_and_the_field(tmp_path, data, field, words):
    path = tmp_path / "bad_world.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(WorldFileError) as info:
        World.load(path)
    message = str(info.value)
    assert str(path) in message
    assert f": {field}:" in message
    assert words in message
    assert info.value.field == field


def test_unparsable_file_and_unknown_name(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("size: [270, 350\n")
    with pytest.raises(WorldFileError, match="broken.yaml: <file>: cannot parse"):
        World.load(path)
    with pytest.raises(ValueError, match="unknown world 'atlantis'.*simple"):
        World.load("atlantis")
    with pytest.raises(FileNotFoundError):
        World.load(tmp_path / "missing.yaml")


def test_rectangles_and_polylines_expand_to_primitives():
    world = World.from_dict(_minimal(obstacles=[
        {"type": "rectangle", "center": [50, 50], "size": [20, 10], "angle_deg": 90},
        {"type": "polyline", "points": [[10, 90], [40, 90], [40, 70]], "radius": 2},
    ]))
    rect = world.obstacles[0]
    np.testing.assert_allclose(np.sort(np.asarray(rect.vertices), axis=0),
                               [[45, 40], [45, 40], [55, 60], [55, 60]], atol=1e-9)
    assert world.obstacles[1:] == (Segment((10.0, 90.0), (40.0, 90.0), 2.0), Segment((40.0, 90.0), (40.0, 70.0), 2.0))
    assert world.obstacle_origin == (0, 1, 1)


# ------------------------------------------------------------------------------ generators


def test_random_obstacles_is_seeded_valid_and_leaves_wide_corridors():
    a, b, c = World.random_obstacles(3), World.random_obstacles(3), World.random_obstacles(4)
    assert a.to_dict() == b.to_dict()
    assert a.obstacles != c.obstacles
    assert len(a.obstacles) == 10
    assert narrow_gaps(a, minimum=30.0) == []
    space = a.build_space()
    body = RobotBody()
    assert len(a.starts) == 4
    for x, y, theta in a.starts.values():
        assert not body.collides(space, x, y, theta)
    assert 40 <= a.clearance(*a.goal(), space) <= 80


def test_random_maze_is_seeded_and_a_perfect_maze():
    rows, cols = 5, 4
    a, b, c = World.random_maze(7, rows=rows, cols=cols), World.random_maze(7, rows=rows, cols=cols), World.random_maze(8)
    assert a.to_dict() == b.to_dict()
    assert a.obstacles != c.obstacles
    interior_edges = rows * (cols - 1) + cols * (rows - 1)
    # A spanning tree of the cells opens cells - 1 edges; every other interior edge is a wall.
    assert len(a.obstacles) == interior_edges - (rows * cols - 1)
    space = a.build_space()
    for x, y, theta in a.starts.values():
        assert not RobotBody().collides(space, x, y, theta)
    assert a.clearance(*a.goal(), space) > 25


def test_generator_arguments_are_validated():
    with pytest.raises(ValueError, match="num_obstacles"):
        World.random_obstacles(0, num_obstacles=-1)
    with pytest.raises(ValueError, match="rows"):
        World.random_maze(0, rows=0)
    with pytest.raises(ValueError, match="too narrow"):
        World.random_maze(0, rows=40)
