"""The results page of a reproduction run (docs/results.md), rendered from its records folder only.

The page is generated, never edited by hand: every number and setting on it comes from the records
(:mod:`~torchrl_rnql.experiments.report.records`: run.json, trials.jsonl, navigation.json and the
optional tuning and sensitivity records); the template holds prose only. It holds nothing about the
rendering itself (no date, no commit of the renderer), so that rendering the same records again gives
the same bytes.
"""
from __future__ import annotations

import json
import os
import pathlib
import platform

from torchrl_rnql.experiments.protocol import GOAL_TEST_STARTS, NAV_STARTS
from torchrl_rnql.experiments.report.records import Records
from torchrl_rnql.experiments.report.tables import algos_in, goal_steps_table, label, moving_time_table, \
    navigation_start_table, navigation_table, training_table
from torchrl_rnql.experiments.report.verdicts import verdicts, yes

__all__ = ["environment_record", "render_page", "write_page"]

_PRESENTATION = ("progress", "tensorboard", "checkpoint_every")  # how a run is shown or saved, not what it computes
TABLE3 = ["rnql-pa", "rnql-pa-original"]
"""Table 3's pair: LSQI against the original OS-ELM start (the rest of the avoidance algorithms are Table 2's)."""


def environment_record() -> dict:
    """The versions of the libraries a run computes with, the CPU and its core count."""
    import gymnasium
    import numpy as np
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
                numpy=np.__version__, cpu=cpu, cores=os.cpu_count())


def _v(value) -> str:
    return f"`{json.dumps(value)}`"


def _protocol(run: dict) -> str:
    """The settings paragraph, from run.json: the budgets, every unit's configuration, the rules."""
    proto, units, docs, rules = run["protocol"], run["units"], run.get("config_docs", {}), run.get("rules", {})
    keys = sorted({k for u in units for k in u["config"]} - set(_PRESENTATION))
    same = [k for k in keys if all(u["config"].get(k) == units[0]["config"].get(k) for u in units)]
    varying = [k for k in keys if k not in same]
    per_seed = [f"{u['kind']}/{u['algo']}" for u in units if "configs_by_seed" in u]
    lines = [f"{proto['trials']} trials per algorithm and task, seeds 0-{proto['trials'] - 1} (a seed fixes "
             "the hidden weights, the exploration and the environment). Each unit (task, algorithm) trains "
             "with the configuration below, as `run.json` records it (`units`)."
             + (f" These units' seeds differ in more than the seed: {', '.join(per_seed)} (`configs_by_seed`)."
                if per_seed else ""), "", "Settings every unit shares:", ""]
    lines += [f"- `{k}` = {_v(units[0]['config'][k])}" + (f": {docs[k]}" if k in docs else "") for k in same]
    if varying:
        lines += ["", "Settings that differ between units:", "",
                  "| task | algorithm | " + " | ".join(f"`{k}`" for k in varying) + " |",
                  "|---|---|" + "---|" * len(varying)]
        lines += [f"| {u['kind']} | {u['label']} | " + " | ".join(_v(u["config"].get(k)) for k in varying) + " |"
                  for u in units]
        lines += [""] + [f"- `{k}`: {docs[k]}" for k in varying if k in docs]
    tasks = rules.get("tasks", {})
    lines += ["", "Training stops at the first greedy check (every `check_every` learning steps) that passes "
              "the task's stop rule, or gives up after `max_train_steps` learning steps (not converged). "
              "Training time counts collection and learning, not the checks."]
    for kind, t in sorted(tasks.items()):
        rule = ("`success_steps` greedy steps without a collision" + (" or a stall" if t.get("stall_rule") else "")
                if kind == "avoidance" else "the goal reached within `success_steps` greedy steps"
                + (" (a stall ends the run first, as a failure)" if t.get("stall_rule") else ""))
        modes = {u["config"].get("check_starts", "first") for u in units if u["kind"] == kind}
        every = t.get("check_starts_all") or [t["check_start"]]
        if modes == {"all"} and len(every) > 1:
            starts = (", ".join(f"`{s}`" for s in every) + " (`check_starts` = \"all\": every run must pass; "
                      "the runs advance in lockstep and the check stops at the first failing step)")
        else:
            starts = f"`{t['check_start']}`" + (f" (`check_starts` per unit: {sorted(modes)})" if len(modes) > 1 else "")
        lines.append(f"- {kind}: `{t['env_id']}` in `{t['default_world']}`, training from `{t['train_start']}`, "
                     f"checks from {starts}; passes with {rule}"
                     + (f"; environment options {_v(t['env_kwargs'])}" if t.get("env_kwargs") else "") + ".")
    stall = rules.get("stall")
    if stall:
        lines += ["", "A greedy run with the stall rule (`StallDetector`: the avoidance and goal-seeking checks and "
                  "tests, and the combined-navigation runs where the records carry `stalled`) also ends, as a "
                  "stall, when the robot's "
                  "net displacement over the last " + f"{stall.get('window')} steps is under "
                  f"{stall.get('min_displacement')} map units (it spins on the spot)."]
        if stall.get("orbit_window"):
            lines[-1] += (f" It also ends, as a stall named `orbit` in the records, when the positions sampled every "
                          f"{stall.get('sample_every')} steps over the last {stall.get('orbit_window')} steps have a "
                          f"radius of gyration under {stall.get('min_spread')} map units (it keeps to a small loop).")
    env = rules.get("environment_defaults")
    if env:
        lines += ["", "Environment options (`RobotEnv`'s defaults, which a task's options override; "
                  "`forward_reward` is the avoidance reward's forward term): "
                  + ", ".join(f"`{k}` = {_v(val)}" for k, val in sorted(env.items())) + "."]
    lines += ["", f"Tests of the trained modules: avoidance from each world's {len(NAV_STARTS)} starts, capped "
              f"at {proto['success_steps']:,} steps; goal seeking from the training start and the {len(GOAL_TEST_STARTS)} "
              f"verification starts, capped at {proto['goal_check_steps']:,}; combined navigation capped at "
              f"{proto['nav_steps']:,}."]
    return "\n".join(lines)


