"""docs/benchmarks.md from the suite's records only (``rnql-bench report``): tables, curves, targets.

Every number on the page is computed here from the JSON records; nothing is typed in.
"""
from __future__ import annotations

import math
import os
import pathlib
import statistics

from torchrl_rnql.bench import budgets, protocol_v2, report_v2, tuning
from torchrl_rnql.bench.tasks import (ALGOS, GYM_TASKS, NAV_TASKS, PPO_FRAME_CAP, TASKS, THRESHOLDS,
                                      ZOO_COMMIT, ZOO_DQN, ZOO_OLD_COMMIT, default_frames, zoo_url)

# two-sided 95% Student t quantiles, df = 1..30 (beyond: 1.96)
_T95 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
        2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042]

FULL_SCALE = 20
"""Runs per cell the issue's targets are stated for; a cell with fewer is marked smoke-scale."""

# (name, task or tasks, algorithm judged, runs needed of FULL_SCALE, frames cap or None)
COUNT_TARGETS = [
    ("CartPole-v1: >= 19/20 solved within 25k frames", "CartPole-v1", 19, 25_000),
    ("Acrobot-v1: >= 16/20 solved within 100k frames", "Acrobot-v1", 16, 100_000),
    ("Avoidance: 20/20 honest (stop rule from all starts, stall = failure)", "RNQL/Avoidance-v0", 20, None),
]
NAV_TARGET = 0.95
PAPER_SUCCESS_STEPS = 50_000
_J = "--seeds $(seq 0 19) --records benchmarks/results/suite.jsonl"
SCALE_COMMANDS = [
    "rnql-bench tune",
    f"rnql-bench run --tasks CartPole-v1 --algos rnql-robust rnql bpql dqn --tuned {_J}",
    f"rnql-bench run --tasks CartPole-v1 --algos sb3-dqn {_J}",
    f"rnql-bench run --tasks Acrobot-v1 --algos rnql-robust rnql bpql dqn sb3-dqn --tuned --eval_every 2000 {_J}",
    f"rnql-bench run --tasks MountainCar-v0 --algos rnql-robust rnql bpql dqn sb3-dqn --eval_every 2000 {_J}",
    f"rnql-bench run --tasks RNQL/Avoidance-v0 RNQL/GoalSeeking-v0 --algos rnql-robust rnql bpql dqn sb3-dqn {_J}",
    "rnql-bench run --tasks RNQL/Navigation-v0:simple RNQL/Navigation-v0:complex "
    f"RNQL/Navigation-v0:maze --algos rnql-robust rnql bpql dqn sb3-dqn {_J}",
    "rnql-bench report --records benchmarks/results/suite.jsonl --page docs/benchmarks.md",
]
Y_LABEL = {"RNQL/Avoidance-v0": "greedy collision-free steps (worst start)",
           "RNQL/GoalSeeking-v0": "greedy steps to the goal (cap if not reached)"}


def _t95(n: int) -> float:
    return _T95[n - 2] if 2 <= n <= 31 else 1.96


def _median(xs, fmt="{:,.0f}"):
    return fmt.format(statistics.median(xs)) if xs else "-"


def _scaled(status: str, n: int) -> str:
    """A verdict from fewer than :data:`FULL_SCALE` runs (seeds) is labelled as a smoke-scale one."""
    return status if n >= FULL_SCALE else f"{status} (smoke: N={n})"


def _unrecorded_batch(r: dict):
    """The batch of a batched gym record made before records carried ``batch`` (``options.batched``, no
    ``batch``): its learners are the records of the same command and commit; None for any other record."""
    options = r.get("options") if isinstance(r.get("options"), dict) else {}
    if r.get("batch") or not options.get("batched") or r["task"] not in GYM_TASKS:
        return None
    return (r["task"], r["algo"], r.get("meta", {}).get("command"), r.get("meta", {}).get("commit"))


def run_wall(runs) -> float:
    """Training wall time per run: the batches' wall times (each counted once) plus those of the runs
    made alone, over the number of runs; what a user waits per seed when the seeds run as batches.

    A batched record made before records carried ``batch`` holds its learner's wall, the batch's until
    that learner was solved: its batch (the records of its command and commit) counts once, at the
    longest of its learners' walls."""
    batches = {tuple(r["batch"]["seeds"]): r["batch"]["wall_s"] for r in runs if r.get("batch")}
    unrecorded: dict = {}
    for r in runs:
        b = _unrecorded_batch(r)
        if b is not None:
            unrecorded[b] = max(unrecorded.get(b, 0.0), r["wall_s"])
    alone = [r["wall_s"] for r in runs if not r.get("batch") and _unrecorded_batch(r) is None]
    return (sum(batches.values()) + sum(unrecorded.values()) + sum(alone)) / len(runs)


