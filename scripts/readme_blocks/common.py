"""Helpers every block renderer shares: method labels and order, wall times, targets met or missed, the
success grid of a sweep folder, ratio cells, and the Makefile target of a results folder."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[2]


def method_label(method: str) -> str:
    """A method's row name, as the sweep's own tables spell it."""
    from membot.evaluation.report import label

    return label(method)


def in_method_order(methods) -> list[str]:
    """The methods present, in the sweep's own order (membot.evaluation.methods.METHODS)."""
    from membot.evaluation.methods import METHODS

    present = set(methods)
    return [m for m in METHODS if m in present] + sorted(present - set(METHODS))


def wall_text(meta: dict) -> str:
    seconds = meta.get("wall_time_s")
    if seconds is None:
        return "wall time not recorded by the run that made it"
    text = f"{seconds / 60:.1f} min" if seconds >= 60 else f"{seconds:.0f} s"
    reused, cells = len(meta.get("reused_checkpoints") or []), meta.get("reused_cells") or 0
    if reused or cells:  # the time covers only what this run did
        text += f" for what was new; {reused} checkpoints and {cells} cells came from an earlier run"
    return text


def met_text(value: float, target: float, fmt: str) -> str:
    gap = value - target
    return (f"met ({value:{fmt}} against {target:g})" if gap >= 0
            else f"missed by {-gap:{fmt}} ({value:{fmt}} against {target:g})")


def retention_met_text(row: dict, key: str, target: float) -> str:
    """``met_text`` for a retention, with its 95% interval where the row has one and whether the target lies inside it
    (then the verdict, read off the point estimate as the rule says, is not a result at this sample size)."""
    text = met_text(row[key], target, ".3f")
    interval = row.get(f"{key}_interval")
    if not interval:
        return text
    inside = interval[0] <= target <= interval[1]
    return (text + f" [95% interval {interval[0]:.3f}-{interval[1]:.3f}"
            + (", which holds the target]" if inside else "]"))


def success_grid(folder: Path) -> tuple[str, dict, float]:
    """Methods x tasks of a sweep at p = 1.0 [Wilson 95%] / iid p / burst p, its summary.json, and p. Where the
    episodes pool several training seeds, each figure carries its std over those runs (+-)."""
    from membot.evaluation.report import success_intervals, summarize

    meta = json.loads((folder / "summary.json").read_text())
    records = pd.read_csv(folder / "episodes.csv")
    cells = success_intervals(records).set_index(["method", "task", "mode", "p"])
    several = "train_seed" in records.columns and records["train_seed"].nunique() > 1
    spread = summarize(records).set_index(["method", "task", "mode", "p"])["success_std"] if several else None
    scale = meta["scale"]
    p = min(scale["obs_probs"])
    tasks = scale["tasks"]
    lines = ["| method | " + " | ".join(t.removesuffix("-v3") for t in tasks) + " |", "|---|" + "---|" * len(tasks)]

    def sd(key: tuple) -> str:
        return f" ±{spread.loc[key]:.0f}" if several else ""

    for method in in_method_order(scale["methods"]):
        row = []
        for t in tasks:
            clean = cells.loc[(method, t, "iid", 1.0)]
            row.append(f"{clean['success']:.0f} [{clean['success_low']:.0f}-{clean['success_high']:.0f}]"
                       f"{sd((method, t, 'iid', 1.0))} / " + " / ".join(
                           f"{cells.loc[(method, t, mode, p), 'success']:.0f}{sd((method, t, mode, p))}"
                           for mode in ("iid", "burst")))
        lines.append(f"| {method_label(method)} | " + " | ".join(row) + " |")
    return "\n".join(lines), meta, p


def make_target(folder: str) -> str:
    """The Makefile target that writes ``results/eval_dropout/<folder>``: its name with dashes."""
    return "results-" + folder.replace("_", "-")


def ratio_cell(r: float | None) -> str:
    """A sample-efficiency ratio, bold where it meets the 2x target."""
    if not r:
        return "n/a"
    text = f"{r:.1f}x" if r >= 0.1 else f"{r:.2f}x"
    return f"**{text}**" if r >= 2 else text
