"""The paper's whole evaluation (spec §8), 20 trials per algorithm, written to docs/results.md.

Tables 2-5 and the combined navigation of Yang, Shi & Rong (2016), for:

* ``rnql``     - RNQL as the paper states it: OS-ELM with one covariance P (LSQI start);
* ``rnql-pa``  - RNQL with one P per action (spec §3 option; our working variant);
* ``rnql-pa-original`` - the same with the original OS-ELM start (Table 3's ablation);
* ``bpql``     - the backpropagation baseline.

Each trial trains an avoidance module and a goal-seeking module through TorchRL
(``scripts/train_behaviour.py``), then tests the frozen greedy policies on the lean numpy path.
Trials run in parallel worker processes, one per core.

    python scripts/reproduce.py                # the full run (writes docs/results.md, docs/figures/)
    python scripts/reproduce.py --quick        # a couple of minutes, writes to outputs/reproduce_quick/
"""
from __future__ import annotations

import argparse
import concurrent.futures as futures
import dataclasses
import json
import math
import multiprocessing as mp
import os
import pathlib
import platform
import subprocess
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))

from navigate import navigate_lean  # noqa: E402
from train_behaviour import load_module, make_check_env, make_config, train  # noqa: E402
from train_avoidance import AVOIDANCE  # noqa: E402
from train_goal_seeking import GOAL_SEEKING  # noqa: E402

# --------------------------------------------------------------------------------------- protocol
ALGORITHMS = {
    # name: (TrainConfig overrides, label)
    "rnql": (dict(algo="rnql", init="lsqi", covariance="shared"), "RNQL (shared P, as in the paper)"),
    "rnql-pa": (dict(algo="rnql", init="lsqi", covariance="per_action"), "RNQL (per-action P)"),
    "rnql-pa-original": (dict(algo="rnql", init="original", covariance="per_action"),
                         "RNQL (per-action P, original OS-ELM start)"),
    "bpql": (dict(algo="bpql"), "BPQL"),
}
AVOIDANCE_ALGOS = ["rnql", "rnql-pa", "rnql-pa-original", "bpql"]
GOAL_ALGOS = ["rnql", "rnql-pa", "bpql"]
NAV_ALGOS = ["rnql-pa", "bpql", "rnql"]
AVOIDANCE_TEST_WORLDS = ["simple", "complex", "maze"]
GOAL_TEST_STARTS = ["test_1", "test_2", "test_3", "test_4"]
NAV_CASES = [("simple", None), ("complex", None), ("maze", "near"), ("maze", "far")]
NAV_STARTS = ["nav_1", "nav_2", "nav_3", "nav_4"]


@dataclasses.dataclass
class Protocol:
    trials: int = 20
    avoidance_steps: int = 15_000      # training cap (learning steps)
    goal_steps: int = 5_000
    success_steps: int = 50_000        # the paper's 50,000 s of collision-free motion
    goal_check_steps: int = 1_000      # a goal-seeking greedy run's cap
    nav_steps: int = 2_000
    check_every: int = 250
    num_hidden: int = 50


QUICK = Protocol(trials=2, avoidance_steps=1_500, goal_steps=1_000, success_steps=2_000, goal_check_steps=500,
                 nav_steps=500)


