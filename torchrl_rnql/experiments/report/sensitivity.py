"""The L x N0 sensitivity of the two starts (LSQI, eq. 13, against OS-ELM's original), from records.

A record is one trial: ``{"init": "lsqi" | "original", "num_hidden": L, "init_samples": N0, "seed",
"converged": bool, "train_steps", "failure": "" | "init" | "numerical"}``. The table's rows are
the values of L in the records, its columns the values of N0 / L, each cell the converged trials of
each start (and the original start's failures to start).
"""
from __future__ import annotations

from fractions import Fraction

__all__ = ["sensitivity_table"]


def _ratio(r: dict) -> Fraction:
    return Fraction(int(r["init_samples"]), int(r["num_hidden"]))


def _multiple(q: Fraction) -> str:
    return f"{q.numerator} L" if q.denominator == 1 else (f"L/{q.denominator}" if q.numerator == 1 else f"{q} L")


def sensitivity_table(records: list[dict], command: str | None = None) -> str:
    """The markdown table of the study (rows L, columns N0 as multiples of L), with the command that
    produced it (``None``: the page says it was not recorded).

    A cell reads ``LSQI a/n vs original b/m``, with the original start's failures in brackets
    (``i`` could not initialise, ``u`` lost P's positive definiteness); a dash where no trial ran.
    """
    Ls = sorted({int(r["num_hidden"]) for r in records})
    ratios = sorted({_ratio(r) for r in records})
    lines = ["| L | " + " | ".join(f"N0 = {_multiple(q)}" for q in ratios) + " |", "|---|" + "---|" * len(ratios)]
    for L in Ls:
        cells = []
        for q in ratios:
            parts = []
            for init, name in (("lsqi", "LSQI"), ("original", "original")):
                sub = [r for r in records if r["init"] == init and int(r["num_hidden"]) == L and _ratio(r) == q]
                if not sub:
                    parts.append(f"{name} –")
                    continue
                text = f"{name} {sum(bool(r['converged']) for r in sub)}/{len(sub)}"
                fails = [f"{n} {what}" for what, key in (("i", "init"), ("u", "numerical"))
                         if (n := sum(r.get("failure", "") == key for r in sub))]
                parts.append(text + (f" ({', '.join(fails)})" if fails else ""))
            cells.append(" vs ".join(parts))
        lines.append(f"| {L} | " + " | ".join(cells) + " |")
    made = f"Produced by `{command}`." if command else "The command that produced these records was not recorded."
    return ("Converged trials of each start (LSQI vs the original OS-ELM start) for L hidden nodes and N0 "
            "initial samples; in brackets, the original start's trials that could not initialise (i) or lost "
            f"P's positive definiteness (u). {made}\n\n" + "\n".join(lines))