def _tuning(tuning: dict | None, trials: int) -> str:
    if not tuning:
        return ""
    budget, seeds = tuning.get("budget", {}), tuning.get("seeds", [])
    overlap = sorted(set(seeds) & set(range(trials)))
    apart = (f"of which {', '.join(map(str, overlap))} are also seeds of the trials above" if overlap
             else "none of them a seed of the trials above")
    lines = ["## Tuning", "",
             f"Each algorithm's settings were chosen by a search before the run: {budget.get('configs', '–')} "
             f"configurations x {budget.get('seeds', '–')} seeds each, on the tuning seeds "
             f"{', '.join(str(s) for s in seeds)} ({apart})."
             f" Selection score: {tuning.get('score', 'not recorded')}.", "",
             "| algorithm | search space | configurations tried | chosen | its score |", "|---|---|---|---|---|"]
    for algo, t in tuning.get("algos", {}).items():
        space = "; ".join(f"`{k}` in {_v(v)}" for k, v in t.get("space", {}).items())
        chosen = ", ".join(f"`{k}` = {_v(v)}" for k, v in t.get("chosen", {}).items())
        lines.append(f"| {label(algo)} | {space} | {t.get('configs_tried', '–')} | {chosen} | "
                     f"{t.get('chosen_score', '–')} |")
    return "\n".join(lines) + "\n\n"