# ------------------------------------------------------------------------------------------ trials
def run_trial(kind: str, algo: str, seed: int, proto: Protocol, ckpt_dir: str) -> dict:
    """One trial in a worker process: train one module, then test it greedily. Returns plain data."""
    import torch

    torch.set_num_threads(1)
    overrides, _ = ALGORITHMS[algo]
    task = AVOIDANCE if kind == "avoidance" else GOAL_SEEKING
    cfg = make_config(
        **overrides, seed=seed, num_hidden=proto.num_hidden, check_every=proto.check_every, logdir="",
        progress=False, checkpoint=str(pathlib.Path(ckpt_dir) / f"{kind}_{algo}_seed{seed}.pt"),
        max_train_steps=proto.avoidance_steps if kind == "avoidance" else proto.goal_steps,
        success_steps=proto.success_steps if kind == "avoidance" else proto.goal_check_steps,
    )
    base = dict(kind=kind, algo=algo, seed=seed)
    try:
        result = train(cfg, task)
    except ValueError as err:
        # Two ways the original OS-ELM start fails, both reported as such: an initial chunk of
        # deficient rank has no (H0^T H0)^-1 (LSQI needs none), and an ill-conditioned one gives a P0
        # so large that a later rank-1 update would leave P indefinite (the math core refuses it).
        message = str(err)
        if "singular" in message:
            failure = "init"
        elif "numerically unsafe" in message:
            failure = "numerical"
        else:
            raise
        return dict(base, converged=False, init_failed=failure == "init", failure=failure, error=message,
                    train_steps=0, train_time_s=math.nan, check_time_s=0.0, collisions=0, lsqi_lambda=math.nan,
                    checkpoint="", tests={})
    from torchrl_rnql.evaluation import GreedyQPolicy

    policy = GreedyQPolicy(result.net)
    tests = {}
    if kind == "avoidance":
        for world in AVOIDANCE_TEST_WORLDS:
            for start in NAV_STARTS:
                r = task.greedy(make_check_env(task, world, start=start), policy, proto.success_steps)
                tests[f"{world}/{start}"] = dict(steps=r.steps, collision=bool(r.info["collision"]))
    else:
        for start in ["train", *GOAL_TEST_STARTS]:
            r = task.greedy(make_check_env(task, "open", start=start), policy, proto.goal_check_steps)
            tests[start] = dict(steps=r.steps, reached=task.succeeded(r, cfg))
    return dict(base, init_failed=False, failure="", converged=result.converged, train_steps=result.train_steps,
                train_time_s=result.train_time_s, check_time_s=result.check_time_s, collisions=result.collisions,
                lsqi_lambda=result.lsqi_lambda, checkpoint=result.checkpoint, tests=tests)


def run_all_trials(proto: Protocol, ckpt_dir: pathlib.Path, workers: int, log) -> list[dict]:
    jobs = [("avoidance", a, s) for a in AVOIDANCE_ALGOS for s in range(proto.trials)]
    jobs += [("goal_seeking", a, s) for a in GOAL_ALGOS for s in range(proto.trials)]
    results = []
    from tqdm.auto import tqdm

    ctx = mp.get_context("spawn")
    with futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        pending = {pool.submit(run_trial, k, a, s, proto, str(ckpt_dir)): (k, a, s) for k, a, s in jobs}
        with tqdm(total=len(pending), desc="trials") as bar:
            for done in futures.as_completed(pending):
                res = done.result()
                results.append(res)
                log.write(json.dumps(res) + "\n")
                log.flush()
                bar.update(1)
    key = lambda r: (r["kind"], r["algo"], r["seed"])  # noqa: E731
    return sorted(results, key=key)


# ------------------------------------------------------------------------------- combined navigation
def navigate_all(results: list[dict], proto: Protocol) -> list[dict]:
    """Trial i's avoidance and goal-seeking modules, switched by eq. 9, from every start (numpy path)."""
    by = {(r["kind"], r["algo"], r["seed"]): r for r in results}
    rows = []
    for algo in NAV_ALGOS:
        for seed in range(proto.trials):
            avoid, _ = load_module(by[("avoidance", algo, seed)]["checkpoint"])
            goal, _ = load_module(by[("goal_seeking", algo, seed)]["checkpoint"])
            for world, goal_name in NAV_CASES:
                for start in NAV_STARTS:
                    r, reached = navigate_lean(avoid, goal, world, goal_name, start, max_steps=proto.nav_steps)
                    rows.append(dict(algo=algo, seed=seed, world=world, goal=goal_name or "goal", start=start,
                                     reached=reached, collision=bool(r.info["collision"]), steps=r.steps))
    return rows


# ----------------------------------------------------------------------------------------- tables
def _summary(values):
    from torchrl_rnql.evaluation import summarize_trials

    return summarize_trials(values)


def _fmt(x, digits=0):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return f"{x:,.{digits}f}"


