"""The generated benchmark of unknown worlds: three difficulty levels, tuning and reported sets, a manifest.

docs/unknown_worlds.md states the design. In short:

* **Levels.** ``sparse``: 4-8 convex obstacles at least 35-50 units apart; ``dense``: 14-20 obstacles
  with gaps of 14-24 units (the robot is 8 x 6, its circumradius 5: a 14-unit gap leaves it 2 units a
  side); ``maze``: a perfect maze of 4-6 x 3-5 cells. Each world's parameters are drawn from its own
  seed, then the project's generators (:func:`rnql_envs.generators.random_obstacles`,
  :func:`~rnql_envs.generators.random_maze`) build it.
* **Pairs.** A world keeps up to :data:`PAIRS_PER_WORLD` of its ``start_k -> goal`` pairs whose goal
  is at least :data:`MIN_PAIR_DISTANCE` away and which the grid planner on the inflated map
  (:func:`rnql_envs.planner.shortest_path`) proves reachable, with that shortest length; a world with
  none is skipped, seed by seed, so a set is "the first n accepted seeds from its first seed".
* **Sets.** ``tuning``: seeds from 0 (:data:`SETS`); ``reported``: seeds from 1000, never used to tune
  or design anything. A set is regenerated from its seeds and checked against the committed manifest
  (``torchrl_rnql/bench/world_sets.jsonl``: every world's file hash and pairs) and the set's hash.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import pathlib
from typing import Iterator

import numpy as np

LEVELS = ("sparse", "dense", "maze")
SETS = {"tuning": dict(first_seed=0, per_level=30), "reported": dict(first_seed=1000, per_level=100)}
"""Each set: the first seed tried per level and the number of accepted worlds per level."""
PAIRS_PER_WORLD = 2
MIN_PAIR_DISTANCE = 80.0
"""map units between a pair's start and goal (straight line), so no pair is a few steps"""
MANIFEST = pathlib.Path(__file__).with_name("world_sets.jsonl")
_LEVEL_ID = {level: i for i, level in enumerate(LEVELS)}
_MAX_TRIES = 50
"""seeds tried past the last accepted one before a set is declared impossible"""


@dataclasses.dataclass(frozen=True)
class Pair:
    start: str
    goal: str
    shortest: float
    """the planner's shortest path length from the start to the goal's centre, map units"""


@dataclasses.dataclass(frozen=True)
class BenchWorld:
    """One generated world of the benchmark: its level, seed, the world, its planner-proven pairs."""

    level: str
    seed: int
    world: object  # rnql_envs.World
    pairs: tuple
    params: dict

    @property
    def name(self) -> str:
        return world_name(self.level, self.seed)

    @functools.cached_property
    def clearance(self):
        """The planner's clearance grid of the world (``rnql_envs.planner.clearance_grid``), computed once
        (every controller's runs in this world read it)."""
        from rnql_envs.planner import clearance_grid

        return clearance_grid(self.world)

    def file_text(self) -> str:
        """The world file's text, byte for byte what :meth:`rnql_envs.World.save` writes to a ``.json``
        path; the manifest holds its hash."""
        return json.dumps(self.world.to_dict(), indent=2, allow_nan=False) + "\n"

    def sha256(self) -> str:
        return hashlib.sha256(self.file_text().encode()).hexdigest()

    def manifest_line(self) -> dict:
        return dict(name=self.name, level=self.level, seed=self.seed, sha256=self.sha256(), params=self.params,
                    pairs=[dict(start=p.start, goal=p.goal, shortest=round(p.shortest, 3)) for p in self.pairs])


def world_name(level: str, seed: int) -> str:
    return f"{level}-{seed}"


def _check_level(level: str) -> None:
    if level not in LEVELS:
        raise ValueError(f"unknown level {level!r}: expected one of {', '.join(LEVELS)}")


def level_params(level: str, seed: int) -> dict:
    """The generator and its options for ``(level, seed)``, drawn from the seed (docs/benchmarks.md)."""
    _check_level(level)
    if not (isinstance(seed, int) and 0 <= seed < 2**32):
        raise ValueError(f"seed must be an int in [0, 2**32), got {seed!r}")
    rng = np.random.default_rng([_LEVEL_ID[level], seed])
    gen_seed = int(rng.integers(2**31))
    if level == "sparse":
        return dict(generator="random_obstacles", seed=gen_seed, num_obstacles=int(rng.integers(4, 9)),
                    min_gap=round(float(rng.uniform(35.0, 50.0)), 2), size_range=[15.0, 45.0])
    if level == "dense":
        return dict(generator="random_obstacles", seed=gen_seed, num_obstacles=int(rng.integers(14, 21)),
                    min_gap=round(float(rng.uniform(14.0, 24.0)), 2), size_range=[10.0, 40.0])
    return dict(generator="random_maze", seed=gen_seed, rows=int(rng.integers(4, 7)), cols=int(rng.integers(3, 6)))


