"""Bad input to rnql_envs: world files (size, encoding, duplicate keys, numbers, obstacle count, atomic
saves), the episode order of the unwrapped env, and invalid actions. docs/worlds.md, "Limits and bad
input", states the rules; each test here reproduces one case of the bad-input sweep."""

import json
import math
import os
import stat

import gymnasium as gym
import numpy as np
import pytest
import yaml

from rnql_envs import AvoidanceEnv, GoalSeekingEnv, NavigationEnv, World, WorldFileError, available_worlds
from rnql_envs import world_file
from rnql_envs import InvalidActionError
from rnql_envs.world_file import MAX_OBSTACLES, MAX_WORLD_FILE_BYTES, parse_world_text

MINIMAL = "size: [100, 100]\nstarts:\n  s: {x: 20, y: 20}\ngoals:\n  g: {x: 80, y: 80}\n"


def _write(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content if isinstance(content, bytes) else content.encode("utf-8"))
    return path


def _refusal(path) -> WorldFileError:
    with pytest.raises(WorldFileError) as info:
        World.load(path)
    assert str(path) in str(info.value)  # every refusal names the file
    return info.value


# ------------------------------------------------------------------------------------- file size


def test_limits_let_the_shipped_and_generated_worlds_through(tmp_path):
    for name in available_worlds():
        path = world_file.find_world_file(name)
        assert path.stat().st_size < MAX_WORLD_FILE_BYTES // 100
        assert len(World.load(name).obstacles) < MAX_OBSTACLES // 100
    # a big generated maze (about 2,400 walls) saves and loads again, in YAML and in JSON
    maze = World.random_maze(0, width=2500, height=2500, rows=50, cols=50)
    assert 2000 < len(maze.obstacles) < MAX_OBSTACLES
    for suffix in (".yaml", ".json"):
        assert World.load(maze.save(tmp_path / f"maze{suffix}")).obstacles == maze.obstacles


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_file_over_the_byte_cap_is_refused_before_parsing(tmp_path, suffix):
    # valid text, padded just past the cap with whitespace: refused by its size alone
    body = MINIMAL if suffix == ".yaml" else json.dumps(yaml.safe_load(MINIMAL))
    path = _write(tmp_path, f"huge{suffix}", body + " " * (MAX_WORLD_FILE_BYTES + 1 - len(body)))
    assert path.stat().st_size == MAX_WORLD_FILE_BYTES + 1
    err = _refusal(path)
    assert err.field == "<file>"
    assert f"{MAX_WORLD_FILE_BYTES + 1:,} bytes" in str(err) and f"{MAX_WORLD_FILE_BYTES:,} bytes" in str(err)
    assert "MAX_WORLD_FILE_BYTES" in str(err)


def test_file_at_the_byte_cap_loads(tmp_path):
    text = MINIMAL + "#" * (MAX_WORLD_FILE_BYTES - len(MINIMAL) - 1) + "\n"  # one long comment
    path = _write(tmp_path, "full.yaml", text)
    assert path.stat().st_size == MAX_WORLD_FILE_BYTES
    assert World.load(path).width == 100.0