def training_table(results: list[dict], kind: str, algos: list[str]) -> str:
    """Training steps and time: mean, STD, and the trial closest to the mean (paper Tables 2-4).

    The means are over the converged trials, as the paper's are; the last column counts every trial,
    a non-converged one at the steps it ran (the cap), so that an algorithm which converges rarely
    cannot look fast by its few quick successes.
    """
    lines = ["| algorithm | converged | training steps: mean ± STD | closest trial (seed: steps) "
             "| training time (s): mean ± STD | closest trial (seed: s) | steps, every trial (non-converged at the cap) |",
             "|---|---|---|---|---|---|---|"]
    for algo in algos:
        rows = [r for r in results if r["kind"] == kind and r["algo"] == algo]
        if not rows:
            continue
        steps = _summary([r["train_steps"] if r["converged"] else math.nan for r in rows])
        times = _summary([r["train_time_s"] if r["converged"] else math.nan for r in rows])
        conv = sum(r["converged"] for r in rows)
        failed = sum(r.get("failure") == "init" for r in rows)
        broke = sum(r.get("failure") == "numerical" for r in rows)
        notes = ([f"{failed} could not initialise"] if failed else []) + ([f"{broke} lost P's positive definiteness"] if broke else [])
        conv_text = f"{conv}/{len(rows)}" + (f" ({'; '.join(notes)})" if notes else "")
        closest_s = f"{rows[steps.closest_index]['seed']}: {_fmt(steps.closest_value)}" if steps.n else "–"
        closest_t = f"{rows[times.closest_index]['seed']}: {_fmt(times.closest_value, 2)}" if times.n else "–"
        lines.append(f"| {ALGORITHMS[algo][1]} | {conv_text} | {_fmt(steps.mean)} ± {_fmt(steps.std)} | "
                     f"{closest_s} | {_fmt(times.mean, 2)} ± {_fmt(times.std, 2)} | {closest_t} | "
                     f"{_fmt(_censored_mean(results, kind, algo))} |")
    return "\n".join(lines)


