"""The results page of a reproduction run (docs/results.md), and the record of the run's environment.

The page is generated, never edited by hand: the tables of :mod:`~torchrl_rnql.experiments.report.tables`,
the verdicts of :mod:`~torchrl_rnql.experiments.report.verdicts`, the figures' links, and what produced it.
"""
from __future__ import annotations

import os
import pathlib
import platform
import subprocess

import numpy as np

from torchrl_rnql.experiments.protocol import GOAL_ALGOS, Protocol
from torchrl_rnql.experiments.report.tables import goal_steps_table, moving_time_table, navigation_start_table, \
    navigation_table, training_table
from torchrl_rnql.experiments.report.verdicts import verdicts, yes

__all__ = ["environment_record", "git_commit", "render_results", "write_results"]


def git_commit(cwd=None) -> str:
    """The short commit of the git repository around ``cwd`` (default: the current directory), or "unknown".

    "unknown" outside a git repository, or where git is not installed.
    """
    try:
        proc = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=cwd, capture_output=True, text=True,
                              check=False, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (proc.stdout.strip() if proc.returncode == 0 else "") or "unknown"


def environment_record() -> dict:
    """The versions, the CPU, and the git commit of the current directory ("unknown" outside a repository)."""
    import gymnasium
    import pymunk
    import tensordict
    import torch
    import torchrl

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
                numpy=np.__version__, cpu=cpu, cores=os.cpu_count(), commit=git_commit())


def render_results(results: list[dict], nav_rows: list[dict], proto: Protocol, *, command: str, wall_s: float,
                   env: dict, figures: list[str], fig_rel: str) -> str:
    """The results page: the tables, the paper's claims with verdicts, and the run's record.

    ``env`` is :func:`environment_record`'s, with ``run_commit`` the commit that ran the trials if the
    page is re-rendered from saved trials; ``figures`` are file names in ``fig_rel`` (relative to the page).
    """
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

Protocol (the paper's Tables 2-5; our decisions where the paper is silent, see docs/experiments.md):
L = {proto.num_hidden} sigmoid nodes, N0 = 100, LSQI alpha = 1, eta = 1, gamma = 0.9, Boltzmann T0 = 1 decaying by 0.999 per step to 0.02,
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
- Fewer training steps than BPQL, RNQL as in the paper (shared P): {yes(v['avoidance_steps_rnql'])} ({v['avoidance_steps_rnql'][1]}).
- Fewer training steps than BPQL, RNQL per-action P: {yes(v['avoidance_steps_rnql-pa'])} ({v['avoidance_steps_rnql-pa'][1]}).
- Less training time, shared P: {yes(v['avoidance_time_rnql'])} ({v['avoidance_time_rnql'][1]}); per-action P: {yes(v['avoidance_time_rnql-pa'])} ({v['avoidance_time_rnql-pa'][1]}).

Paper: RNQL moves 50,000 s in the complex world and the maze; BPQL 6,380 s and 9,157 s.
- RNQL generalises to every run at the cap, shared P: {yes(v['generalisation_rnql'])} ({v['generalisation_rnql'][1]}); per-action P: {yes(v['generalisation_rnql-pa'])} ({v['generalisation_rnql-pa'][1]}).

## Table 3: LSQI vs the original OS-ELM initialisation (per-action P)

{training_table(results, "avoidance", ["rnql-pa", "rnql-pa-original"])}

{moving_time_table(results, ["rnql-pa", "rnql-pa-original"], proto.success_steps)}

Paper: the LSQI start "has faster convergence speed with the lesser training steps and training time".
- {yes(v['lsqi_faster'])} ({v['lsqi_faster'][1]}).

## Table 4: goal-seeking training from (49, 52, 0)

{training_table(results, "goal_seeking", GOAL_ALGOS)}

Paper: "the lesser training steps and training time are required by the RNQL algorithm".
- Shared P: {yes(v['goal_steps_rnql'])} ({v['goal_steps_rnql'][1]}); per-action P: {yes(v['goal_steps_rnql-pa'])} ({v['goal_steps_rnql-pa'][1]}).

## Table 5: moving steps to the goal from the verification starts

Mean steps over the trials that reached the goal (how many did, in brackets); `train` is (49, 52, 0),
`test_1`..`test_4` are (41, 38, 0), (248, 157, 0), (106, 147, 90°), (97, 108, 180°).

{goal_steps_table(results, GOAL_ALGOS)}

Paper: RNQL needs fewer moving steps than BPQL from every start (means over the trials that reached
the goal).
- Shared P: {yes(v['goal_moving_rnql'])} ({v['goal_moving_rnql'][1]}).
- Per-action P: {yes(v['goal_moving_rnql-pa'])} ({v['goal_moving_rnql-pa'][1]}).

## Combined navigation (switching function, eq. 9)

Each trial's own avoidance and goal-seeking modules, from the 4 starts of each world (cap
{proto.nav_steps:,} steps):

{navigation_table(nav_rows)}

Per start, RNQL (per-action P):

{navigation_start_table(nav_rows, "rnql-pa")}

Per start, BPQL:

{navigation_start_table(nav_rows, "bpql")}

Paper: "RNQL reaches every goal in every world; BPQL only in the simple world".
- RNQL per-action P reaches every goal: {yes(v['nav_all_rnql-pa'])} ({v['nav_all_rnql-pa'][1]}); shared P: {yes(v['nav_all_rnql'])} ({v['nav_all_rnql'][1]}).
- BPQL succeeds in the simple world only: {yes(v['nav_bpql_simple_only'])} ({v['nav_bpql_simple_only'][1]}).

## Figures

""" + "\n".join(f"![{f}]({fig_rel}/{f})" for f in figures) + "\n"
    return text


def write_results(path, results: list[dict], nav_rows: list[dict], proto: Protocol, *, command: str, wall_s: float,
                  env: dict, figures: list[str], fig_rel: str) -> str:
    """Render the results page (:func:`render_results`) and write it to ``path`` atomically; returns its text."""
    text = render_results(results, nav_rows, proto, command=command, wall_s=wall_s, env=env, figures=figures,
                          fig_rel=fig_rel)
    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

    atomic_write_bytes(pathlib.Path(path), lambda f: f.write(text.encode("utf-8")))
    return text
