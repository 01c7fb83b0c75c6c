"""The page of ``rnql-bench worlds``: the table (controller x level) and the gallery, from the records only.

Rendering the same records gives the same bytes (no dates; the commits come from the records).
"""
from __future__ import annotations

import pathlib

import numpy as np

from torchrl_rnql.bench.reactive import DEFAULTS
from torchrl_rnql.bench.world_bench import SHIPPED as SHIPPED_MODULES
from torchrl_rnql.bench.world_runs import ENDINGS, summarise

__all__ = ["table", "write_page"]

_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive",
            "tab:cyan", "tab:gray")
_MARK = {"reached": "*", "collision": "x", "stall": "o", "timeout": "s", "no_module": "."}


def _units(records) -> dict:
    return {(u["algo"], u["seed"]): u for u in records if u.get("kind") == "unit"}


def _runs(records) -> list:
    from torchrl_rnql.bench.world_bench import current_runs

    return current_runs(records)


def _fmt(x, spec=".1f", none="-"):
    return none if x is None else format(x, spec)


def table(records) -> str:
    """Markdown: one row per (controller, level) and per controller over all levels."""
    runs, walls = _runs(records), _alone_walls(records)
    rows = summarise(runs)
    every = summarise([dict(r, level="all") for r in runs])
    lines = ["| controller | level | seeds | runs | reached % | SPL | collision % | stall % | timeout % | "
             "median min clearance | median steps | avoidance steps % | training wall alone per seed, s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    algos = sorted({a for a, _ in rows}, key=str)
    for algo in algos:
        wall = _fmt(walls.get(algo), ".1f")
        for level in ("sparse", "dense", "maze", "all"):
            row = (every if level == "all" else rows).get((algo, level))
            if row is None:
                continue
            lines.append(f"| {algo} | {level} | {row['seeds']} | {row['runs']} | {row['reached']:.1f} | {row['spl']:.3f} "
                         f"| {row['collision']:.1f} | {row['stall']:.1f} | {row['timeout']:.1f} "
                         f"| {_fmt(row['min_clearance'])} | {row['steps']:.0f} | {100 * row['avoidance_share']:.0f} "
                         f"| {wall if level == 'all' else ''} |")
    missing = sum(r["ending"] == "no_module" for r in runs)
    if missing:
        lines.append(f"\n{missing} runs had no module to drive (their training failed) and count as failures.")
    return "\n".join(lines)


TARGETS = dict(algo="rnql-robust", reached=97.0, spl=0.8, collision=1.0, wall_ratio=1 / 3)
"""docs/unknown_worlds.md's targets for the preset on the reported worlds (all levels together)."""
REACTIVE = tuple(DEFAULTS)
SHIPPED = tuple(SHIPPED_MODULES)


def _alone_walls(records) -> dict:
    """``{algo: median training wall per seed}`` of the units whose modules were trained alone (``--alone``)."""
    units = [u for u in _units(records).values() if u["config"].get("train_wall_s") is not None
             and u["config"].get("alone")]
    out = {}
    for algo in {u["algo"] for u in units}:
        walls = [u["config"]["train_wall_s"] for u in units if u["algo"] == algo]
        out[algo] = float(np.median(walls))
    return out


def targets(records) -> str:
    """The targets' verdicts, each with the measured value and the gap (from the records only). Where the
    learned navigators ran at their tuned safe distances (``<algo>:tuned``), those rows are compared: every
    controller then had the same tuning budget."""
    runs = _runs(records)
    every = summarise([dict(r, level="all") for r in runs])
    tuned = any(str(a).endswith(":tuned") for a, _ in every)
    algo = TARGETS["algo"] + (":tuned" if tuned else "")
    ours = every.get((algo, "all"))
    if ours is None:
        return f"No runs of {algo}: no verdict on the targets."
    learned = [a for (a, _) in every if a != algo and a not in REACTIVE and a not in SHIPPED
               and str(a).endswith(":tuned") == tuned]
    peers = [a for a in learned + list(SHIPPED) + list(REACTIVE) if (a, "all") in every]
    walls = {a: w for a, w in _alone_walls(records).items() if a == algo or a in learned}
    lines = []

    def verdict(ok, text):
        lines.append(f"- {'met' if ok else '**missed**'}: {text}")

    verdict(ours["reached"] >= TARGETS["reached"], f"reached {ours['reached']:.1f}% of goals (target >= "
            f"{TARGETS['reached']:g}%; gap {max(TARGETS['reached'] - ours['reached'], 0):.1f} points)")
    verdict(ours["spl"] >= TARGETS["spl"], f"SPL {ours['spl']:.3f} (target >= {TARGETS['spl']:g})")
    verdict(ours["collision"] <= TARGETS["collision"], f"collisions {ours['collision']:.1f}% (target <= "
            f"{TARGETS['collision']:g}%)")
    for peer in peers:
        row = every[(peer, "all")]
        ahead = (ours["reached"], ours["spl"]) > (row["reached"], row["spl"])  # a tie is not ahead
        verdict(ahead, f"ahead of {peer}: reached {ours['reached']:.2f}% against {row['reached']:.2f}%, SPL "
                f"{ours['spl']:.4f} against {row['spl']:.4f}")
    rivals = {a: w for a, w in walls.items() if a != algo}
    if algo in walls and rivals:
        best = min(rivals, key=lambda a: (-every[(a, "all")]["reached"], rivals[a]))
        ratio = walls[algo] / rivals[best] if rivals[best] > 0 else float("inf")
        verdict(ratio <= TARGETS["wall_ratio"], f"training wall {walls[algo]:.1f} s per seed against the best learned "
                f"peer's ({best}) {rivals[best]:.1f} s: {ratio:.2f}x (target <= {TARGETS['wall_ratio']:.2f}x)")
    return "\n".join(lines)


def _gallery(records, folder: pathlib.Path, per_level: int = 4) -> list:
    """One figure per level: the worlds most controllers failed, each controller's trajectory (its first seed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import rnql_envs
    from rnql_envs.planner import shortest_path
    from torchrl_rnql.bench.worlds import generate
    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

    runs, trajs = records["runs"], records["trajectories"]
    first_seed = {}
    for r in runs:
        first_seed.setdefault(r["algo"], r["seed"])
    algos = sorted(first_seed, key=str)
    if any(str(a).endswith(":tuned") for a in algos):  # the compared set: the tuned learned rows, shipped, reactive
        algos = [a for a in algos if str(a).endswith(":tuned") or a in SHIPPED or a in REACTIVE]
    colour = {a: _COLOURS[i % len(_COLOURS)] for i, a in enumerate(algos)}
    paths = []
    for level in ("sparse", "dense", "maze"):
        mine = [r for r in runs if r["level"] == level and r["algo"] in algos and r["seed"] == first_seed[r["algo"]]]
        if not mine:
            continue
        fails: dict = {}
        for r in mine:
            fails.setdefault((r["world"], r["start"]), 0)
            fails[(r["world"], r["start"])] += r["ending"] != "reached"
        chosen = sorted(fails, key=lambda k: (-fails[k], k))[:per_level]
        fig, axes = plt.subplots(1, len(chosen), figsize=(3.4 * len(chosen), 4.6), squeeze=False)
        for ax, (name, start) in zip(axes[0], chosen):
            seed = int(name.rsplit("-", 1)[1])
            bw = generate(level, seed)
            world = bw.world
            goal = world.goal(None)
            plan = shortest_path(world, world.start(start)[:2], goal)
            rnql_envs.plot_trajectory(world, None, start=world.start(start), goal=goal, ax=ax,
                                      title=f"{name} {start}: {fails[(name, start)]}/{len(algos)} failed")
            if plan is not None:
                ax.plot(*plan.points.T, color="black", ls="--", lw=1.0, label="planner")
            for algo in algos:
                t = trajs.get((algo, first_seed[algo], name, start))
                if not t or not t["xy"]:
                    continue
                xy = np.asarray(t["xy"])
                ax.plot(*xy.T, color=colour[algo], lw=1.2, label=algo)
                ax.plot(*xy[-1], marker=_MARK.get(t["ending"], "."), color=colour[algo], ms=9, mfc="none", mew=1.8)
        axes[0][0].legend(loc="upper left", fontsize=6, framealpha=0.8)
        fig.tight_layout()
        path = folder / f"gallery_{level}.png"
        atomic_write_bytes(path, lambda f, fig=fig: fig.savefig(f, dpi=80, format="png", metadata={"Software": None}))
        plt.close(fig)
        paths.append(path)
    return paths


def write_page(records_path, page) -> pathlib.Path:
    """The page ``page`` (and its figures in ``<page folder>/figures/unknown_worlds/``) from the records."""
    from rnql_envs import atomic_write
    from torchrl_rnql.bench.world_bench import read_trajectories, trajectories_path
    from torchrl_rnql.experiments.jsonlines import read_records

    records = read_records(records_path)
    runs = _runs(records)
    if not runs:
        raise ValueError(f"{records_path}: no runs")
    trajs = {(t["algo"], t["seed"], t["world"], t["start"]): t for t in read_trajectories(trajectories_path(records_path))}
    page = pathlib.Path(page)
    folder = page.parent / "figures" / "unknown_worlds"
    folder.mkdir(parents=True, exist_ok=True)
    figs = _gallery(dict(runs=runs, trajectories=trajs), folder)
    units = _units(records)
    commits = sorted({u["meta"].get("commit", "?") for u in units.values()})
    sets = sorted({(u["set"], u["set_hash"], u.get("limit")) for u in units.values()}, key=str)
    text = ["# Unknown worlds: the generated benchmark", "",
            "Generated by `rnql-bench worlds --records " + str(records_path) + " --page " + str(page) + "` from the "
            "records alone; [unknown_worlds.md](unknown_worlds.md) gives the protocol.", "",
            "Sets: " + "; ".join(f"`{s}` (hash `{h[:16]}`" + (f", first {lim} worlds per level" if lim else "") + ")"
                                 for s, h, lim in sets) + ". Commits of the runs: "
            + ", ".join(f"`{c}`" for c in commits) + ".", "",
            "Endings: " + ", ".join(ENDINGS) + ". SPL: success weighted by the planner's shortest path "
            "(Anderson et al. 2018). The planner knows the map: its SPL is 1 and its success 100% by construction.", "",
            table(records), "", "## Targets", "",
            "The preset's targets on the reported worlds (all levels), [unknown_worlds.md](unknown_worlds.md), "
            "\"Targets\" (with the learned navigators at their tuned safe distances where they ran so):", "",
            targets(records), "", "## Gallery", "",
            "Per level, the pairs that most controllers failed (the compared controllers, the first training seed of "
            "each); dashed: the "
            "planner's path; marks at a trajectory's end: * reached, x collision, o stall, square timeout.", ""]
    text += [f"![{p.stem}](figures/unknown_worlds/{p.name})" for p in figs]
    atomic_write(page, ("\n".join(text) + "\n").encode())
    return page