def moving_time_table(results: list[dict], algos: list[str], cap: int) -> str:
    """Collision-free moving time of the trained avoidance policies, per world (cap = the paper's 50,000)."""
    head = "| algorithm | " + " | ".join(
        f"{w}: mean moving time / runs at cap / runs ending in collision" for w in AVOIDANCE_TEST_WORLDS) + " |"
    lines = [head, "|---|" + "---|" * len(AVOIDANCE_TEST_WORLDS)]
    for algo in algos:
        rows = [r for r in results if r["kind"] == "avoidance" and r["algo"] == algo]
        if not rows:
            continue
        cells = []
        for world in AVOIDANCE_TEST_WORLDS:
            runs = [t for r in rows for k, t in r["tests"].items() if k.startswith(world + "/")]
            if not runs:
                cells.append("–")
                continue
            mean = float(np.mean([t["steps"] for t in runs]))
            at_cap = sum(t["steps"] >= cap for t in runs)
            coll = sum(t["collision"] for t in runs)
            cells.append(f"{_fmt(mean)} / {at_cap} of {len(runs)} / {coll}")
        lines.append(f"| {ALGORITHMS[algo][1]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def goal_steps_table(results: list[dict], algos: list[str]) -> str:
    """Moving steps to the goal from the verification starts (paper Table 5): mean over reaching trials."""
    starts = ["train", *GOAL_TEST_STARTS]
    lines = ["| algorithm | " + " | ".join(f"{s}: steps (reached)" for s in starts) + " |",
             "|---|" + "---|" * len(starts)]
    for algo in algos:
        rows = [r for r in results if r["kind"] == "goal_seeking" and r["algo"] == algo]
        if not rows:
            continue
        cells = []
        for s in starts:
            reached = [r["tests"][s]["steps"] for r in rows if r["tests"][s]["reached"]]
            cells.append(f"{_fmt(float(np.mean(reached))) if reached else '–'} ({len(reached)}/{len(rows)})")
        lines.append(f"| {ALGORITHMS[algo][1]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def navigation_table(rows: list[dict]) -> str:
    cases = [(w, g) for w, g in NAV_CASES]
    lines = ["| algorithm | " + " | ".join(f"{w} ({g or 'goal'})" for w, g in cases) + " |",
             "|---|" + "---|" * len(cases)]
    for algo in NAV_ALGOS:
        sub = [r for r in rows if r["algo"] == algo]
        if not sub:
            continue
        cells = []
        for w, g in cases:
            case = [r for r in sub if r["world"] == w and r["goal"] == (g or "goal")]
            ok = sum(r["reached"] for r in case)
            coll = sum(r["collision"] for r in case)
            cells.append(f"{ok}/{len(case)} reached, {coll} collisions")
        lines.append(f"| {ALGORITHMS[algo][1]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def navigation_start_table(rows: list[dict], algo: str) -> str:
    lines = ["| world (goal) | " + " | ".join(NAV_STARTS) + " |", "|---|" + "---|" * len(NAV_STARTS)]
    for w, g in NAV_CASES:
        cells = []
        for s in NAV_STARTS:
            case = [r for r in rows if r["algo"] == algo and r["world"] == w and r["goal"] == (g or "goal") and r["start"] == s]
            cells.append(f"{sum(r['reached'] for r in case)}/{len(case)}")
        lines.append(f"| {w} ({g or 'goal'}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _censored_mean(results, kind, algo):
    """Mean learning steps over every trial that started, a non-converged one at the steps it ran."""
    vals = [r["train_steps"] for r in results if r["kind"] == kind and r["algo"] == algo and r.get("failure", "") != "init"
            and r.get("failure", "") != "numerical"]
    return float(np.mean(vals)) if vals else math.nan


def _mean_converged(results, kind, algo, field):
    vals = [r[field] for r in results if r["kind"] == kind and r["algo"] == algo and r["converged"]]
    return float(np.mean(vals)) if vals else math.nan


def _rate(results, kind, algo):
    rows = [r for r in results if r["kind"] == kind and r["algo"] == algo]
    return sum(r["converged"] for r in rows) / max(len(rows), 1)


def verdicts(results: list[dict], nav_rows: list[dict], cap: int) -> dict:
    """Each of the paper's claims, checked against our numbers (True = confirmed)."""
    out = {}

    def fewer(kind, a, b, field):
        x, y = _mean_converged(results, kind, a, field), _mean_converged(results, kind, b, field)
        return (not math.isnan(x)) and (math.isnan(y) or x < y), x, y

    for a in ("rnql", "rnql-pa"):
        _, x, y = fewer("avoidance", a, "bpql", "train_steps")
        cx, cy = _censored_mean(results, "avoidance", a), _censored_mean(results, "avoidance", "bpql")
        out[f"avoidance_steps_{a}"] = (cx < cy, f"every trial, non-converged at the cap: {_fmt(cx)} vs {_fmt(cy)} steps; "
                                                f"converged trials only: {_fmt(x)} vs {_fmt(y)}; converged "
                                                f"{_rate(results, 'avoidance', a):.0%} vs {_rate(results, 'avoidance', 'bpql'):.0%}")
        ok_time, x, y = fewer("avoidance", a, "bpql", "train_time_s")
        out[f"avoidance_time_{a}"] = (ok_time, f"{_fmt(x, 2)} s vs {_fmt(y, 2)} s")
        ok_g, x, y = fewer("goal_seeking", a, "bpql", "train_steps")
        cx, cy = _censored_mean(results, "goal_seeking", a), _censored_mean(results, "goal_seeking", "bpql")
        out[f"goal_steps_{a}"] = (ok_g and cx < cy, f"converged trials: {_fmt(x)} vs {_fmt(y)} steps; every trial: "
                                                   f"{_fmt(cx)} vs {_fmt(cy)}; converged "
                                                   f"{_rate(results, 'goal_seeking', a):.0%} vs {_rate(results, 'goal_seeking', 'bpql'):.0%}")
        starts = ["train", *GOAL_TEST_STARTS]

        def moving(algo, start):
            vals = [r["tests"][start]["steps"] for r in results
                    if r["kind"] == "goal_seeking" and r["algo"] == algo and r["tests"] and r["tests"][start]["reached"]]
            return float(np.mean(vals)) if vals else math.nan

        pairs = [(moving(a, st), moving("bpql", st)) for st in starts]
        out[f"goal_moving_{a}"] = (all(p < q for p, q in pairs),
                                   ", ".join(f"{st} {_fmt(p)} vs {_fmt(q)}" for st, (p, q) in zip(starts, pairs)))

    def all_at_cap(algo, world):
        runs = [t for r in results if r["kind"] == "avoidance" and r["algo"] == algo
                for k, t in r["tests"].items() if k.startswith(world + "/")]
        return sum(t["steps"] >= cap for t in runs), len(runs)

    for a in ("rnql", "rnql-pa"):
        parts, ok = [], True
        for w in ("complex", "maze"):
            n, tot = all_at_cap(a, w)
            ok &= n == tot
            parts.append(f"{w}: {n}/{tot} runs at {cap:,}")
        out[f"generalisation_{a}"] = (ok, "; ".join(parts))
    ok_lsqi, x, y = fewer("avoidance", "rnql-pa", "rnql-pa-original", "train_steps")
    out["lsqi_faster"] = (ok_lsqi, f"converged {_rate(results, 'avoidance', 'rnql-pa'):.0%} vs "
                                   f"{_rate(results, 'avoidance', 'rnql-pa-original'):.0%}; {_fmt(x)} vs {_fmt(y)} steps "
                                   "(means over converged trials)")
    for a in ("rnql", "rnql-pa"):
        sub = [r for r in nav_rows if r["algo"] == a]
        out[f"nav_all_{a}"] = (bool(sub) and all(r["reached"] for r in sub),
                               f"{sum(r['reached'] for r in sub)}/{len(sub)} runs reached the goal")
    sub = [r for r in nav_rows if r["algo"] == "bpql"]
    simple = [r for r in sub if r["world"] == "simple"]
    other = [r for r in sub if r["world"] != "simple"]
    out["nav_bpql_simple_only"] = (bool(simple) and all(r["reached"] for r in simple) and not all(r["reached"] for r in other),
                                   f"simple {sum(r['reached'] for r in simple)}/{len(simple)}, "
                                   f"complex+maze {sum(r['reached'] for r in other)}/{len(other)}")
    return out


def _yes(flag):
    return "**confirmed**" if flag[0] else "**not confirmed**"


# -------------------------------------------------------------------------------------------- figures
def make_figures(results, nav_rows, proto: Protocol, fig_dir: pathlib.Path) -> list[str]:
    """Figures in the manner of the paper's Figs. 5-17 (closest-to-mean trials)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import rnql_envs
    from torchrl_rnql.evaluation import GreedyQPolicy

    plt.rcParams["axes.titlesize"] = 8

    fig_dir.mkdir(parents=True, exist_ok=True)
    written = []

    def closest(kind, algo):
        rows = [r for r in results if r["kind"] == kind and r["algo"] == algo and r["checkpoint"]]
        vals = [r["train_steps"] if r["converged"] else math.nan for r in rows]
        s = _summary(vals)
        return rows[s.closest_index] if s.n else rows[0]

    shown = min(proto.success_steps, 3000)
    # Figs. 5-7: avoidance trajectories in the three worlds
    algos = ["rnql-pa", "rnql", "bpql"]
    fig, axes = plt.subplots(len(algos), 3, figsize=(10, 4.2 * len(algos)), squeeze=False)
    for i, algo in enumerate(algos):
        trial = closest("avoidance", algo)
        net, _ = load_module(trial["checkpoint"])
        policy = GreedyQPolicy(net)
        for j, world in enumerate(AVOIDANCE_TEST_WORLDS):
            env = make_check_env(AVOIDANCE, world, start="nav_1")
            r = AVOIDANCE.greedy(env, policy, proto.success_steps, record="pose")
            end = "collision" if r.info["collision"] else ("stalled" if r.terminated else "no collision")
            rnql_envs.plot_trajectory(world, r.trajectory[:shown], ax=axes[i, j],
                                      title=f"{ALGORITHMS[algo][1].split(' (')[0]}{' PA' if 'pa' in algo else ''}, "
                                            f"{world}: {r.steps:,} steps, {end}")
    fig.suptitle(f"Avoidance, greedy, trials closest to the mean (first {shown:,} steps drawn)")
    fig.tight_layout()
    path = fig_dir / "avoidance_trajectories.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    written.append(path.name)

    # Figs. 8-12: goal-seeking from the training start and the four verification starts
    algos = ["rnql-pa", "rnql", "bpql"]
    starts = ["train", *GOAL_TEST_STARTS]
    fig, axes = plt.subplots(len(algos), len(starts), figsize=(3.0 * len(starts), 3.9 * len(algos)), squeeze=False)
    world = rnql_envs.World.load("open")
    for i, algo in enumerate(algos):
        trial = closest("goal_seeking", algo)
        net, _ = load_module(trial["checkpoint"])
        policy = GreedyQPolicy(net)
        for j, start in enumerate(starts):
            env = make_check_env(GOAL_SEEKING, "open", start=start)
            r = GOAL_SEEKING.greedy(env, policy, proto.goal_check_steps, record="pose")
            ok = GOAL_SEEKING.succeeded(r, None)
            rnql_envs.plot_trajectory(world, r.trajectory, goal=world.goal(), ax=axes[i, j],
                                      title=f"{algo} {start}: {r.steps} steps{'' if ok else ', failed'}")
    fig.suptitle("Goal seeking (open world), trials closest to the mean")
    fig.tight_layout()
    path = fig_dir / "goal_seeking_trajectories.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    written.append(path.name)

    # Figs. 13-17: combined navigation, one figure per algorithm, rows = world/goal cases
    for algo in NAV_ALGOS:
        avoid, _ = load_module(closest("avoidance", algo)["checkpoint"])
        goal, _ = load_module(closest("goal_seeking", algo)["checkpoint"])
        fig, axes = plt.subplots(len(NAV_CASES), len(NAV_STARTS), figsize=(3.0 * len(NAV_STARTS), 3.9 * len(NAV_CASES)),
                                 squeeze=False)
        for i, (w, g) in enumerate(NAV_CASES):
            wobj = rnql_envs.World.load(w)
            for j, start in enumerate(NAV_STARTS):
                r, ok = navigate_lean(avoid, goal, w, g, start, max_steps=proto.nav_steps, record="pose")
                verdict = "reached" if ok else ("collision" if r.info["collision"] else "not reached")
                rnql_envs.plot_trajectory(wobj, r.trajectory, goal=wobj.goal(g), ax=axes[i, j],
                                          title=f"{w} ({g or 'goal'}) {start}: {verdict}")
        fig.suptitle(f"Combined navigation, {ALGORITHMS[algo][1]} (closest-to-mean modules)")
        fig.tight_layout()
        path = fig_dir / f"navigation_{algo}.png"
        fig.savefig(path, dpi=80)
        plt.close(fig)
        written.append(path.name)
    return written


# ------------------------------------------------------------------------------------------ writer
def environment_record() -> dict:
    import gymnasium
    import pymunk
    import tensordict
    import torch
    import torchrl

    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True,
                                text=True, check=False).stdout.strip() or "unknown"
    except OSError:
        commit = "unknown"
    cpu = "unknown"
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return dict(python=platform.python_version(), torch=torch.__version__, torchrl=torchrl.__version__,
                tensordict=tensordict.__version__, gymnasium=gymnasium.__version__, pymunk=pymunk.version,
                numpy=np.__version__, cpu=cpu, cores=os.cpu_count(), commit=commit)


def write_results(path: pathlib.Path, results: list[dict], nav_rows: list[dict], proto: Protocol, *,
                  command: str, wall_s: float, env: dict, figures: list[str], fig_rel: str) -> str:
    """Render docs/results.md: the tables, the paper's claims with verdicts, and the run's record."""
    v = verdicts(results, nav_rows, proto.success_steps)
    rendered = "" if env.get("run_commit", env["commit"]) == env["commit"] else (
        f" The tables and figures were re-rendered from that run's saved trials at commit `{env['commit']}`"
        " (`--from-trials`).")
    seeds = f"0-{proto.trials - 1}"
    text = f"""# Results: the paper's experiments reproduced

Produced by `{command}` in {wall_s / 60:.1f} minutes of wall time ({env['cores']} cores,
{env['cpu']}), commit `{env.get('run_commit', env['commit'])}`.{rendered} Python {env['python']}, torch {env['torch']}, torchrl
{env['torchrl']}, tensordict {env['tensordict']}, gymnasium {env['gymnasium']}, pymunk {env['pymunk']},
numpy {env['numpy']}. {proto.trials} trials per algorithm, seeds {seeds} (a seed fixes the hidden
weights, the exploration and the environment). Every number below is from that run; nothing is
edited by hand. The paper's own numbers for Tables 2-5 are lost; its claims are quoted from its text.

Protocol (spec §8; our decisions where the paper is silent): L = {proto.num_hidden} sigmoid nodes,
N0 = 100, LSQI alpha = 1, eta = 1, gamma = 0.9, Boltzmann T0 = 1 decaying by 0.999 per step to 0.02,
BPQL SGD lr 0.1. A greedy check every {proto.check_every} learning steps; training stops when it holds
(avoidance: {proto.success_steps:,} steps without collision from `simple`'s `nav_1`; goal-seeking: the goal
reached from (49, 52, 0)), or gives up after {proto.avoidance_steps:,} (avoidance) / {proto.goal_steps:,}
(goal-seeking) learning steps: such trials count as not converged and are left out of the step and
time means. Training time counts collection and learning, not the checks. A greedy run also ends if
the robot spins on the spot (net displacement under 20 units over 100 steps; see `StallDetector`).
The avoidance reward has a forward term (0.1 x (1 - |turn|/30°)); without it spinning was optimal
(see below).

## Table 2: avoidance training, RNQL vs BPQL

{training_table(results, "avoidance", ["rnql", "rnql-pa", "bpql"])}

Collision-free moving time of the trained policies (each trial from the 4 starts of each world, cap
{proto.success_steps:,}):

{moving_time_table(results, ["rnql", "rnql-pa", "bpql"], proto.success_steps)}

Paper: "the training steps in the RNQL are much lesser than those of BPQL" and "the training time of
RNQL is much lesser"; both move 50,000 s in the training world.
- Fewer training steps than BPQL, RNQL as in the paper (shared P): {_yes(v['avoidance_steps_rnql'])} ({v['avoidance_steps_rnql'][1]}).
- Fewer training steps than BPQL, RNQL per-action P: {_yes(v['avoidance_steps_rnql-pa'])} ({v['avoidance_steps_rnql-pa'][1]}).
- Less training time, shared P: {_yes(v['avoidance_time_rnql'])} ({v['avoidance_time_rnql'][1]}); per-action P: {_yes(v['avoidance_time_rnql-pa'])} ({v['avoidance_time_rnql-pa'][1]}).

Paper: RNQL moves 50,000 s in the complex world and the maze; BPQL 6,380 s and 9,157 s.
- RNQL generalises to every run at the cap, shared P: {_yes(v['generalisation_rnql'])} ({v['generalisation_rnql'][1]}); per-action P: {_yes(v['generalisation_rnql-pa'])} ({v['generalisation_rnql-pa'][1]}).

## Table 3: LSQI vs the original OS-ELM initialisation (per-action P)

{training_table(results, "avoidance", ["rnql-pa", "rnql-pa-original"])}

{moving_time_table(results, ["rnql-pa", "rnql-pa-original"], proto.success_steps)}

Paper: the LSQI start "has faster convergence speed with the lesser training steps and training time".
- {_yes(v['lsqi_faster'])} ({v['lsqi_faster'][1]}).

## Table 4: goal-seeking training from (49, 52, 0)

{training_table(results, "goal_seeking", GOAL_ALGOS)}

Paper: "the lesser training steps and training time are required by the RNQL algorithm".
- Shared P: {_yes(v['goal_steps_rnql'])} ({v['goal_steps_rnql'][1]}); per-action P: {_yes(v['goal_steps_rnql-pa'])} ({v['goal_steps_rnql-pa'][1]}).

## Table 5: moving steps to the goal from the verification starts

Mean steps over the trials that reached the goal (how many did, in brackets); `train` is (49, 52, 0),
`test_1`..`test_4` are (41, 38, 0), (248, 157, 0), (106, 147, 90°), (97, 108, 180°).

{goal_steps_table(results, GOAL_ALGOS)}

Paper: RNQL needs fewer moving steps than BPQL from every start (means over the trials that reached
the goal).
- Shared P: {_yes(v['goal_moving_rnql'])} ({v['goal_moving_rnql'][1]}).
- Per-action P: {_yes(v['goal_moving_rnql-pa'])} ({v['goal_moving_rnql-pa'][1]}).

## Combined navigation (switching function, eq. 9)

Each trial's own avoidance and goal-seeking modules, from the 4 starts of each world (cap
{proto.nav_steps:,} steps):

{navigation_table(nav_rows)}

Per start, RNQL (per-action P):

{navigation_start_table(nav_rows, "rnql-pa")}

Per start, BPQL:

{navigation_start_table(nav_rows, "bpql")}

Paper: "RNQL reaches every goal in every world; BPQL only in the simple world".
- RNQL per-action P reaches every goal: {_yes(v['nav_all_rnql-pa'])} ({v['nav_all_rnql-pa'][1]}); shared P: {_yes(v['nav_all_rnql'])} ({v['nav_all_rnql'][1]}).
- BPQL succeeds in the simple world only: {_yes(v['nav_bpql_simple_only'])} ({v['nav_bpql_simple_only'][1]}).

## Figures

""" + "\n".join(f"![{f}]({fig_rel}/{f})" for f in figures) + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return text


# --------------------------------------------------------------------------------------------- main
def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="few trials, small caps (a smoke test)")
    parser.add_argument("--trials", type=int, default=None, help="trials per algorithm (default 20; quick: 2)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", type=pathlib.Path, default=None,
                        help="results page (default docs/results.md; quick: outputs/reproduce_quick/results.md)")
    parser.add_argument("--figures", type=pathlib.Path, default=None, help="figure directory (default beside --out: figures/)")
    parser.add_argument("--from-trials", action="store_true",
                        help="re-render the tables and figures from the last run's outputs/ (no training)")
    args = parser.parse_args(argv)
    proto = dataclasses.replace(QUICK if args.quick else Protocol())
    if args.trials is not None:
        if args.trials < 1:
            parser.error("--trials must be >= 1")
        proto.trials = args.trials
    out = args.out or (REPO / "outputs" / "reproduce_quick" / "results.md" if args.quick else REPO / "docs" / "results.md")
    fig_dir = args.figures or out.parent / "figures"
    work = REPO / "outputs" / ("reproduce_quick" if args.quick else "reproduce")
    ckpt_dir = work / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    command = "python scripts/reproduce.py" + (" " + " ".join(argv if argv is not None else sys.argv[1:])).rstrip()
    t0 = time.perf_counter()
    run_commit = environment_record()["commit"]
    if args.from_trials:
        record = json.loads((work / "run.json").read_text())
        results = [json.loads(line) for line in (work / "trials.jsonl").read_text().splitlines()]
        results.sort(key=lambda r: (r["kind"], r["algo"], r["seed"]))
        nav_rows = json.loads((work / "navigation.json").read_text())
        proto = Protocol(**record["protocol"])
        figures = make_figures(results, nav_rows, proto, fig_dir)
        wall, command = record["wall_s"], record["command"]
        run_commit = record.get("commit", "unknown")
    else:
        with open(work / "trials.jsonl", "w") as log:
            results = run_all_trials(proto, ckpt_dir, args.workers, log)
        nav_rows = navigate_all(results, proto)
        (work / "navigation.json").write_text(json.dumps(nav_rows))
        figures = make_figures(results, nav_rows, proto, fig_dir)
        wall = time.perf_counter() - t0
        (work / "run.json").write_text(json.dumps(dict(protocol=dataclasses.asdict(proto), wall_s=wall,
                                                       command=command.strip(), commit=run_commit)))
    fig_rel = os.path.relpath(fig_dir, out.parent)
    write_results(out, results, nav_rows, proto, command=command.strip(), wall_s=wall,
                  env=dict(environment_record(), run_commit=run_commit), figures=figures, fig_rel=fig_rel)
    print(f"wrote {out} and {len(figures)} figures in {fig_dir} ({wall / 60:.1f} min)")
    return out


if __name__ == "__main__":
    main()