def generate(level: str, seed: int) -> BenchWorld | None:
    """The benchmark world ``(level, seed)``, or None when none of its pairs is reachable and far enough."""
    from rnql_envs import generators
    from rnql_envs.planner import clearance_grid, shortest_path

    params = level_params(level, seed)
    opts = {k: (tuple(v) if isinstance(v, list) else v) for k, v in params.items() if k not in ("generator", "seed")}
    world = getattr(generators, params["generator"])(params["seed"], **opts)
    world = dataclasses.replace(world, name=world_name(level, seed),
                                source=f"<rnql-bench world {world_name(level, seed)}>",
                                description=f"torchrl_rnql.bench.worlds.generate({level!r}, {seed})")
    grid = clearance_grid(world)
    pairs = []
    goal = world.goal(None)
    for start in sorted(world.starts):
        if len(pairs) >= PAIRS_PER_WORLD:
            break
        xy = world.start(start)[:2]
        if math.dist(xy, goal) < MIN_PAIR_DISTANCE:
            continue
        path = shortest_path(world, xy, goal, grid=grid)
        if path is not None:
            pairs.append(Pair(start=start, goal=world.default_goal, shortest=path.length))
    if not pairs:
        return None
    bw = BenchWorld(level, seed, world, tuple(pairs), params)
    bw.__dict__["clearance"] = grid  # the grid its pairs were planned on: BenchWorld.clearance, computed once
    return bw


def world_set(split: str, levels=LEVELS, limit: int | None = None) -> Iterator[BenchWorld]:
    """The worlds of set ``split`` (:data:`SETS`), level by level; ``limit``: the first worlds per level."""
    if split not in SETS:
        raise ValueError(f"unknown set {split!r}: expected one of {', '.join(SETS)}")
    spec = SETS[split]
    n = spec["per_level"] if limit is None else min(int(limit), spec["per_level"])
    for level in levels:
        _check_level(level)
        seed, found, misses = spec["first_seed"], 0, 0
        while found < n:
            bw = generate(level, seed)
            seed += 1
            if bw is None:
                misses += 1
                if misses > _MAX_TRIES:
                    raise RuntimeError(f"{level}: {misses} seeds in a row gave no reachable pair")
                continue
            misses = 0
            found += 1
            yield bw


def set_hash(lines) -> str:
    """The hash of a set: SHA-256 over its manifest lines (canonical JSON), in order."""
    h = hashlib.sha256()
    for line in lines:
        h.update((json.dumps(line, sort_keys=True) + "\n").encode())
    return h.hexdigest()


def read_manifest(path=MANIFEST) -> dict:
    """``{split: [manifest lines]}`` from the manifest (JSON Lines with a ``set`` field)."""
    out: dict = {}
    with open(path, encoding="utf-8") as fh:
        for k, text in enumerate(fh, 1):
            try:
                line = json.loads(text)
                out.setdefault(line.pop("set"), []).append(line)
            except (ValueError, KeyError, AttributeError) as err:
                raise ValueError(f"{path}:{k}: not a manifest line ({err})") from None
    return out


def check_set(split: str, levels=LEVELS, limit: int | None = None, manifest=MANIFEST) -> tuple[str, list]:
    """Regenerate set ``split`` (its first ``limit`` worlds per level) and compare it with the manifest;
    ValueError naming the first world that differs. Returns the hash of what was checked and the worlds."""
    committed = read_manifest(manifest).get(split)
    if committed is None:
        raise ValueError(f"{manifest}: no set {split!r}")
    by_level: dict = {}
    for line in committed:
        by_level.setdefault(line["level"], []).append(line)
    checked, worlds = [], []
    for bw in world_set(split, levels, limit):
        line = json.loads(json.dumps(bw.manifest_line()))
        pos = sum(1 for c in checked if c["level"] == bw.level)
        want = by_level.get(bw.level, [])[pos] if pos < len(by_level.get(bw.level, [])) else None
        if line != want:
            raise ValueError(f"set {split!r}: world {bw.name} regenerates as {line} but the manifest has {want}")
        checked.append(line)
        worlds.append(bw)
    return set_hash(checked), worlds


def write_manifest(path=MANIFEST, splits=tuple(SETS)) -> dict:
    """Generate every set and write the manifest atomically; ``{split: hash}``."""
    from rnql_envs import atomic_write

    lines, hashes = [], {}
    for split in splits:
        got = [bw.manifest_line() for bw in world_set(split)]
        hashes[split] = set_hash(got)
        lines += [dict(set=split, **line) for line in got]
    atomic_write(path, "".join(json.dumps(line, sort_keys=True) + "\n" for line in lines).encode())
    return hashes


def save_worlds(worlds, folder) -> list[pathlib.Path]:
    """Write each world's file (``<folder>/<name>.json``, the world-file code's JSON) for ``rnql-navigate --world``."""
    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return [bw.world.save(folder / f"{bw.name}.json") for bw in worlds]