def _circles(n):
    return [{"type": "circle", "center": [5 + i % 90, 5 + (i // 90) % 90], "radius": 0.2} for i in range(n)]


def test_too_many_obstacles_under_the_byte_cap(tmp_path):
    # JSON: MAX_OBSTACLES + 1 distinct obstacles in about half a megabyte
    path = _write(tmp_path, "crowded.json", json.dumps({"size": [100, 100], "obstacles": _circles(MAX_OBSTACLES + 1)}))
    assert path.stat().st_size < MAX_WORLD_FILE_BYTES
    err = _refusal(path)
    assert err.field == "obstacles" and f"{MAX_OBSTACLES + 1:,} obstacles" in str(err) and f"{MAX_OBSTACLES:,}" in str(err)
    # YAML: one obstacle and MAX_OBSTACLES aliases of it, 40 KB
    text = "size: [100, 100]\nobstacles: [&c {type: circle, center: [50, 50], radius: 1}" + ", *c" * MAX_OBSTACLES + "]\n"
    err = _refusal(_write(tmp_path, "aliases.yaml", text))
    assert err.field == "obstacles"
    # a polyline counts one obstacle per segment
    points = [[5 + (i % 2) * 90, 5 + i * 0.008] for i in range(MAX_OBSTACLES + 2)]
    path = _write(tmp_path, "zigzag.json", json.dumps({"size": [100, 100], "obstacles": [{"type": "polyline", "points": points}]}))
    err = _refusal(path)
    assert err.field == "obstacles[0].points" and "polyline" in str(err)


def test_exactly_max_obstacles_load(tmp_path):
    path = _write(tmp_path, "full.json", json.dumps({"size": [100, 100], "obstacles": _circles(MAX_OBSTACLES)}))
    assert len(World.load(path).obstacles) == MAX_OBSTACLES


# ------------------------------------------------------------------------------------- encoding


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_binary_file_is_refused_naming_the_file(tmp_path, suffix):
    path = _write(tmp_path, f"picture{suffix}", b"size: [1, 2]\n\x89PNG\r\n\x1a\n\x00\xff\xfe")
    err = _refusal(path)
    assert err.field == "<file>" and "not UTF-8" in str(err) and "0x89" in str(err) and "line 2" in str(err)
    assert not isinstance(err, UnicodeError)


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_utf8_byte_order_mark_is_accepted(tmp_path, suffix):
    body = MINIMAL if suffix == ".yaml" else json.dumps(yaml.safe_load(MINIMAL))
    assert World.load(_write(tmp_path, f"bom{suffix}", b"\xef\xbb\xbf" + body.encode())).width == 100.0


def test_empty_and_deeply_nested_files(tmp_path):
    assert "empty" in str(_refusal(_write(tmp_path, "empty.yaml", "")))
    for name, text in (("deep.yaml", "size: " + "[" * 5000 + "]" * 5000), ("deep.json", '{"size": ' + "[" * 5000 + "]" * 5000 + "}")):
        err = _refusal(_write(tmp_path, name, text))
        assert err.field == "<file>" and "cannot parse" in str(err)


# ------------------------------------------------------------------------------------- duplicate keys


@pytest.mark.parametrize(
    "text, key, line, first",
    [
        ("size: [270, 350]\nwalls: true\nsize: [100, 100]\n", "size", 3, 1),
        (MINIMAL + "obstacles:\n  - type: circle\n    center: [50, 50]\n    radius: 5\n    radius: 50\n", "radius", 10, 9),
        (MINIMAL + "obstacles:\n  - {type: circle, center: [50, 50], radius: 5, radius: 50}\n", "radius", 7, 7),
        ("size: [100, 100]\nstarts:\n  s: {x: 20, y: 20}\n  s: {x: 30, y: 30}\n", "s", 4, 3),
    ],
)
def test_duplicate_yaml_keys_are_refused_naming_key_and_line(tmp_path, text, key, line, first):
    err = _refusal(_write(tmp_path, "dup.yaml", text))
    assert err.field == f"line {line}"
    assert f"duplicate key {key!r}" in str(err) and f"first at line {first}" in str(err)


def test_duplicate_json_keys_are_refused_naming_key_and_line(tmp_path):
    text = '{\n  "size": [100, 100],\n  "goals": {"g": {"x": 80, "y": 80}},\n  "size": [50, 50]\n}\n'
    err = _refusal(_write(tmp_path, "dup.json", text))
    assert err.field == "line 4" and "duplicate key 'size'" in str(err) and "first at line 2" in str(err)
    text = '{"size": [100, 100],\n "goals": {"g": {"x": 80,\n "x": 81, "y": 80}}}'
    err = _refusal(_write(tmp_path, "dup2.json", text))
    assert err.field == "line 3" and "duplicate key 'x'" in str(err) and "first at line 2" in str(err)


def test_yaml_merge_keys_may_still_be_overridden():
    # "<<: *a" copies a's keys; an explicit key overriding one of them is not a duplicate
    data = parse_world_text("size: [100, 100]\nstarts:\n  a: &a {x: 20, y: 20}\n  c: {<<: *a, y: 30}\n")
    assert data["starts"]["c"] == {"x": 20, "y": 30}
    assert World.from_dict(data).starts["c"] == (20.0, 30.0, 0.0)


def test_json_parser_still_reports_syntax_errors(tmp_path):
    for text in ('{"size": [100, 100],}', '{"size" [100, 100]}', '{"size": [100, 100] "walls": true}', '{"size": }', "{'size': 1}"):
        err = _refusal(_write(tmp_path, "bad.json", text))
        assert err.field == "<file>" and "cannot parse" in str(err)


# ------------------------------------------------------------------------------------- numbers


@pytest.mark.parametrize(
    "text, value",
    [("1e308", 1e308), ("1e-3", 1e-3), ("5e2", 500.0), ("1.0e3", 1000.0), ("1E2", 100.0), ("-2.5e+1", -25.0),
     ("+.5", 0.5), ("7.", 7.0), ("1_000.5", 1000.5)],
)
def test_yaml_numbers_in_exponent_form_are_floats(text, value):
    got = parse_world_text(f"size: [{text}, 350]\n")["size"][0]
    assert type(got) is float and got == value


def test_yaml_integers_are_yaml_1_2():
    assert parse_world_text("size: [010, 0x10, 1_000, -7]")["size"] == [10, 16, 1000, -7]  # 010 is ten, not octal eight
    assert parse_world_text("name: '5e2'")["name"] == "5e2"  # quoted, a string stays a string
    assert World.from_dict(parse_world_text("size: [5e2, 3.5e2]\nwalls: true")).width == 500.0


@pytest.mark.parametrize(
    "number, words",
    [(".inf", "inf"), ("-.inf", "inf"), (".nan", "nan"), ("1e400", "1e400"), ("-1e400", "inf"), ("9" * 400, "inf"), ("9" * 5000, "inf")],
)
@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_non_finite_numbers_are_refused_naming_the_field(tmp_path, number, words, suffix):
    if suffix == ".json":
        number = {".inf": "Infinity", "-.inf": "-Infinity", ".nan": "NaN"}.get(number, number)
        text = '{"size": [100, 100], "obstacles": [{"type": "circle", "center": [50, 50], "radius": %s}]}' % number
    else:
        text = "size: [100, 100]\nobstacles:\n  - {type: circle, center: [50, 50], radius: %s}\n" % number
    err = _refusal(_write(tmp_path, f"n{suffix}", text))
    assert err.field == "obstacles[0].radius" and "finite number" in str(err) and words in str(err)


# ------------------------------------------------------------------------------------- saving


def test_save_is_atomic_and_keeps_the_mode(tmp_path, monkeypatch):
    world = World.load("simple")
    path = tmp_path / "mine.yaml"
    path.write_text("old contents")
    path.chmod(0o640)
    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real_fsync(fd)))
    world.save(path)
    assert synced, "the new file was not fsync'ed"
    assert stat.S_IMODE(path.stat().st_mode) == 0o640
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine.yaml"]  # no temporary left behind
    assert World.load(path).obstacles == world.obstacles


def test_failed_save_leaves_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "mine.json"
    path.write_text("old contents")

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        World.load("maze").save(path)
    assert path.read_text() == "old contents"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine.json"]


def test_save_refuses_what_could_not_be_loaded_again(tmp_path):
    from rnql_envs.obstacles import Circle

    crowded = World("crowded", 100.0, 100.0, obstacles=tuple(Circle((5 + i % 90, 5 + (i // 90) % 90), 0.2) for i in range(MAX_OBSTACLES + 1)))
    with pytest.raises(WorldFileError, match="over the limit"):
        crowded.save(tmp_path / "crowded.yaml")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(FileNotFoundError, match="does not exist"):
        World.load("open").save(tmp_path / "no" / "such" / "dir.yaml")


def test_saved_yaml_quotes_strings_that_look_like_numbers(tmp_path):
    world = World("1e3", 100.0, 100.0, starts={"5e2": (20.0, 20.0, 0.0), "010": (30.0, 30.0, 0.0)}, goals={"1e-3": (80.0, 80.0)}, default_goal="1e-3")
    again = World.load(world.save(tmp_path / "numbers.yaml"))
    assert again.name == "1e3" and set(again.starts) == {"5e2", "010"} and again.default_goal == "1e-3"


def test_save_through_a_symlink_replaces_its_target(tmp_path):
    target = tmp_path / "real.yaml"
    target.write_text("old contents")
    link = tmp_path / "link.yaml"
    link.symlink_to(target)
    World.load("simple").save(link)
    assert link.is_symlink() and World.load(target).name == "simple"


# ------------------------------------------------------------------------------------- episode order


def _state(env):
    """Everything a step or a reset may change."""
    return (env.pose, env.steps, env.goal, list(env._fractions), env._potential, env._distance, len(env.trajectory),
            env._reset_needed, None if env._np_random is None else env._np_random.bit_generator.state)


def _same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))


@pytest.mark.parametrize("cls", [AvoidanceEnv, GoalSeekingEnv, NavigationEnv])
def test_step_before_reset_raises_reset_needed(cls):
    env = cls("open", goal=(190, 290)) if cls is not AvoidanceEnv else cls("open")
    before = _state(env)
    with pytest.raises(gym.error.ResetNeeded, match=r"cannot call env.step\(\) before calling env.reset\(\)"):
        env.step(2)
    _same(_state(env), before)
    env.reset(seed=0)
    env.step(2)


@pytest.mark.parametrize("cls", [AvoidanceEnv, GoalSeekingEnv, NavigationEnv])
def test_step_after_termination_raises_and_leaves_the_state(cls):
    env = cls("open", start=(264.0, 100.0, 0.0), goal=(190.0, 290.0))  # the front edge is 2 units from the wall at x = 270
    env.reset(seed=0)
    _, _, terminated, truncated, info = env.step(2)
    assert terminated and not truncated and info["collision"]
    before = _state(env)
    assert env.pose[0] == pytest.approx(266.0)
    for _ in range(3):
        with pytest.raises(gym.error.ResetNeeded, match=r"after the episode terminated \(a collision at step 1\).*env.reset\(\)"):
            env.step(2)
    _same(_state(env), before)  # still x = 266, not 268, 270, 272
    env.reset(seed=0)
    assert env.step(2)[2]


def test_step_after_reaching_the_goal_raises():
    env = NavigationEnv("open", start=(100.0, 100.0, 0.0), goal=(110.0, 100.0))
    env.reset(seed=0)
    assert [env.step(2)[2] for _ in range(3)] == [False, False, True]
    with pytest.raises(gym.error.ResetNeeded, match="the goal reached at step 3"):
        env.step(2)


def test_step_after_the_envs_own_truncation_raises():
    env = AvoidanceEnv("open", start="test_3", max_episode_steps=3)
    env.reset(seed=0)
    assert [env.step(1)[3] for _ in range(3)] == [False, False, True]
    before = _state(env)
    with pytest.raises(gym.error.ResetNeeded, match=r"truncated \(max_episode_steps=3"):
        env.step(1)
    _same(_state(env), before)
    env.reset()
    assert env.step(1)[3] is False


def test_registered_envs_keep_gymnasiums_order_rules():
    env = gym.make("RNQL/Avoidance-v0", world="open", start=(264.0, 100.0, 0.0))
    with pytest.raises(gym.error.ResetNeeded):  # gymnasium's OrderEnforcing
        env.step(2)
    env.reset(seed=0)
    assert env.step(2)[2]
    with pytest.raises(gym.error.ResetNeeded, match="after the episode terminated"):
        env.step(2)
    env.reset()
    assert env.step(2)[2]


def test_a_reset_that_raises_changes_nothing():
    env = NavigationEnv("complex")
    env.reset(seed=3)
    env.step(2)
    before = _state(env)
    for options in ({"speed": 3}, {"start": (1.0, 1.0, 0.0)}, {"goal": (-5.0, 10.0)}, {"goal": "nowhere"}, ["start"]):
        with pytest.raises((ValueError, KeyError)):
            env.reset(seed=99, options=options)
        _same(_state(env), before)
    # a world too small for a random start: the seed is not spent either
    tiny = AvoidanceEnv(World("tiny", 30.0, 30.0, walls=False), start=(15.0, 15.0, 0.0))
    tiny.reset(seed=1)
    before = _state(tiny)
    with pytest.raises(RuntimeError, match="too small"):
        tiny.reset(seed=2, options={"start": "random"})
    _same(_state(tiny), before)


@pytest.mark.parametrize("autoreset_mode", ["NextStep", "SameStep"])
def test_gymnasium_vector_autoreset_never_steps_a_finished_env(autoreset_mode):
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    def make():
        return AvoidanceEnv("open", start=(262.0, 100.0, 0.0))  # collides at step 2

    envs = SyncVectorEnv([make, make], autoreset_mode=AutoresetMode(autoreset_mode))
    envs.reset(seed=0)
    done = 0
    for _ in range(12):
        _, _, terminated, truncated, _ = envs.step(np.array([2, 2]))
        done += int(np.sum(terminated | truncated))
    assert done >= 8
    envs.close()


def test_torchrl_resets_after_done():
    torch = pytest.importorskip("torch")
    pytest.importorskip("torchrl")
    from torchrl.collectors import Collector
    from torchrl.envs import GymEnv, GymWrapper

    def straight_on(td):  # action 2, straight ahead: from x = 262 every episode ends at step 2
        return td.set("action", torch.tensor(2))

    for env in (GymEnv("RNQL/Avoidance-v0", world="open", start=(262.0, 100.0, 0.0), categorical_action_encoding=True),
                GymWrapper(AvoidanceEnv("open", start=(262.0, 100.0, 0.0)), categorical_action_encoding=True)):
        td = env.rollout(20, straight_on, break_when_any_done=False)
        assert td["next", "done"].sum() == 10  # ten episodes, each reset before its next step
        collector = Collector(env, straight_on, frames_per_batch=20, total_frames=60)
        assert sum(int(b["next", "done"].sum()) for b in collector) == 30
        collector.shutdown()


# ------------------------------------------------------------------------------------- actions


@pytest.mark.parametrize(
    "action",
    [5, -1, 10**30, 1.5, 2.0, float("nan"), np.nan, "2", "left", None, True, np.bool_(True), [0, 1], [[2]] * 2,
     np.array([2.0]), np.array([2, 3]), [1, [2]], 2 + 0j, {"a": 2}],
)
def test_invalid_discrete_actions_raise_naming_the_action(action):
    env = AvoidanceEnv("open", start="train")
    env.reset(seed=0)
    before = _state(env)
    with pytest.raises(InvalidActionError, match=r"invalid action .* Discrete\(5\)") as info:
        env.step(action)
    assert isinstance(info.value, ValueError) and isinstance(info.value, gym.error.InvalidAction)
    assert repr(action)[:20] in str(info.value)
    _same(_state(env), before)


@pytest.mark.parametrize(
    "action",
    [[1.0], [0.1, 0.2, 0.3], [[0.5, 0.5]], [np.nan, 0.0], [0.0, np.inf], [-np.inf, 0.0], ["0.5", "0.5"], [True, False],
     [1j, 0.0], [None, 0.5], None, "fast", 0.5, [0.5, [0.5]]],
)
def test_invalid_continuous_actions_raise_naming_the_action(action):
    env = AvoidanceEnv("open", start="train", continuous=True)
    env.reset(seed=0)
    before = _state(env)
    with pytest.raises(InvalidActionError, match=r"invalid action .*Box\(-1.0, 1.0, \(2,\), float32\)"):
        env.step(action)
    _same(_state(env), before)


def test_continuous_actions_outside_the_box_are_clipped_as_documented():
    clipped, edge = (AvoidanceEnv("open", start="train", continuous=True) for _ in range(2))
    clipped.reset(seed=0), edge.reset(seed=0)
    np.testing.assert_allclose(clipped.step([5.0, -3.0])[4]["pose"], edge.step(np.array([1.0, -1.0], dtype=np.float32))[4]["pose"])
    for action in (np.array([1, 0]), np.array([0.5, 0.5], dtype=np.float16), (0.2, 0.3)):
        clipped.step(action)

