"""The suite's v2 protocol (issue 22), fixed before any v2 run: its seeds, evaluation, peers and targets.

:func:`section` is the "Suite v2 protocol" section of docs/benchmarks.md (``rnql-bench report`` writes
it near the top of the page, above the history tables of the v1 protocol). The numbers in it come from
the constants here and in :mod:`torchrl_rnql.bench.tasks`, so the page and the code cannot drift.
"""
from __future__ import annotations

from torchrl_rnql.bench.gym_runs import EVAL_SEED_BASE, EVAL_SEED_BLOCK, FINAL_SEED_OFFSET, reset_seeds
from torchrl_rnql.bench.tasks import (EVAL_EPISODES, FINAL_EPISODES, GYM_TASKS, OUR_FRAMES_V2, PPO_FRAME_CAP, THRESHOLDS,
                                      ZOO_COMMIT, ZOO_DQN, ZOO_PPO, default_frames, zoo_url)

REPORTED_SEEDS = tuple(range(2000, 2020))
"""The v2 reported seeds: never run or looked at before the v2 runs."""
TUNING_SEEDS = tuple(range(1000, 1010))
"""The v2 tuning seeds: every choice is made on these."""
TARGETS = (  # (task, runs of 20 solved, rnql-robust's budget in frames or None: the stop rule)
    *((t, need, OUR_FRAMES_V2[t]) for t, need in (("CartPole-v1", 19), ("Acrobot-v1", 18), ("MountainCar-v0", 16),
                                                  ("LunarLander-v3", 16))),
    ("RNQL/Avoidance-v0", 20, None),
)


def eval_reset_seeds(seed: int) -> list[int]:
    """The reset seeds of every in-training evaluation of run ``seed`` (the same ones each time)."""
    return reset_seeds(seed)


def final_reset_seeds(seed: int) -> list[int]:
    """The reset seeds of run ``seed``'s held-out final score (``gym_runs.final_score``)."""
    return reset_seeds(seed, FINAL_EPISODES, FINAL_SEED_OFFSET)


def _budgets(algo: str, zoo: dict) -> str:
    out = []
    for t in GYM_TASKS:
        n, zoo_n = default_frames(t, algo), zoo[t]["n_timesteps"]
        out.append(f"{t} {n:,}" + (f" (capped from {zoo_n:,})" if n < zoo_n else ""))
    return ", ".join(out)