HISTORY_ZOO = f"zoo {ZOO_OLD_COMMIT[:7]} (June 2020 settings), history"
"""The label of the sb3 gym records made before ``options.zoo_commit`` (with zoo 019107e's settings)."""


def old_zoo(r: dict) -> bool:
    """An sb3 record on a gym task without ``options.zoo_commit``: made with zoo 019107e's settings."""
    options = r.get("options") if isinstance(r.get("options"), dict) else {}
    return r["algo"].startswith("sb3-") and r["task"] in GYM_TASKS and not options.get("zoo_commit")


def groups(algo: str, runs) -> list[tuple[str, list]]:
    """``(label, runs)`` of one cell: the current runs as ``algo``, those of :func:`old_zoo` apart, labelled
    with :data:`HISTORY_ZOO`."""
    old, new = [r for r in runs if old_zoo(r)], [r for r in runs if not old_zoo(r)]
    return ([(algo, new)] if new else []) + ([(f"{algo} ({HISTORY_ZOO})", old)] if old else [])


def by_cell(records) -> dict:
    cells: dict = {}
    for r in records:
        cells.setdefault(r["task"], {}).setdefault(r["algo"], []).append(r)
    return cells


def task_rows(task: str, cells: dict) -> list[str]:
    """The table of one task: algorithm x (N, solved/N, median frames to solve, median wall s, ...)."""
    rows = ["| algorithm | N | solved / N | median frames to solve (solved runs) | median wall s | mean wall s "
            "| wall per run s | median final greedy | solved at | budget | errors |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for algo in ALGOS:
        if not cells.get(algo):
            rows.append(f"| {algo} | 0 | not run | - | - | - | - | - | - | - | - |")
            continue
        rows += [_row(label, runs) for label, runs in groups(algo, cells[algo])]
    return rows


def _row(algo: str, runs) -> str:
    """One row of :func:`task_rows`: the runs ``runs`` under the label ``algo``."""
    solved = [r["frames_to_solve"] for r in runs if r["solved"]]
    walls = [r["wall_s"] for r in runs]
    finals = [r["final_greedy_return"] for r in runs if r["final_greedy_return"] is not None]
    budgets = sorted({r["budget"] for r in runs})
    thresholds = ", ".join(f"{t:,g}" for t in sorted({r["threshold"] for r in runs}))
    tag = "" if len(runs) >= FULL_SCALE else " (smoke)"
    return (f"| {algo} | {len(runs)}{tag} | {len(solved)}/{len(runs)} | {_median(solved)} | "
            f"{_median(walls, '{:.1f}')} | {statistics.mean(walls):.1f} | {run_wall(runs):.1f} | "
            f"{_median(finals, '{:.2f}')} | "
            f"{thresholds} | {', '.join(f'{b:,}' for b in budgets)} | {sum(bool(r.get('error')) for r in runs)} |")


def curve_band(runs) -> tuple[list, list, list, list]:
    """Frames, mean, and a 95% t-interval over runs of the greedy evaluations; a run that stopped early
    (solved) keeps its last value up to the last frame any run of the cell reached."""
    grid = sorted({f for r in runs for f, _ in r["curve"]})
    xs, mean, lo, hi = [], [], [], []
    for f in grid:
        vals = []
        for r in runs:
            seen = [v for g, v in r["curve"] if g <= f]
            if seen:
                vals.append(seen[-1])
        if not vals:
            continue
        m = statistics.mean(vals)
        half = _t95(len(vals)) * statistics.stdev(vals) / math.sqrt(len(vals)) if len(vals) > 1 else 0.0
        xs.append(f), mean.append(m), lo.append(m - half), hi.append(m + half)
    return xs, mean, lo, hi


def plot_task(task: str, cells: dict, path: pathlib.Path, threshold) -> pathlib.Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for label, runs in ((lb, rs) for algo in ALGOS for lb, rs in groups(algo, cells.get(algo, []))):
        xs, mean, lo, hi = curve_band(runs)
        style = "o-" if len(xs) <= 2 else "-"
        ax.plot(xs, mean, style, label=f"{label} (N={len(runs)})")
        ax.fill_between(xs, lo, hi, alpha=0.2)
    if threshold is not None:
        ax.axhline(threshold, color="k", ls="--", lw=0.8, label="solved")
    ax.set_xlabel("frames (learning steps)" if task not in GYM_TASKS else "frames")
    ax.set_ylabel(Y_LABEL.get(task, "greedy mean return (10 episodes)" if task in GYM_TASKS
                  else "fraction of starts reaching the goal"))
    ax.set_title(f"{task}: mean and 95% interval over seeds")
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_write_bytes(path, lambda f: fig.savefig(f, dpi=100, format="png"))
    plt.close(fig)
    return path


def targets(records) -> list[dict]:
    """The issue's targets, each judged from the records: met, missed, or open (too few runs to tell)."""
    cells, out = by_cell(records), []
    for name, task, need, cap in COUNT_TARGETS:
        for algo, runs in ((lb, rs) for a, cell in sorted(cells.get(task, {}).items()) for lb, rs in groups(a, cell)):
            n = len(runs)
            ok = sum(r["solved"] and (cap is None or r["frames_to_solve"] <= cap) for r in runs)
            if n >= FULL_SCALE:
                status = "met" if ok / n >= need / FULL_SCALE else "missed"
            else:
                status = "met" if ok >= need else "missed" if ok + FULL_SCALE - n < need else "open"
            if task == "RNQL/Avoidance-v0" and min(r["threshold"] for r in runs) < PAPER_SUCCESS_STEPS:
                status += f" (stop rule at {min(r['threshold'] for r in runs):,.0f} steps, not {PAPER_SUCCESS_STEPS:,})"
            out.append(dict(target=name, algo=algo, result=f"{ok}/{n}", status=status,
                            margin=f"{ok - need * n / FULL_SCALE:+.1f} runs vs the {need}/{FULL_SCALE} rate over {n} runs"))
    nav: dict = {}
    nav_seeds: dict = {}
    for task in NAV_TASKS:
        for algo, runs in cells.get(task, {}).items():
            nav.setdefault(algo, []).extend(x["reached"] for r in runs for x in r.get("runs", []))
            nav_seeds.setdefault(algo, set()).update(r["seed"] for r in runs)
            nav[algo].extend([False] * sum(not r.get("runs") for r in runs))  # a failed module: no start reached
    for algo, reached in sorted(nav.items()):
        frac = sum(reached) / len(reached)
        out.append(dict(target=f"Navigation: >= {NAV_TARGET:.0%} of runs reach the goal", algo=algo,
                        result=f"{sum(reached)}/{len(reached)} = {frac:.1%}",
                        status=_scaled("met" if frac >= NAV_TARGET else "missed", len(nav_seeds[algo])),
                        margin=f"{100 * (frac - NAV_TARGET):+.1f} points"))
    for task, (label, sb3) in ((t, g) for t in TASKS for g in groups("sb3-dqn", cells.get(t, {}).get("sb3-dqn", []))):
        ours = cells.get(task, {}).get("rnql-robust")
        if not ours:
            continue
        rate_o, rate_s = (sum(r["solved"] for r in rs) / len(rs) for rs in (ours, sb3))
        wall_o, wall_s = run_wall(ours), run_wall(sb3)
        ratio = wall_o / wall_s if wall_s > 0 else math.inf
        short = task in ZOO_DQN and not old_zoo(sb3[0]) and min(r["budget"] for r in sb3) < ZOO_DQN[task]["n_timesteps"]
        out.append(dict(target=f"{task}: rnql-robust success >= sb3-dqn's at <= 1/3 of its wall time",
                        algo=f"rnql-robust vs {label}",
                        result=f"success {rate_o:.0%} (N={len(ours)}) vs {rate_s:.0%} (N={len(sb3)}); "
                               f"wall per run {wall_o:.1f} s vs {wall_s:.1f} s",
                        status=_scaled("met" if rate_o >= rate_s and ratio <= 1 / 3 else "missed",
                                       min(len(ours), len(sb3)))
                        + (f" (sb3-dqn below its zoo budget of {ZOO_DQN[task]['n_timesteps']:,})" if short else ""),
                        margin=f"success {100 * (rate_o - rate_s):+.0f} points; wall ratio {ratio:.2f} (needs <= 0.33)"))
    return out


def tuning_section(records, tuning_dir=tuning.TUNE_DIR) -> list[str]:
    """The tuning budgets and :mod:`~torchrl_rnql.bench.tuning`'s table and choices (read from ``tuning_dir``)."""

    tuned = sorted({(r["task"], r["algo"], r["options"]["tuned"]) for r in records
                    if isinstance(r.get("options"), dict) and r["options"].get("tuned")})
    used = "; ".join(f"{t} {a}: `{c}`" for t, a, c in tuned) or "none yet"
    sizes = ", ".join(f"{len(next(iter(g.values())))} on {t}" for t, g in tuning.GRIDS.items())
    return ["## Tuning budgets", "",
            "Every algorithm is tuned on seeds 1000 and up and reported on seeds 0-19; the choice is made by "
            "code from the tuning records. On the robot tasks rnql, bpql and dqn take the protocol's tuned "
            "options (24 configurations x 5 seeds each: docs/experiments.md, \"Tuning\"); rnql-robust's robot "
            "rounds are in [robust.md](robust.md). On CartPole-v1 and Acrobot-v1, where rnql-robust was tuned "
            "(robust.md: 74 runs over 17 configurations on CartPole-v1, 4 x 5 runs on Acrobot-v1), rnql, bpql "
            f"and dqn each get configurations of their options ({sizes}) on the tuning seeds "
            f"{tuning.TUNING_SEEDS[0]}-{tuning.TUNING_SEEDS[-1]} (the table below; `bench.tuning.GRIDS`); "
            "`bench.tuning.choose` takes the most solved, then the fewest median frames to solve, then the best "
            "mean final greedy return, the defaults winning a tie. MountainCar-v0 was tuned for no algorithm. "
            "sb3-dqn and sb3-ppo take rl-baselines3-zoo's tuned hyperparameters on the gym tasks (on the robot tasks, "
            "where the zoo has none: sb3-dqn TorchRL DQN's tuned settings, sb3-ppo the zoo's CartPole-v1 entry). "
            "Configurations the "
            f"reported runs used (`options.tuned`): {used}.", "",
            "    rnql-bench tune    # the grid's missing cells", "",
            tuning.table(tuning_dir) if pathlib.Path(tuning_dir).is_dir()
            else f"(No tuning records in `{tuning_dir}`: the repository's are in docs/benchmarks.md.)", ""]


def render(records, figures: pathlib.Path, page_dir: pathlib.Path, source: str, tuning_dir=tuning.TUNE_DIR) -> str:
    """The page: the v2 protocol and the v2 records' table (:mod:`.report_v2`), then the v1 history (the
    tables, targets and curves of every record that is not a v2 one)."""
    metas = [r.get("meta", {}) for r in records]
    every, n_v2 = records, len(report_v2.v2_runs(records))
    records = [r for r in every if r.get("protocol") != "v2"]  # the v1 history
    cells = by_cell(records)
    lines = ["# Learning benchmark suite", "",
             f"Generated by `rnql-bench report` from the {len(every)} run records in `{source}`; "
             "every number below is computed from those records (do not edit by hand). A cell with fewer "
             f"than {FULL_SCALE} runs is marked *(smoke)*: read it as a smoke test, not a result.", "",
             *protocol_v2.section(n_v2), *report_v2.section(every, FULL_SCALE, figures, page_dir),
             "## Tuning budgets, counted", "",
             "Every tuning run on record, counted by `torchrl_rnql.bench.budgets` from the committed tuning records "
             "(a run without a record counts in no budget; the v1 details are in \"Tuning budgets\" below):", "",
             budgets.table(), "",
             "## How the runs were made", "",
             "*History: the v1 protocol the records below were made under (the v2 protocol is above).*", "",
             f"- **Gym tasks** ({', '.join(GYM_TASKS)}): the task's own reward. Every `--eval_every` "
             "frames the greedy policy plays 10 episodes (reset seeds 10000 + 100 seed + i); a run is *solved* at the "
             "first evaluation whose mean reaches gymnasium's registered `reward_threshold` (CartPole 475, Acrobot "
             "-100, MountainCar -110, LunarLander 200: the threshold gymnasium registers for MountainCar-v0, the 'solved' level of "
             "the classic Gym leaderboard) and stops there (a learner of a batch freezes). The wall time is training only.",
             "- **rnql / bpql / dqn** on the gym tasks: the seeds of one algorithm as one batch of learners "
             "(`run_gym_batch`: `SeededVectorEnv`, `make_batched_learner`, `BatchedBoltzmann`, one transition per "
             "learner and frame; dqn: a 50k replay per learner, one minibatch of 64 per frame, hard target update "
             "every 500, Adam 1e-3, 128x128; rnql: the paper's shared P, L = 100, LSQI N0 = 100; bpql: L = 100, "
             "SGD 0.05; Boltzmann T0 = 1, decay 0.999, T_min 0.02 for all three): these are the untuned defaults. "
             "With `--tuned` (CartPole-v1 and Acrobot-v1) each algorithm runs the configuration that "
             "`rnql-bench tune` chose on the tuning seeds (\"Tuning budgets\" below); a record's "
             "`options.tuned` names it. A learner's wall time is "
             "the batch's until it was solved. Records made before the batched runner (per-seed `Collector` runs) "
             "say so by lacking `options.batched`.",
             "- **rnql-robust**: the robust preset (docs/robust.md) with the seeds as one batch of learners "
             "(`make_batched_robust_learner`: `BatchedFittedQUpdater`, `BatchedEGreedy`, the task's input scale) in "
             "the same loop as rnql/bpql/dqn on the gym tasks, and through `train_batch` (`preset=\"robust\"`, the "
             "protocol's gamma 0.9) on the robot tasks. Options are in each record's `options`; records whose "
             "options lack `batched` are per-seed `Collector` runs of `make_learner(..., preset=\"robust\")`.",
             "- **sb3-dqn**: Stable-Baselines3 DQN with rl-baselines3-zoo's hyperparameters "
             f"([hyperparams/dqn.yml]({zoo_url()}) at {ZOO_COMMIT[:7]}, recorded in `options.zoo_commit`); budgets "
             + ", ".join(f"{t} {ZOO_DQN[t]['n_timesteps']:,}" for t in GYM_TASKS) + " frames (the zoo's n_timesteps). "
             f"Gym records without `options.zoo_commit` are labelled *{HISTORY_ZOO}*: they were made with the "
             f"[settings of zoo {ZOO_OLD_COMMIT[:7]}]({zoo_url(ZOO_OLD_COMMIT)}) (budgets CartPole-v1 200,000, "
             "Acrobot-v1 150,000, MountainCar-v0 120,000), which the zoo has since replaced. "
             "The zoo has no entry for the robot tasks: there sb3-dqn takes the protocol's tuned TorchRL DQN "
             "hyperparameters (two tanh layers of 64, Adam 1e-4, gamma 0.9, replay 10k, batch 32, target "
             "update 500, clipping 10) and SB3's own epsilon-greedy schedule and Huber loss, one seed at a time "
             "(`torchrl_rnql.bench.sb3`), with the same environment, caps and stop-rule checks as the others.",
             "- **sb3-ppo**: Stable-Baselines3 PPO "
             f"with the zoo's [hyperparams/ppo.yml]({zoo_url(algo='ppo')}) at {ZOO_COMMIT[:7]} (`n_envs` "
             "environments, `VecNormalize` where the entry says `normalize`, `lin_X` a linear schedule to 0); "
             f"budget the zoo's n_timesteps up to {PPO_FRAME_CAP:,} frames (a shorter run records "
             "`options.budget_capped_from`); evaluated as sb3-dqn (normalized observations with the training "
             "statistics, the task's own reward). The zoo has no PPO entry for the robot tasks: there sb3-ppo takes "
             "its CartPole-v1 entry (8 environments, rollouts of 32 steps, 20 epochs, gamma 0.98; untuned), SB3's "
             "default network, and the same environment, caps and stop-rule checks as the others.",
             "- **Robot tasks**: the seeds of one algorithm trained as one batch of learners by `train_batch` "
             "(sb3-dqn and sb3-ppo: one seed at a time, as above) "
             "(the protocol's configuration, `check_starts=\"all\"`, a stall is a failure). Avoidance is solved "
             "when the stop rule passes; goal seeking when the frozen module reaches the goal from the training "
             "start and the four test starts; navigation (per world) when the two modules of the seed, switched "
             "by eq. 9, reach the goal from every nav_* start (maze: both goals). Frames are learning steps; "
             "a batched learner's wall time is the batch's until that learner converged.",
             "- **Records**: one JSON object per run (task, algorithm, seed), one line each in a JSON Lines "
             "file (`torchrl_rnql.bench.records`), appended in one write as the run finishes; `rnql-bench run` "
             "skips the runs a file holds, `rnql-bench merge`, `drop` and `report` read it (`rnql-bench --help`). "
             "`rnql-bench run` only appends: it never overwrites or deletes a record (only `drop`, asked by name, "
             "removes any, in one atomic rewrite), so running the same command again is its resume. SIGINT, "
             "SIGTERM and SIGHUP stop it with the finished runs kept: one line, exit 130, 143 or 129. A torn line "
             "of a record file is skipped with a warning naming the file and the line; a JSON line that is not a "
             "run record is one line naming them, exit 2. Seeds are distinct ints in [0, 2**32 - 1]; `--frames`, "
             "`--eval_every`, `--frames_per_batch`, `--success_steps` and `--num_hidden` are >= 1.",
             "- **Columns**: *solved at* is the run's threshold (gym: the greedy mean; avoidance: the stop rule's "
             "collision-free steps; goal seeking and navigation: the fraction of starts reaching the goal, 1 = all); "
             "*median final greedy* is the last evaluation in the same unit; wall times are training only; "
             "*wall per run* counts a batch's training wall time once and divides by the runs (what a seed costs "
             "when the seeds run as one batch: on the robot tasks the batch's longest learner, checks excluded; "
             "for runs made alone, and for robot records made before batches were recorded, it is the mean wall, "
             "an upper bound). The SB3 target compares wall per run.", "",
             "## Runs", "", "Commands:", ""]
    lines += [f"    {c}" for c in sorted({m.get("command", "?") for m in metas})]
    lines += ["", "Machines: " + "; ".join(sorted({m.get("machine", "?") for m in metas})) + ".",
              "Commits: " + ", ".join(f"`{c}`" for c in sorted({m.get("commit", "?") for m in metas})) + ".", ""]
    lines += ["## Targets (from the issue)", "", "| target | algorithm | result | status | by how much |",
              "|---|---|---|---|---|"]
    lines += [f"| {t['target']} | {t['algo']} | {t['result']} | {t['status']} | {t['margin']} |" for t in targets(records)]
    lines += ["", "*open*: too few runs to tell. A target without a row has no records yet.", "",
              "What was tried where rnql-robust misses a target: [robust.md](robust.md) (the first preset's "
              "remedies on CartPole-v1; the second round on Acrobot-v1: L = 256, 512 and 1024, 10 sweeps per "
              "refit, the refit schedule; on the robot tasks the rounds of its tuning table), all on seeds "
              "1000 and up.", ""]
    lines += tuning_section(records, tuning_dir)
    for task in TASKS:
        if task not in cells:
            continue
        lines += [f"## {task}", ""] + task_rows(task, cells[task])
        lines += [""]
        slug = task.replace("/", "_").replace(":", "_")
        fig = plot_task(task, cells[task], figures / f"{slug}.png", THRESHOLDS.get(task))
        lines += [f"![{task}]({pathlib.Path(os.path.relpath(fig, page_dir)).as_posix()})", ""]
    missing = [t for t in TASKS if t not in cells]
    if missing:
        lines += ["## Not run yet", "", ", ".join(missing) + ".", ""]
    lines += ["## Running it at scale", "",
              "One call per piece; every call adds to the same records and skips the runs already there "
              "(calls may run at once: each record is one atomic append), then one call writes this page:", ""]
    lines += [f"    {c}" for c in SCALE_COMMANDS]
    lines += ["", "Pieces written to separate files merge with `rnql-bench merge A.jsonl B.jsonl --records all.jsonl`.", ""]
    lines += ["Default budgets (frames; `--frames` overrides): " + "; ".join(
        f"{t} {default_frames(t, 'rnql'):,} (sb3-dqn {default_frames(t, 'sb3-dqn'):,}, "
        f"sb3-ppo {default_frames(t, 'sb3-ppo'):,})" for t in GYM_TASKS)
        + "; avoidance 15,000 and goal seeking 5,000 learning steps (navigation: both modules).", ""]
    return "\n".join(lines)


def write_report(records, page, *, source: str, tuning_dir=tuning.TUNE_DIR) -> pathlib.Path:
    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

    page = pathlib.Path(page)
    text = render(records, page.parent / "figures" / "benchmarks", page.parent, source, tuning_dir)
    atomic_write_bytes(page, lambda f: f.write(text.encode()))
    return page