def render_page(rec: Records, *, figures: list[tuple[str, str]], fig_rel: str, records_rel: str) -> str:
    """The results page of the records ``rec``.

    ``figures``: ``(file name, caption)`` pairs in ``fig_rel`` (relative to the page); ``records_rel``:
    the records folder relative to the page (named on it).
    """
    from torchrl_rnql.experiments.report.sensitivity import sensitivity_table

    run, results, nav = rec.run, rec.trials, rec.navigation
    proto, env, quick = run["protocol"], run["environment"], run.get("quick", False)
    cap, v = proto["success_steps"], verdicts(results, nav, proto["success_steps"])

    def claims(*items):
        if quick:
            return "- A smoke run: no claim is judged."
        return "\n".join(f"- {text}: {yes(v[key])} ({v[key][1]})." for key, text in items if key in v)

    av = algos_in(results, "avoidance")
    goal = algos_in(results, "goal_seeking")
    table2 = [a for a in av if a not in TABLE3[1:]]
    table3 = [a for a in TABLE3 if a in av]
    banner = ("> **Smoke run (`--quick`)**: few trials and small caps. It checks that the pipeline runs; its "
              "numbers say nothing about the paper's claims, and none is judged.\n\n") if quick else ""
    commit = f"`{run['commit']}`" + (" (dirty tree: tracked files were modified)" if run.get("dirty") else "")
    text = f"""{banner}# Results: the paper's experiments reproduced

Produced by `{run['command']}` in {run['wall_s'] / 60:.1f} minutes of wall time ({env['cores']} cores,
{env['cpu']}), commit {commit}. Python {env['python']}, torch {env['torch']}, torchrl {env['torchrl']},
tensordict {env['tensordict']}, gymnasium {env['gymnasium']}, pymunk {env['pymunk']}, numpy {env['numpy']}.
Every number and setting below is rendered from that run's records (`{records_rel}/run.json`,
`{records_rel}/trials.jsonl`, `{records_rel}/navigation.json`); nothing is edited by hand. The paper's
own numbers for Tables 2-5 are lost; its claims are quoted from its text.

## Protocol

{_protocol(run)}

{_tuning(rec.tuning, proto['trials'])}## Table 2: avoidance training

{training_table(results, "avoidance", table2)}

The learners of a unit train as one batch (docs/batched.md), so a trial's training time is the batch's
wall time until that learner converged: it counts the whole batch's steps, and the other worker ran
another unit meanwhile. Compare the time columns of two algorithms with that in mind; the step
columns do not depend on it.

Collision-free moving time of the trained policies (each trial from each world's starts); how each
run ended: ran to the cap, collision or stall:

{moving_time_table(results, table2, cap)}

Paper: "the training steps in the RNQL are much lesser than those of BPQL" and "the training time of
RNQL is much lesser"; both move 50,000 s in the training world.
{claims(("avoidance_steps_rnql", "Fewer training steps than BPQL, RNQL as in the paper (shared P)"),
        ("avoidance_steps_rnql-pa", "Fewer training steps than BPQL, RNQL per-action P"),
        ("avoidance_time_rnql", "Less training time than BPQL, shared P"),
        ("avoidance_time_rnql-pa", "Less training time than BPQL, per-action P"))}

Paper: RNQL moves 50,000 s in the complex world and the maze; BPQL 6,380 s and 9,157 s.
{claims(("generalisation_rnql", "RNQL (shared P) runs to the cap in every test of the unseen worlds"),
        ("generalisation_rnql-pa", "RNQL (per-action P) runs to the cap in every test of the unseen worlds"))}

## Table 3: LSQI vs the original OS-ELM initialisation

{training_table(results, "avoidance", table3)}

{moving_time_table(results, table3, cap)}

Paper: the LSQI start "has faster convergence speed with the lesser training steps and training time".
{claims(("lsqi_faster", "Fewer training steps and less training time with LSQI"))}

## Table 4: goal-seeking training

{training_table(results, "goal_seeking", goal)}

Paper: "the lesser training steps and training time are required by the RNQL algorithm".
{claims(("goal_steps_rnql", "Fewer steps and less time than BPQL, shared P"),
        ("goal_steps_rnql-pa", "Fewer steps and less time than BPQL, per-action P"))}

## Table 5: moving steps to the goal from the verification starts

The mean steps over the trials whose greedy run reached the goal, then how every trial's run ended;
`train` is the training start, `test_1`..`test_4` the paper's four verification starts.

{goal_steps_table(results, goal, proto['goal_check_steps'])}

Paper: RNQL needs fewer moving steps than BPQL from every start.
{claims(("goal_moving_rnql", "Shared P"), ("goal_moving_rnql-pa", "Per-action P"))}

## Combined navigation (switching function, eq. 9)

Each trial's own avoidance and goal-seeking modules, from each world's starts:

{navigation_table(nav, proto['nav_steps'])}

""" + "".join(f"Per start, {label(a)}:\n\n{navigation_start_table(nav, a, proto['nav_steps'])}\n\n"
              for a in algos_in(nav)) + f"""Paper: "RNQL reaches every goal in every world; BPQL only in the simple world".
{claims(("nav_all_rnql-pa", "RNQL per-action P reaches every goal"), ("nav_all_rnql", "RNQL shared P reaches every goal"),
        ("nav_bpql_simple_only", "BPQL succeeds in the simple world only"))}

"""
    if rec.sensitivity:
        command = (rec.sensitivity_meta or {}).get("command")
        text += f"## Sensitivity of the two starts to L and N0\n\n{sensitivity_table(rec.sensitivity, command)}\n\n"
    text += "## Figures\n\n" + "".join(f"![{caption}]({fig_rel}/{name})\n\n" for name, caption in figures)
    return text.rstrip("\n") + "\n"


def write_page(path, rec: Records, *, figures: list[tuple[str, str]], fig_rel: str, records_rel: str) -> str:
    """Render the page (:func:`render_page`) and write it to ``path`` atomically; returns its text."""
    from torchrl_rnql.experiments.checkpoints import atomic_write_bytes

    text = render_page(rec, figures=figures, fig_rel=fig_rel, records_rel=records_rel)
    atomic_write_bytes(pathlib.Path(path), lambda f: f.write(text.encode("utf-8")))
    return text