def section(v2_records: int = 0) -> list[str]:
    """The markdown lines of the page's "Suite v2 protocol" section (``v2_records``: how many the page has)."""
    lo, hi = REPORTED_SEEDS[0], REPORTED_SEEDS[-1]
    thresholds = ", ".join(f"{t} {THRESHOLDS[t]:g}" for t in GYM_TASKS)
    targets = "; ".join(f"{t}: {need}/20 " + (f"at >= {THRESHOLDS[t]:g} within {cap // 1000}k frames" if cap else
                                               "under the honest stop rule (all starts, a stall is a failure)")
                        for t, need, cap in TARGETS)
    commit = ZOO_COMMIT[:7]
    return [
        "## Suite v2 protocol", "",
        "**The protocol the suite's v2 records follow, written before any v2 run (issue 22).** "
        + ("No v2 record exists yet: every" if not v2_records else
           f"The {v2_records} v2 records are in \"Suite v2 results\" below; every other")
        + " table and target below this section is *history*, made under the old (v1) "
        "protocol (reported seeds 0-19, a run stopped at its first solve, solved judged by the in-training "
        "evaluation, sb3-dqn with the June 2020 settings of zoo commit 019107e).", "",
        f"- **Seeds.** Reported: {lo}-{hi} ({len(REPORTED_SEEDS)} per cell), never run or looked at before. "
        f"Tuning: {TUNING_SEEDS[0]}-{TUNING_SEEDS[-1]}. Nothing is decided on a reported seed: every "
        "configuration, option, budget and rule is fixed here or chosen from the tuning seeds' records "
        "before a reported run starts.",
        "- **Final performance first.** Every algorithm trains its full budget: no stop at a solve. "
        f"*Score* = the greedy mean return over {FINAL_EPISODES} held-out episodes at the end of training "
        f"(`gym_runs.final_score`); *solved* = score >= the task's threshold (gymnasium's `reward_threshold`: "
        f"{thresholds}).",
        "- **The preset has no per-task constant.** Under v2 rnql-robust's input scale is `\"auto\"`: each "
        "observation entry divided by its space bound where the observation space bounds it, by its largest "
        "|x| over the learner's first frames (those of its first refit) where not (docs/robust.md, \"Input "
        "scales without a table\", chosen there on the tuning seeds). The per-task table `INPUT_SCALES` is an "
        "ablation (`--robust input_scale=[...]`).",
        f"- **Evaluation reset seeds.** Run seed s owns the reset seeds {EVAL_SEED_BASE} + {EVAL_SEED_BLOCK} s + "
        f"0..{EVAL_SEED_BLOCK - 1}. In-training evaluations ({EVAL_EPISODES} episodes every `--eval_every` "
        f"frames, `gym_runs.greedy_mean`, as in v1): offsets 0..{EVAL_EPISODES - 1}, the same ten at every "
        f"evaluation of a run. Held-out final score: offsets {FINAL_SEED_OFFSET}..{FINAL_SEED_OFFSET + FINAL_EPISODES - 1} "
        f"(`gym_runs.final_score`). So the held-out seeds are disjoint from the in-training seeds of every "
        f"run (seed {lo}: in-training {eval_reset_seeds(lo)[0]}-{eval_reset_seeds(lo)[-1]}, held-out "
        f"{final_reset_seeds(lo)[0]}-{final_reset_seeds(lo)[-1]}). Training environments are seeded with the "
        "run seed (plus the copy index in a vector of environments), below 10,000, outside every block.",
        "- **Beside the score** (`records.curve_metrics`, one function for every runner). The *learning curve* "
        "is the in-training evaluations (10 episodes each) at every multiple of `--eval_every` frames up to the "
        "budget, and at the end of training where the budget is not a multiple. *Frames to threshold*: the frame "
        "of the first evaluation at or above the threshold (none if no evaluation reached it). *AUC* (area under "
        "the learning curve): the arithmetic mean of the curve's greedy means, in the task's return (evaluations "
        "evenly spaced: the area under the curve held at each evaluation's value over the frames up to it, "
        "divided by the frames). *Stays solved*: the share of the evaluations strictly after the first hit that "
        "are still at or above the threshold (1 = never fell back, 0 = never again); none if never hit, or if "
        "the first hit is the last evaluation.",
        "- **Wall time.** Each run alone (one process on the machine), one thread, training only "
        "(evaluations and the final score excluded): the record's `wall_s`; for rnql, rnql-robust, bpql and dqn "
        "a run alone is a batch of one (`--alone`). Algorithms that run their seeds as a batch of learners also "
        "get a *batched wall per run* column: a batch of N learners, each trained to the full budget, takes "
        "the batch's training wall / N (`batched_wall_per_run_s`; the batch in `batch`).",
        "- **Running it.** `rnql-bench run --protocol v2` (gym tasks; `--alone` for the runs alone). A v2 record "
        "has `protocol: \"v2\"`, `final_score`, `solved` (by the final score), `frames_to_threshold`, `auc`, "
        "`stays_solved`, `alone`, `batch` and `batched_wall_per_run_s`; `frames_to_solve` and "
        "`final_greedy_return` keep their v1 meaning (the first evaluation at the threshold, the last one). A "
        "seed's v1, v2 batched and v2 alone runs are distinct records (`records.key`).",
        f"- **Peers.** SB3 DQN: rl-baselines3-zoo's current `dqn.yml` ([{commit}]({zoo_url()})), the zoo's "
        f"budget ({_budgets('sb3-dqn', ZOO_DQN)}), the commit in each record's `options.zoo_commit`. SB3 PPO: "
        f"the zoo's `ppo.yml` ([{commit}]({zoo_url(algo='ppo')})), budget the zoo's up to "
        f"{PPO_FRAME_CAP // 1000}k ({_budgets('sb3-ppo', ZOO_PPO)}; a capped run records "
        "`options.budget_capped_from`). TorchRL DQN, tuned with the same budget as rnql-robust. The "
        "paper's RNQL and BPQL.",
        "- **Tuning.** Every tuned algorithm gets the same tuning budget (configurations x tuning seeds) and "
        "the same objective on every task: the number of tuning seeds solved by the final score, then the "
        "mean final score (the objective is this protocol's choice: the issue fixes only that it is one for "
        "all). The SB3 peers take the zoo's tuned settings as they are.",
        f"- **Targets** (rnql-robust, {len(REPORTED_SEEDS)} reported seeds, trained for the stated budget, "
        f"solved by the final score): {targets}. And on every task a success rate >= every peer's with <= half "
        "their frames and <= a third of their wall time alone.", "",
    ]
