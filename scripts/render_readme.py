"""Render the README's (and the result pages' in docs/) result tables from the files in results/, so that no figure
in them is typed by hand.

    python scripts/render_readme.py            # rewrite the generated blocks of every such file (make readme)
    python scripts/render_readme.py --check    # exit 1 if a block differs from what results/ says (a test runs it)

A generated block sits between ``<!-- generated:NAME -->`` and ``<!-- /generated:NAME -->``; NAME picks the
renderer below. Text outside the blocks is left alone.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import re
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
BLOCK = re.compile(r"(<!-- generated:(?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /generated:(?P=name) -->)", re.S)


def _label(method: str) -> str:
    from membot.evaluation.report import label

    return label(method)


def _ordered(methods) -> list[str]:
    """The methods present, in the sweep's own order (membot.evaluation.methods.METHODS)."""
    from membot.evaluation.methods import METHODS

    present = set(methods)
    return [m for m in METHODS if m in present] + sorted(present - set(METHODS))


def _wall(meta: dict) -> str:
    seconds = meta.get("wall_time_s")
    if seconds is None:
        return "wall time not recorded by the run that made it"
    text = f"{seconds / 60:.1f} min" if seconds >= 60 else f"{seconds:.0f} s"
    reused, cells = len(meta.get("reused_checkpoints") or []), meta.get("reused_cells") or 0
    if reused or cells:  # the time covers only what this run did
        text += f" for what was new; {reused} checkpoints and {cells} cells came from an earlier run"
    return text


def demo(results: Path) -> str:
    """`make demo`'s table: success with Wilson intervals, from the committed demo run."""
    folder = results / "demo"
    meta = json.loads((folder / "summary.json").read_text())
    text = (folder / "table_intervals.md").read_text()
    tables = text[text.index("| task |"):].strip()
    return (f"{tables}\n\n`{meta['command']}` ({_wall(meta)}, {meta['machine']['cores']} cores; "
            f"[results/demo/](results/demo/))\n")


def headline(results: Path) -> str:
    """The standard-protocol sweep: success at p = 0.5 / 1.0 per task, retention at 0.5 as its minimum over tasks."""
    folder = results / "eval_dropout" / "standard"
    meta = json.loads((folder / "summary.json").read_text())
    s = pd.read_csv(folder / "summary.csv")
    s = s[s["mode"] == "iid"]
    tasks = sorted(s["task"].unique())
    lines = ["| method | " + " | ".join(t.removesuffix("-v3") for t in tasks)
             + " | retention at p=0.5: min over tasks (mean) |", "|---|" + "---|" * (len(tasks) + 1)]
    for method in _ordered(s["method"]):
        cells = []
        for task in tasks:
            c = s[(s["method"] == method) & (s["task"] == task)].set_index("p")["success_mean"]
            cells.append(f"{c.loc[0.5]:.0f} / {c.loc[1.0]:.0f}")
        ret = s[(s["method"] == method) & np.isclose(s["p"], 0.5)]["success_retention_mean"]
        lines.append(f"| {_label(method)} | " + " | ".join(cells) + f" | {ret.min():.2f} ({ret.mean():.2f}) |")
    scale = meta["scale"]
    membot = [m for m in _ordered(s["method"]) if m.startswith("membot")]
    half, full = s[np.isclose(s["p"], 0.5)], s[np.isclose(s["p"], 1.0)]
    worst_ret = {m: half[half["method"] == m]["success_retention_mean"].min() for m in membot}
    worst_full = {m: full[full["method"] == m].set_index("task")["success_mean"] for m in membot}
    ret_met = [m for m in membot if worst_ret[m] >= 0.9]
    full_met = [m for m in membot if worst_full[m].min() >= 95]
    best_ret = max(membot, key=lambda m: worst_ret[m])
    short = sorted({t for m in membot for t, v in worst_full[m].items() if v < 95})
    targets = (f"\n\nTargets, checked per task over the {len(membot)} MEMBOT variants: retention at p = 0.5 of at "
               f"least 0.9 on every task is met by {len(ret_met)} (best minimum: {worst_ret[best_ret]:.2f}, "
               f"{_label(best_ret)}); "
               f"success of at least 95% at p = 1.0 on every task is met by {len(full_met)}"
               + (f" (tasks below it for some variant: {', '.join(short)})" if short else "") + ".")
    return ("Success (%) at p = 0.5 / 1.0, iid dropout, standard protocol (150-step episodes), mean over "
            f"{len(scale['seeds'])} evaluation seeds x {scale['episodes']} episodes on held-out positions:\n\n"
            + "\n".join(lines) + f"\n\n`{meta['command']}` ({_wall(meta)}; "
            "[results/eval_dropout/standard/](results/eval_dropout/standard/))" + targets + "\n")


def _met(value: float, target: float, fmt: str) -> str:
    gap = value - target
    return (f"met ({value:{fmt}} against {target:g})" if gap >= 0
            else f"missed by {-gap:{fmt}} ({value:{fmt}} against {target:g})")


def _met_retention(row: dict, key: str, target: float) -> str:
    """``_met`` for a retention, with its 95% interval where the row has one and whether the target lies inside it
    (then the verdict, read off the point estimate as the rule says, is not a result at this sample size)."""
    text = _met(row[key], target, ".3f")
    interval = row.get(f"{key}_interval")
    if not interval:
        return text
    inside = interval[0] <= target <= interval[1]
    return (text + f" [95% interval {interval[0]:.3f}-{interval[1]:.3f}"
            + (", which holds the target]" if inside else "]"))


def _tuned_row(scores: pd.DataFrame, method: str, tasks: list[str], cells: list[str]) -> str:
    """One method's row of a tuned table: its leading ``cells``, then p = 1.0 / iid / burst per task and the minima
    over tasks of success and of each retention."""
    part = scores.loc[method].loc[tasks]
    retention = {mode: (part[mode] / part["clean"]).where(part["clean"] > 0, 0.0) for mode in ("iid", "burst")}
    row = [f"{r.clean:.0f} / {r.iid:.0f} / {r.burst:.0f}" for r in part.itertuples()]
    return (f"| {_label(method)} | " + " | ".join([*cells, *row]) + f" | {part['clean'].min():.0f} | "
            f"{retention['iid'].min():.3f} | {retention['burst'].min():.3f} |")


def _tuned_note(method: str, target: dict) -> str:
    """A MEMBOT row's issue-16 targets, met or missed, as one line."""
    return (f"- {_label(method)}: success at p = 1.0 on every task {_met(target['min_success_1'], 95, '.0f')}; "
            f"iid retention {_met_retention(target, 'min_retention_iid', 0.9)}; burst retention "
            f"{_met_retention(target, 'min_retention_burst', 0.7)}; " + _no_worse(target) + _per_train_seed(target))


def tuned(results: Path, name: str = "tuned") -> str:
    """The tuned test-split run in ``results/eval_dropout/<name>``: per task success at p = 1.0 / 0.5 iid / 0.5 burst
    with each method's chosen settings, the per-task minima, and the issue's targets met or missed."""
    from membot.evaluation.report import success_intervals
    from membot.evaluation.tuning import MEMORYLESS, task_scores

    folder = results / "eval_dropout" / name
    link = f"results/eval_dropout/{name}"
    meta = json.loads((folder / "summary.json").read_text())
    sel = json.loads((folder / "selection.json").read_text())
    records = pd.read_csv(folder / "episodes.csv")
    cells = success_intervals(records).set_index(["method", "task", "mode", "p"])
    scale = meta["scale"]
    p = min(scale["obs_probs"])
    tasks = scale["tasks"]
    scores = task_scores(records, p).set_index(["method", "task"])
    lines = ["| method | settings (chosen on validation) | " + " | ".join(t.removesuffix("-v3") for t in tasks)
             + " | min p=1.0 | min retention iid | min retention burst |", "|---|---|" + "---|" * (len(tasks) + 3)]
    lines += [_tuned_row(scores, method, tasks, [sel["chosen"][method]]) for method in _ordered(sel["chosen"])]
    notes = [_tuned_note(method, r) for method, r in _targets(records, p, sel).items()]
    if "memoryless" in sel["chosen"] and "drawer-close-v3" in tasks:
        dc = cells.loc[("memoryless", "drawer-close-v3", "iid", 1.0)]
        notes.append(f"- Plain memoryless on drawer-close at p = 1.0: {dc['success']:.0f}% "
                     f"[{dc['success_low']:.0f}-{dc['success_high']:.0f}] (target 90, or an explanation: "
                     "[docs/evaluation-notes.md](docs/evaluation-notes.md)).")
    baselines = [m for m in MEMORYLESS if m in sel["chosen"]]
    episodes = sel["test_episodes_per_cell"]
    train_seeds = sel.get("train_seeds", [1000])
    runs = (f"{len(train_seeds)} training seeds x " if len(train_seeds) > 1 else "")
    return (f"Success (%) at p = 1.0 / iid p = {p} / burst p = {p} (L = {scale['burst_mean_outage']:g}) on the **test "
            f"split** (MT1 seed 1000 + s; {runs}{len(scale['seeds'])} seeds x {scale['episodes']} = {episodes} "
            f"episodes a cell{', pooled' if runs else ''}), standard protocol (150-step episodes). Each method's "
            "settings were chosen on the validation "
            f"split (seed 2000 + s) among the same {len(sel['candidates'])} candidates "
            f"([selection.md]({link}/selection.md)); retention is success(p) / success(1.0) per "
            f"task, and each column gives its minimum over tasks, not a mean. Memoryless rows: "
            f"{', '.join(_label(m) for m in baselines)}.\n\n" + "\n".join(lines)
            + f"\n\n`{meta['command']}` ({_wall(sel)}, validation runs included; "
            f"[{link}/]({link}/targets.md), Wilson intervals in "
            f"[table_intervals.md]({link}/table_intervals.md))\n\nTargets, per task:\n\n"
            + "\n".join(notes) + "\n")


# scale entries two tuned runs share when one's rows are set beside the other's on the same test cells
SAME_TEST_CELLS = ("protocol", "split", "tasks", "modes", "obs_probs", "burst_obs_probs", "burst_mean_outage", "seeds",
                   "episodes", "demo_episodes", "dataset_repo_id", "expert_aim")


def tuned_beside(results: Path, name: str, beside: str) -> str:
    """A tuned run of further MEMBOT rows (``results/eval_dropout/<name>``) set beside an earlier tuned run on the
    same test cells (``beside``): every row per task, and the new rows' targets, the "no worse" rule judged against
    the earlier run's memoryless rows."""
    from membot.evaluation.tuning import MEMORYLESS, targets, task_scores

    folders = {n: results / "eval_dropout" / n for n in (name, beside)}
    metas = {n: json.loads((f / "summary.json").read_text()) for n, f in folders.items()}
    sels = {n: json.loads((f / "selection.json").read_text()) for n, f in folders.items()}
    differ = [k for k in SAME_TEST_CELLS if metas[name]["scale"][k] != metas[beside]["scale"][k]]
    if sels[name].get("train_seeds") != sels[beside].get("train_seeds"):
        differ.append("train_seeds")
    if differ:
        raise ValueError(f"{name} and {beside} differ in {differ}: their rows are not on the same test cells")
    records = pd.concat([pd.read_csv(f / "episodes.csv") for f in folders.values()], ignore_index=True)
    scale = metas[name]["scale"]
    p, tasks = min(scale["obs_probs"]), scale["tasks"]
    scores = task_scores(records, p).set_index(["method", "task"])
    chosen = {**sels[beside]["chosen"], **sels[name]["chosen"]}
    own = list(sels[name]["chosen"])
    lines = ["| method | run | settings | " + " | ".join(t.removesuffix("-v3") for t in tasks)
             + " | min p=1.0 | min retention iid | min retention burst |", "|---|---|---|" + "---|" * (len(tasks) + 3)]
    lines += [_tuned_row(scores, method, tasks, [name if method in own else beside, chosen[method]])
              for method in own + _ordered([m for m in sels[beside]["chosen"] if m not in own])]
    notes = [_tuned_note(method, r) for method, r in targets(records, p, own).items()]
    baselines = [m for m in MEMORYLESS if m in chosen]
    link = f"results/eval_dropout/{name}"
    candidates = ", ".join(f"`{c}`" for c in sels[name]["candidates"])
    return (f"Success (%) at p = 1.0 / iid p = {p} / burst p = {p} (L = {scale['burst_mean_outage']:g}) on the **test "
            f"split**, the same cells as `{beside}` ({sels[name]['test_episodes_per_cell']} episodes a cell, "
            f"{len(sels[name].get('train_seeds', [1000]))} training seeds pooled). Rows of `{name}` trained with "
            f"{candidates} ([selection.md]({link}/selection.md) has its validation scores); the rows of `{beside}` "
            "with the settings its validation split chose. Retention is success(p) / success(1.0) per task, each "
            f"column its minimum over tasks. Memoryless rows: {', '.join(_label(m) for m in baselines)}.\n\n"
            + "\n".join(lines) + f"\n\n`{metas[name]['command']}` ({_wall(sels[name])}, validation runs included; "
            f"{metas[name]['machine']['cpu']}; `make {make_target(name)}`; [{link}/]({link}/targets.md))\n\n"
            "Targets, per task (the no-worse rule against the memoryless rows above):\n\n" + "\n".join(notes) + "\n")


def _targets(records: pd.DataFrame, p: float, sel: dict) -> dict:
    """The targets of a tuned run, computed from its episodes by the current rules (the MEMBOT rows its
    selection.json reports)."""
    from membot.evaluation.tuning import targets

    return targets(records, p, list(sel["targets"]))


def _no_worse(target: dict) -> str:
    """The "no worse than the best memoryless row at p = 1.0" target under both rules: the difference interval
    (binding from 2026-12-15) and the row's own interval reaching the other's point (the rule before it)."""
    rows = target["tasks"]
    worse = [t for t, row in rows.items() if not row.get("not_worse_than_memoryless", True)]
    short = [t for t, row in rows.items() if not row.get("high_reaches_memoryless", True)]
    spans = "; ".join(f"{t} {row['success_1'] - row['best_memoryless_1']:+.1f} [{row['difference_1'][0]:+.1f} to "
                      f"{row['difference_1'][1]:+.1f}]" for t, row in rows.items() if t in worse or t in short)
    return ("at p = 1.0 no worse than the best memoryless row (the 95% interval of the difference reaches 0, the "
            "rule since 2026-12-15): " + ("met on every task" if not worse else f"missed on {', '.join(worse)}")
            + "; by the rule before it, under which runs committed earlier were made (the row's own interval reaches "
            "the other's success): "
            + ("met on every task" if not short else f"missed on {', '.join(short)}")
            + (f" (difference, points [95% CI]: {spans})" if spans else "") + ".")


def _per_train_seed(target: dict) -> str:
    """Each training seed's own per-task minima, where a tuned run pooled several (empty otherwise)."""
    seeds = target.get("per_train_seed")
    if not seeds:
        return ""
    return (" Each training seed alone (" + ", ".join(map(str, seeds)) + "): success at p = 1.0 "
            + " / ".join(f"{v['min_success_1']:.0f}" for v in seeds.values()) + ", iid retention "
            + " / ".join(f"{v['min_retention_iid']:.3f}" for v in seeds.values()) + ", burst retention "
            + " / ".join(f"{v['min_retention_burst']:.3f}" for v in seeds.values()) + " (minima over tasks).")


def _success_grid(folder: Path) -> tuple[str, dict, float]:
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

    for method in _ordered(scale["methods"]):
        row = []
        for t in tasks:
            clean = cells.loc[(method, t, "iid", 1.0)]
            row.append(f"{clean['success']:.0f} [{clean['success_low']:.0f}-{clean['success_high']:.0f}]"
                       f"{sd((method, t, 'iid', 1.0))} / " + " / ".join(
                           f"{cells.loc[(method, t, mode, p), 'success']:.0f}{sd((method, t, mode, p))}"
                           for mode in ("iid", "burst")))
        lines.append(f"| {_label(method)} | " + " | ".join(row) + " |")
    return "\n".join(lines), meta, p


def new_tasks(results: Path) -> str:
    """The untuned pipeline on four MT1 tasks outside the five."""
    folder = results / "eval_dropout" / "new_tasks"
    table, meta, p = _success_grid(folder)
    scale = meta["scale"]
    return (f"Success (%) at p = 1.0 [Wilson 95%] / iid p = {p} / burst p = {p}, test split, "
            f"{len(scale['seeds']) * scale['episodes']} episodes a cell, untuned: the cpu preset's settings "
            f"({scale['train_steps']} steps, lr {scale['lr']:g}, the paper's loss), {scale['demo_episodes']} demos per "
            f"task:\n\n{table}\n\n`make results-new-tasks` ({_wall(meta)}; "
            "[results/eval_dropout/new_tasks/](results/eval_dropout/new_tasks/table_intervals.md))\n")


def _robomimic(results: Path, name: str, what: str) -> str:
    folder = results / "eval_dropout" / name
    table, meta, p = _success_grid(folder)
    scale = meta["scale"]
    return (f"Success (%) at p = 1.0 [Wilson 95%] / iid p = {p} / burst p = {p} (L = {scale['burst_mean_outage']:g}) "
            f"in robosuite, {what}, test placements, {len(scale['seeds']) * scale['episodes']} episodes a cell, "
            f"{scale['train_steps']} training steps per method and task (lr {scale['lr']:g}, bounded likelihood); "
            "the scripted expert acts on the frames it is given:\n\n"
            f"{table}\n\n`{meta['command']}` ({_wall(meta)}; `make results-robomimic`; "
            f"[results/eval_dropout/{name}/](results/eval_dropout/{name}/table_intervals.md))\n")


def robomimic(results: Path) -> str:
    """The sweep on robosuite tasks trained from scripted robomimic-format demos, whole frames dropping."""
    return _robomimic(results, "robomimic", "whole frames dropping")


def robomimic_object(results: Path) -> str:
    """The same with only the object state dropping (proprioception stays)."""
    return _robomimic(results, "robomimic_object", "only the object state dropping (proprioception stays)")


def make_target(folder: str) -> str:
    """The Makefile target that writes ``results/eval_dropout/<folder>``: its name with dashes."""
    return "results-" + folder.replace("_", "-")


def _whole_commands(backends: dict) -> bool:
    """Whether bench_backends timed whole commands (results before that timed calls in one warm process)."""
    return backends.get("timing", "").startswith("whole")


def tuned_robomimic(results: Path, name: str = "tuned_robomimic") -> str:
    """membot tune-dropout on robosuite tasks: the test grid of the chosen settings, the validation scores beside it,
    and the robomimic targets per task (success at p = 1.0, retention under iid and burst dropout)."""
    from membot.evaluation.tuning import success_target

    folder = results / "eval_dropout" / name
    link = f"results/eval_dropout/{name}"
    target = make_target(name)
    table, meta, p = _success_grid(folder)
    sel = json.loads((folder / "selection.json").read_text())
    scale = meta["scale"]
    likelihoods = {c["policy"].get("bc_likelihood", "tanh_gaussian") for c in sel["candidates"].values()}
    shared = likelihoods == {"bounded_mean"}  # one likelihood for all: said once, after the list
    candidates = ", ".join(f"`{n}` ({c['train_steps']} steps, lr {c['lr']:g}{_acting(c, not shared)})"
                           for n, c in sel["candidates"].items())
    notes = []
    for method, r in sel["targets"].items():
        for task, row in r["tasks"].items():
            goal = success_target(task)
            notes.append(f"- {_label(method)} on {task}: success at p = 1.0 {_met(row['success_1'], goal, '.0f')}; "
                         f"iid retention {_met_retention(row, 'retention_iid', 0.9)}; burst retention "
                         f"{_met_retention(row, 'retention_burst', 0.7)}.")
    return (f"Success (%) at p = 1.0 [Wilson 95%] / iid p = {p} / burst p = {p} (L = {scale['burst_mean_outage']:g}) "
            f"in robosuite, whole frames dropping, **test placements**, {_cell_episodes(scale, sel)}, "
            f"{_training_seeds(sel)}; candidates: {candidates}{', bounded likelihood' if shared else ''} "
            f"([selection.md]({link}/selection.md) has the validation scores){_choices(sel)}:\n\n{table}\n\n"
            f"`{sel['command']}` ({_wall(sel)}, validation runs included; {meta['machine']['cpu']}; `make {target}`; "
            f"[{link}/]({link}/targets.md))\n"
            + ("\nTargets, per task:\n\n" + "\n".join(notes) + "\n" if notes else ""))


def validation_beside(results: Path, runs: tuple[str, ...], task: str) -> str:
    """The validation scores that choose between tuned runs of different MEMBOT rows on one task: each run's rows at
    their chosen candidate, with the training seeds that scored them (``selection.json``, ``selection.md``)."""
    from membot.evaluation.report import label

    lines = ["| method | run | candidate | training seeds scoring | episodes a cell | p = 1.0 / iid / burst | score |",
             "|---|---|---|---|---|---|---|"]
    best: dict[str, float] = {}
    for name in runs:
        folder = results / "eval_dropout" / name
        sel = json.loads((folder / "selection.json").read_text())
        episodes = re.search(r"\((\d+) episodes a cell", (folder / "selection.md").read_text())
        if episodes is None:
            raise ValueError(f"{folder / 'selection.md'} does not say how many episodes a validation cell holds")
        seeds = ", ".join(map(str, sel.get("validation_train_seeds", [1000])))
        for method, candidate in sel["chosen"].items():
            rows = [r for r in sel["validation_scores"][candidate] if r["method"] == method and r["task"] == task]
            if len(rows) != 1:
                raise ValueError(f"{folder / 'selection.json'}: no one validation score of {method} on {task}")
            r = rows[0]
            best[f"{label(method)} (`{name}`)"] = r["score"]
            lines.append(f"| {label(method)} | [`{name}`](results/eval_dropout/{name}/selection.md) | `{candidate}` | "
                         f"{seeds} | {episodes.group(1)} | {r['clean']:.0f} / {r['iid']:.0f} / {r['burst']:.0f} | "
                         f"{r['score']:.1f} |")
    top = max(best.values())
    chosen = [k for k, v in best.items() if v == top]
    verdict = (f"the higher score: {chosen[0]}" if len(chosen) == 1 else f"a tie between {', '.join(chosen)}")
    return (f"Validation placements of {task} (seed 2000 + s; the test placements chose nothing). Score: the mean of "
            "the three cells, as the tuning chooses candidates:\n\n" + "\n".join(lines)
            + f"\n\nOn validation, {verdict}.\n")


def outage_lengths(results: Path) -> str:
    """How long burst outages get over an episode (the mask process) and the runs' burst episodes binned by the
    longest outage their masks held (``results/outage_lengths``, scripts/outage_lengths.py)."""
    from membot.evaluation.report import label

    out = json.loads((results / "outage_lengths" / "outages.json").read_text())
    process = out["process"]
    windows = list(process["outlasts"])
    lines = [f"| window K (frames) | {' | '.join(windows)} |", "|---|" + "---|" * len(windows),
             "| episodes whose longest outage outlasts K | "
             + " | ".join(f"{100 * process['outlasts'][k]:.1f}%" for k in windows) + " |"]
    bins = ["| method | run | longest outage in the mask (frames) | burst success (%) [Wilson 95%] | episodes |",
            "|---|---|---|---|---|"]
    bins += [f"| {label(b['method'])} | `{b['run']}` | {b['longest_outage']} | {b['success']:.0f} "
             f"[{b['low']:.0f}-{b['high']:.0f}] | {b['episodes']} |" for b in out["bins"]]
    return (f"Burst dropout at p = {out['p']:g}, L = {out['mean_outage']:g}, over a {out['horizon']}-step episode: "
            f"{process['episodes']} masks at mask seed {process['mask_seed']}, which no evaluation uses (the longest "
            f"outage in an episode: median {process['median']:g}, maximum {process['max']} frames):\n\n"
            + "\n".join(lines) + "\n\nEach run's burst test episodes, binned by the longest outage in the first "
            f"{out['horizon']} frames of their masks (the same whether an episode ended early or not):\n\n"
            + "\n".join(bins) + f"\n\n(`{out['command']}`; {out['machine']['cpu']}; `make results-outage-lengths`; "
            "[results/outage_lengths/](results/outage_lengths/outages.md))\n")


def square_grasp(results: Path) -> str:
    """How far Square policies get against the demos (scripts/square_grasp.py): grasp.md's definitions and table."""
    folder = results / "square_grasp"
    lines = (folder / "grasp.md").read_text().splitlines()
    table = "\n".join(line for line in lines if line.startswith("|"))
    definitions = " ".join(line for line in lines if line and not line.startswith(("#", "|")))
    run = json.loads((folder / "run.json").read_text())
    return (f"MEMBOT-LSTM (Partial-10), the sampled candidate's settings, 10 validation placements at p = 1.0, "
            f"traced with `membot trace`. {definitions}\n\n{table}\n\n"
            f"`make results-square-grasp` ({run['wall_s'] / 60:.1f} min; {run['machine']['cpu']}; "
            f"[results/square_grasp/](results/square_grasp/grasp.md), one row per episode in "
            f"[episodes.csv](results/square_grasp/episodes.csv))\n")


# the Square MEMBOT runs on the same test placements and masks (training seed 1000): which demos, how it acts
SQUARE_RUNS = (("tuned_square", "clean demos, the mean"), ("square_clean_sample", "clean demos, draws"),
               ("tuned_square_dart", "DART-style demos, draws"))


def square_sources(results: Path) -> str:
    """MEMBOT on Square's test placements with the clean or the noisy demos, acting by the mean or by draws."""
    from membot.evaluation.report import success_intervals

    lines = ["| demos, acting | p = 1.0 [Wilson 95%] | iid p = 0.5 | burst p = 0.5 | machine | folder |",
             "|---|---|---|---|---|---|"]
    for name, what in SQUARE_RUNS:
        folder = results / "eval_dropout" / name
        records = pd.read_csv(folder / "episodes.csv")
        cpu = json.loads((folder / "summary.json").read_text())["machine"]["cpu"]
        cells = success_intervals(records[records["method"] == "membot_lstm_partial10"]).set_index(["mode", "p"])
        clean = cells.loc[("iid", 1.0)]
        lines.append(f"| {what} | {clean['success']:.0f} [{clean['success_low']:.0f}-{clean['success_high']:.0f}] | "
                     f"{cells.loc[('iid', 0.5), 'success']:.0f} | {cells.loc[('burst', 0.5), 'success']:.0f} | {cpu} | "
                     f"[`{name}`](results/eval_dropout/{name}/table_intervals.md) |")
    meta = json.loads((results / "eval_dropout" / "square_clean_sample" / "summary.json").read_text())
    return ("MEMBOT-LSTM (Partial-10) on NutAssemblySquare's test placements, 30 episodes a cell, training seed 1000, "
            "the same placements and masks in every row:\n\n" + "\n".join(lines) + "\n\n"
            f"`{meta['command']}` ({_wall(meta)}; its checkpoint is the clean-demo one of `make results-square-grasp`; "
            f"{meta['machine']['cpu']}; `make results-square-clean-sample`)\n")


# runs of MEMBOT on one task's test placements, three training seeds each; the first row is the one the others are
# compared with
SQUARE_RUNS3 = (("tuned_square_clean3", "clean demos"), ("tuned_square_dart3", "DART-style demos"),
                ("tuned_square_matrix3", "clean demos, orientations as matrices"))
# tuned_can_sample: every row there acts by the sampled Gaussian head, the candidate of the matrix run's rows
# (tuned_can_gmm's MEMBOT and memoryless + encoder rows are the same episodes; its frame stack took the mixture)
CAN_RUNS3 = (("tuned_can_sample", "orientations as quaternions"), ("tuned_can_matrix3", "orientations as matrices"))
# the rows with an encoder as first trained (three layers) and with the encoder's depth a candidate, per task
ENCODER_RUNS = {"PickPlaceCan": (("tuned_can_matrix3", "three-layer encoder"),
                                 ("tuned_can_matrix_encoder", "encoder chosen on validation")),
                "NutAssemblySquare": (("tuned_square_matrix3", "three-layer encoder"),
                                      ("tuned_square_matrix_encoder", "encoder chosen on validation"))}


def runs3(results: Path, runs: tuple[tuple[str, str], ...], task: str,
          methods: tuple[str, ...] = ("membot_lstm_partial10",)) -> str:
    """Methods on a robosuite task's test placements in several runs (other demos, or the same demos with their
    orientations as matrix columns), three training seeds pooled: each cell's rate with its Wilson interval and std
    over seeds, and each run's difference from the first with Newcombe's interval, per method."""
    from membot.evaluation.report import difference_interval, label, success_intervals

    cells = ((("iid", 1.0), "p = 1.0"), (("iid", 0.5), "iid p = 0.5"), (("burst", 0.5), "burst p = 0.5"))
    pooled, seeds = {}, set()
    lines = ["| method | run | p = 1.0 [Wilson 95%] ± std | iid p = 0.5 | burst p = 0.5 | episodes a cell | folder |",
             "|---|---|---|---|---|---|---|"]
    for method in methods:
        for name, what in runs:
            records = pd.read_csv(results / "eval_dropout" / name / "episodes.csv")
            records = records[(records["method"] == method) & (records["task"] == task)]
            pooled[method, name] = rates = success_intervals(records).set_index(["mode", "p"])
            per_seed = records.groupby(["mode", "p", "train_seed"])["success"].mean().mul(100)
            by_seed = per_seed.groupby(["mode", "p"]).std(ddof=0)  # over training seeds, as the tables elsewhere
            seeds |= set(records["train_seed"])
            row = [f"{rates.loc[c, 'success']:.0f} [{rates.loc[c, 'success_low']:.0f}-"
                   f"{rates.loc[c, 'success_high']:.0f}] ± {by_seed.loc[c]:.0f}" for c, _ in cells]
            lines.append(f"| {label(method)} | {what} | {' | '.join(row)} | "
                         f"{int(rates.loc[('iid', 1.0), 'episodes'])} | "
                         f"[`{name}`](results/eval_dropout/{name}/targets.md) |")
    (a, a_what), *others = runs
    verdicts = []
    for method in methods:
        for b, b_what in others:
            diffs = []
            for cell, cell_name in cells:
                (k1, n1), (k2, n2) = (tuple(int(x) for x in pooled[method, n].loc[cell, ["successes", "episodes"]])
                                      for n in (b, a))
                low, high = (100 * x for x in difference_interval(k1, n1, k2, n2))
                verdict = "inside the noise" if low < 0 < high else ("better" if low > 0 else "worse")
                diffs.append(f"{cell_name} {100 * (k1 / n1 - k2 / n2):+.0f} [{low:+.0f}, {high:+.0f}] ({verdict})")
            verdicts.append(f"{label(method)}, {b_what} minus {a_what}, points [Newcombe 95%]: "
                            + "; ".join(diffs) + ".")
    meta = json.loads((results / "eval_dropout" / a / "summary.json").read_text())
    targets = ", ".join(f"`make {make_target(n)}`" for n, _ in runs)
    return (f"Acting by draws on {task}'s test placements, training seeds "
            f"{', '.join(map(str, sorted(seeds)))} pooled (± std over them), the same placements and masks in every "
            "row:\n\n"
            + "\n".join(lines) + "\n\n" + "\n".join(f"- {v}" for v in verdicts)
            + f"\n\n({meta['machine']['cpu']}; {targets})\n")


# one task's rows from several runs with the same candidate, seeds and placements: MEMBOT against every baseline
CAN_MATRIX_ROWS = ("tuned_can_matrix3", "tuned_can_matrix_memoryless")
SQUARE_MATRIX_ROWS = ("tuned_square_matrix3", "tuned_square_matrix_memoryless")
SQUARE_1000_ROWS = ("tuned_square_matrix3_1000_x5", "tuned_square_matrix3_1000_x5_memoryless")
LIFT_1000_ROWS = ("tuned_lift_matrix3_1000_x5_val3", "tuned_lift_matrix3_1000_x5_memoryless")
# Square's two MEMBOT windows (Partial-30 first, the reference) beside the memoryless rows at the same budget
SQUARE_WINDOW_ROWS = ("tuned_square_matrix3_1000_x5_partial30", "tuned_square_matrix3_1000_x5",
                      "tuned_square_matrix3_1000_x5_memoryless")
# Can's MEMBOT with that window beside tuned_can_matrix3's rows (Partial-10 and the baselines there)
CAN_WINDOW_ROWS = ("tuned_can_matrix3_partial30", "tuned_can_matrix3")
# Lift's the same way: Partial-30 beside the val3 run's Partial-10 and the memoryless rows at that budget
LIFT_WINDOW_ROWS = ("tuned_lift_matrix3_1000_x5_partial30", "tuned_lift_matrix3_1000_x5_val3",
                    "tuned_lift_matrix3_1000_x5_memoryless")
LIFT_WINDOW_VALIDATION = ("tuned_lift_matrix3_1000_x5_val3", "tuned_lift_matrix3_1000_x5_partial30")
# the runs whose validation scores choose between those windows (both scored at the same three training seeds)
SQUARE_WINDOW_VALIDATION = ("tuned_square_matrix3_1000_x5_val3", "tuned_square_matrix3_1000_x5_partial30")


def rows_against(results: Path, runs: tuple[str, ...], task: str, reference: str = "membot_lstm_partial10") -> str:
    """Every method of ``runs`` on a robosuite task's test placements, training seeds pooled (each cell's rate, Wilson
    interval and std over seeds), then ``reference`` minus each other row with Newcombe's interval: the baselines
    of a run that trained them apart (the same candidate, seeds and placements) set beside its MEMBOT row."""
    from membot.evaluation.report import difference_interval, label, success_intervals

    cells = ((("iid", 1.0), "p = 1.0"), (("iid", 0.5), "iid p = 0.5"), (("burst", 0.5), "burst p = 0.5"))
    rows, seeds = {}, set()
    lines = ["| method | p = 1.0 [Wilson 95%] ± std | iid p = 0.5 | burst p = 0.5 | episodes a cell | folder |",
             "|---|---|---|---|---|---|"]
    for name in runs:
        records = pd.read_csv(results / "eval_dropout" / name / "episodes.csv")
        records = records[records["task"] == task]
        for method, own in records.groupby("method", sort=False):
            if method in rows:
                raise ValueError(f"{method} on {task} is in two of {runs}")
            rows[method] = rates = success_intervals(own).set_index(["mode", "p"])
            by_seed = own.groupby(["mode", "p", "train_seed"])["success"].mean().mul(100).groupby(["mode", "p"]).std(
                ddof=0)
            seeds |= set(own["train_seed"])
            row = [f"{rates.loc[c, 'success']:.0f} [{rates.loc[c, 'success_low']:.0f}-"
                   f"{rates.loc[c, 'success_high']:.0f}] ± {by_seed.loc[c]:.0f}" for c, _ in cells]
            lines.append(f"| {label(method)} | {' | '.join(row)} | {int(rates.loc[('iid', 1.0), 'episodes'])} | "
                         f"[`{name}`](results/eval_dropout/{name}/targets.md) |")
    if reference not in rows:
        raise ValueError(f"no {reference} row on {task} in {runs}")
    verdicts = []
    for method, rates in rows.items():
        if method == reference:
            continue
        diffs = []
        for cell, cell_name in cells:
            k1, n1 = (int(x) for x in rows[reference].loc[cell, ["successes", "episodes"]])
            k2, n2 = (int(x) for x in rates.loc[cell, ["successes", "episodes"]])
            low, high = (100 * x for x in difference_interval(k1, n1, k2, n2))
            verdict = "inside the noise" if low < 0 < high else ("ahead" if low > 0 else "behind")
            diffs.append(f"{cell_name} {100 * (k1 / n1 - k2 / n2):+.0f} [{low:+.0f}, {high:+.0f}] ({verdict})")
        verdicts.append(f"{label(reference)} minus {label(method)}, points [Newcombe 95%]: " + "; ".join(diffs) + ".")
    meta = json.loads((results / "eval_dropout" / runs[0] / "summary.json").read_text())
    targets = ", ".join(f"`make {make_target(n)}`" for n in runs)
    return (f"Every row on {task}'s test placements, training seeds {', '.join(map(str, sorted(seeds)))} pooled "
            "(± std over them), the same candidate, placements and masks:\n\n" + "\n".join(lines) + "\n\n"
            + "\n".join(f"- {v}" for v in verdicts) + f"\n\n({meta['machine']['cpu']}; {targets})\n")


def _acting(candidate: dict, likelihood: bool = False) -> str:
    """How a candidate's heads act (and, with ``likelihood``, what they are), and its encoder where it sets one."""
    policy = candidate["policy"]
    gmm = policy.get("bc_likelihood") == "gmm"
    out = ""
    if likelihood:
        out += f", Gaussian-mixture heads ({policy.get('gmm_modes', 5)} modes)" if gmm else ", bounded likelihood"
    if policy.get("action_selection") == "sample":
        out += ", acting by a drawn mode's mean" if gmm else ", actions drawn from the heads"
    if "encoder_dims" in policy:
        dims = policy["encoder_dims"]
        out += f", a {len(dims)}-layer encoder ({'-'.join(map(str, dims))})"
    if policy.get("observer_input_prev_action"):  # said only where a candidate names it: the no_prev ones drop it
        out += ", a_{t-1} into the observer"
    return out


def _choices(sel: dict) -> str:
    """What the validation split chose per row, where it had more than one candidate to choose from."""
    if len(sel["candidates"]) < 2:
        return ""
    seeds = sel.get("validation_train_seeds", [1000])
    pooled = f" (training seeds {', '.join(map(str, seeds))} pooled)" if len(seeds) > 1 else ""
    return f"; chosen on validation{pooled}: " + ", ".join(f"{_label(m)} `{c}`" for m, c in sel["chosen"].items())


def _cell_episodes(scale: dict, sel: dict) -> str:
    per_seed = len(scale["seeds"]) * scale["episodes"]
    n = len(sel.get("train_seeds", [1000]))
    return f"{per_seed} episodes a cell" if n == 1 else f"{n * per_seed} episodes a cell ({per_seed} per training seed)"


def _training_seeds(sel: dict) -> str:
    seeds = sel.get("train_seeds", [1000])
    return "one training seed" if len(seeds) == 1 else f"{len(seeds)} training seeds, pooled (± std over them)"


def robomimic_pixels(results: Path) -> str:
    """robosuite from a camera and proprioception, the camera dropping on its own (p = 0: never seen)."""
    from membot.evaluation.report import success_intervals

    folder = results / "eval_dropout" / "robomimic_pixels"
    meta = json.loads((folder / "summary.json").read_text())
    cells = success_intervals(pd.read_csv(folder / "episodes.csv")).set_index(["method", "task", "mode", "p"])
    scale = meta["scale"]
    probs = sorted(scale["obs_probs"], reverse=True)
    lines = ["| method | task | " + " | ".join(f"camera p = {q:g}" for q in probs) + " |",
             "|---|---|" + "---|" * len(probs)]
    for method in _ordered(scale["methods"]):
        for task in scale["tasks"]:
            row = [cells.loc[(method, task, "iid", q)] for q in probs]
            lines.append(f"| {_label(method)} | {task} | " + " | ".join(
                f"{c['success']:.0f} [{c['success_low']:.0f}-{c['success_high']:.0f}]" for c in row) + " |")
    episodes = len(scale["seeds"]) * scale["episodes"]
    return (f"Success (%) [Wilson 95%] in robosuite from a camera and proprioception, the camera dropping on its own "
            f"(the state always seen; p = 0: the camera never seen), test placements, {episodes} episodes a cell, "
            f"{scale['robosuite_horizon']}-step episodes, {scale['train_steps']} training steps (batch "
            f"{scale['batch_size']}, lr {scale['lr']:g}):\n\n" + "\n".join(lines)
            + f"\n\n`{meta['command']}` ({_wall(meta)}; `make results-robomimic-pixels`; "
            "[results/eval_dropout/robomimic_pixels/](results/eval_dropout/robomimic_pixels/table_intervals.md))\n")


def pixels(results: Path, name: str = "pixels", target: str = "results-pixels") -> str:
    """Pixel MEMBOT beside the memoryless pixel policy: outages of every sensor (``results/eval_dropout/<name>``),
    and of the camera alone, the proprioceptive state always seen (``<name>_cameras``), with the issue's per-task
    targets."""
    from membot.evaluation.report import ratio_interval, success_intervals

    folders = {"all": results / "eval_dropout" / name, "cameras": results / "eval_dropout" / f"{name}_cameras"}
    metas = {k: json.loads((f / "summary.json").read_text()) for k, f in folders.items()}
    cells = {k: success_intervals(pd.read_csv(f / "episodes.csv")).set_index(["method", "task", "mode", "p"])
             for k, f in folders.items()}
    scale = metas["cameras"]["scale"]
    tasks = scale["tasks"]
    probs = sorted(metas["all"]["scale"]["obs_probs"], reverse=True)  # 1.0 first
    p = min(probs)
    blind = 0.0 in scale["obs_probs"]  # the camera never seen, proprioception kept
    lines = ["| method | outage hides | " + " | ".join(t.removesuffix("-v3") for t in tasks)
             + f" | min p=1.0 | min retention p={p:g} |", "|---|---|" + "---|" * (len(tasks) + 2)]
    retention: dict[tuple[str, str], float] = {}
    lowest: dict[tuple[str, str], str] = {}  # the task that gives the minimum retention
    clean: dict[tuple[str, str], float] = {}
    for method in _ordered(scale["methods"]):
        for setting, what in (("all", "every sensor"), ("cameras", "the camera only")):
            c, row, kept = cells[setting], [], []
            for t in tasks:
                full = c.loc[(method, t, "iid", 1.0)]
                rates = " / ".join(f"{c.loc[(method, t, 'iid', q), 'success']:.0f}" for q in probs[1:])
                never = (f" (never seen: {c.loc[(method, t, 'iid', 0.0), 'success']:.0f})"
                         if setting == "cameras" and blind else "")
                row.append(f"{full['success']:.0f} [{full['success_low']:.0f}-{full['success_high']:.0f}] / {rates}"
                           + never)
                kept.append(c.loc[(method, t, "iid", p), "success"] / full["success"] if full["success"] > 0 else 0.0)
            retention[method, setting] = min(kept)
            lowest[method, setting] = tasks[kept.index(min(kept))]
            clean[method, setting] = min(c.loc[(method, t, "iid", 1.0), "success"] for t in tasks)
            lines.append(f"| {_label(method)} | {what} | " + " | ".join(row)
                         + f" | {clean[method, setting]:.0f} | {retention[method, setting]:.3f} |")
    membot = next((m for m in scale["methods"] if m.startswith("membot")), None)
    notes = ""
    if membot is not None:  # a reference row alone (LeRobot's policy) has no target of its own
        camera_cells = cells["cameras"]
        worst = lowest[membot, "cameras"]
        half, whole = (camera_cells.loc[(membot, worst, "iid", q)] for q in (p, 1.0))
        row = {"retention": retention[membot, "cameras"]}
        if whole["successes"] > 0:  # its 95% interval (MOVER-R from the two cells' Wilson intervals)
            row["retention_interval"] = ratio_interval(int(half["successes"]), int(half["episodes"]),
                                                       int(whole["successes"]), int(whole["episodes"]))
        held, floor = _met_retention(row, "retention", 0.8), _met(clean[membot, "all"], 90, ".0f")
        notes = (f"- {_label(membot)}: success at p = 1.0 on both tasks {floor}; retention at "
                 f"p = {p:g} with the camera dropped and proprioception kept {held} ({worst.removesuffix('-v3')}; "
                 "every sensor dropping: "
                 f"{retention[membot, 'all']:.3f}).")
    if blind:  # what the camera is used for: success with it black throughout, beside every frame seen
        c = cells["cameras"]
        for method in _ordered(scale["methods"]):
            never = {t: c.loc[(method, t, "iid", 0.0)] for t in tasks}
            seen = {t: c.loc[(method, t, "iid", 1.0)] for t in tasks}
            unused = all(never[t]["success"] >= seen[t]["success_low"] for t in tasks)
            notes += (("\n" if notes else "") + f"- {_label(method)} with the camera never seen (p = 0): "
                      + ", ".join(f"{t.removesuffix('-v3')} {never[t]['success']:.0f} (every frame: "
                                  f"{seen[t]['success']:.0f})" for t in tasks)
                      + ("; inside the every-frame interval on every task, so the camera is not what holds its "
                         "success and its camera-only retention says nothing about memory." if unused else "."))
    walls = sum(m["wall_time_s"] for m in metas.values()) / 60
    steps = f"{scale['train_steps']} steps"
    chosen_by = folders["all"] / "selection.json"  # scripts/choose_steps.py: each row's steps chosen on validation
    if chosen_by.is_file():
        selection = json.loads(chosen_by.read_text())
        counts = set(selection["chosen"].values())
        grid = " / ".join(str(n) for n in selection["steps"])
        steps = (f"{counts.pop()} steps for every row" if len(counts) == 1 else
                 "steps per row (" + ", ".join(f"{_label(m)} {n}" for m, n in sorted(selection["chosen"].items()))
                 + ")") + f" (chosen on the validation split among {grid}, scores below)"
        walls = selection["wall_time_s"] / 60  # training, validation and both test settings
        notes += "\n\n" + _steps_validation(selection, tasks)
    recipe = (f"{steps} at batch {scale['batch_size']} (lr {scale['lr']:g}), a mask per sensor in training"
              if not set(scale["methods"]) <= set(scale["checkpoints"]) else
              "every row acted from the checkpoint it was given, trained elsewhere")
    return (f"Success (%) at p = {' / '.join(f'{q:g}' for q in probs)} (the first with its Wilson 95% interval), iid "
            f"dropout, test split, {len(scale['seeds'])} seeds x {scale['episodes']} episodes a cell. Pixels: the "
            f"{', '.join(scale['cameras'])} camera at {scale['image_size']}x{scale['image_size']} and the `"
            f"{scale['state']}` state (hand and gripper; objects and goals only in the image), "
            f"{scale['demo_episodes']} demos per task, {recipe}; {metas['cameras']['selection']}. Retention is "
            f"success(p = {p:g}) / success(1.0) per task, minimum over tasks"
            + ("; \"never seen\" is the camera-only setting at p = 0, the camera black throughout" if blind else "")
            + ":\n\n" + "\n".join(lines)
            + ("\n\nTargets (issue 21), per task:" if membot else "") + f"\n\n{notes}\n\n`make {target}` "
            f"({walls:.1f} min, both settings; "
            f"[results/eval_dropout/{name}/](results/eval_dropout/{name}/table_intervals.md), "
            f"[results/eval_dropout/{name}_cameras/](results/eval_dropout/{name}_cameras/table_intervals.md))\n")


PIXEL_SEED_RUNS = ("pixels_steps", "pixels_steps_seed1001", "pixels_steps_seed1002")


def pixels_seeds(results: Path, names: tuple[str, ...] = PIXEL_SEED_RUNS) -> str:
    """The pixel runs of ``names`` (one training seed each, the same settings and test cells) side by side and pooled:
    per method, outage setting and task, success at p = 1.0 and the lowest p per training seed with the std over
    seeds, the pooled rate with its Wilson interval, and issue 21's targets on the pooled episodes and per seed."""
    import numpy as np

    from membot.evaluation.report import difference_interval, ratio_interval, wilson

    runs: dict[str, dict[str, pd.DataFrame]] = {"all": {}, "cameras": {}}
    metas: dict[str, list[dict]] = {name: [] for name in names}  # per run, its two settings' summaries
    for name in names:
        for setting, suffix in (("all", ""), ("cameras", "_cameras")):
            folder = results / "eval_dropout" / f"{name}{suffix}"
            meta = json.loads((folder / "summary.json").read_text())
            metas[name].append(meta)
            episodes = pd.read_csv(folder / "episodes.csv")
            runs[setting][str(meta["scale"]["train_seed"])] = episodes[episodes["mode"] == "iid"]
    scale = metas[names[0]][0]["scale"]
    pooled_keys = ("methods", "tasks", "seeds", "episodes", "train_steps", "policy_overrides", "cameras", "image_size",
                   "state", "batch_size", "lr", "demo_episodes")
    differ = {k for run in metas.values() for m in run for k in pooled_keys if m["scale"][k] != scale[k]}
    if differ:
        raise ValueError(f"pixel runs {names} differ in {sorted(differ)}: they are not one setting to pool")
    tasks, seeds = scale["tasks"], list(runs["all"])
    p = min(scale["obs_probs"])

    def cell(setting: str, method: str, task: str, q: float) -> tuple[list[float], int, int]:
        per_seed, k, n = [], 0, 0
        for episodes in runs[setting].values():
            hit = episodes[(episodes["method"] == method) & (episodes["task"] == task) & (episodes["p"] == q)]
            per_seed.append(100.0 * hit["success"].mean())
            k, n = k + int(hit["success"].sum()), n + len(hit)
        return per_seed, k, n

    def shown(per_seed: list[float], k: int, n: int) -> str:
        low, high = wilson(k, n)
        return (f"{100 * k / n:.0f} [{100 * low:.0f}-{100 * high:.0f}] | " + " / ".join(f"{v:.0f}" for v in per_seed)
                + f" (sd {np.std(per_seed, ddof=1):.0f})")

    lines = [f"| method | outage hides | task | p = 1.0 pooled [95%] | per seed {' / '.join(seeds)} | p = {p:g} pooled "
             f"[95%] | per seed | retention pooled [95%] |", "|---|---|---|---|---|---|---|---|"]
    pooled_clean: dict[tuple[str, str], list[float]] = {}
    pooled_kept: dict[tuple[str, str], list[tuple[float, str, tuple[float, float] | None]]] = {}
    seed_clean: dict[tuple[str, str], np.ndarray] = {}
    seed_kept: dict[tuple[str, str], np.ndarray] = {}
    for method in _ordered(scale["methods"]):
        for setting, what in (("all", "every sensor"), ("cameras", "the camera only")):
            clean, kept, per_clean, per_kept = [], [], [], []
            for task in tasks:
                full, half = cell(setting, method, task, 1.0), cell(setting, method, task, p)
                ratio = half[1] / half[2] / (full[1] / full[2]) if full[1] else 0.0
                interval = ratio_interval(half[1], half[2], full[1], full[2]) if full[1] else None
                clean.append(100.0 * full[1] / full[2])
                kept.append((ratio, task, interval))
                per_clean.append(full[0])
                per_kept.append([h / f if f else 0.0 for h, f in zip(half[0], full[0], strict=True)])
                lines.append(f"| {_label(method)} | {what} | {task.removesuffix('-v3')} | {shown(*full)} | "
                             f"{shown(*half)} | {ratio:.3f}"
                             + (f" [{interval[0]:.3f}-{interval[1]:.3f}]" if interval else "") + " |")
            pooled_clean[method, setting], pooled_kept[method, setting] = clean, kept
            seed_clean[method, setting] = np.min(per_clean, axis=0)  # per training seed, the minimum over tasks
            seed_kept[method, setting] = np.min(per_kept, axis=0)
    membot = next(m for m in scale["methods"] if m.startswith("membot"))
    ratio, worst, interval = min(pooled_kept[membot, "cameras"])
    row = {"retention": ratio, **({"retention_interval": interval} if interval else {})}
    clean_seeds = seed_clean[membot, "all"]
    kept_seeds = seed_kept[membot, "cameras"]
    notes = [f"- {_label(membot)}, pooled: success at p = 1.0 on both tasks "
             f"{_met(min(pooled_clean[membot, 'all']), 90, '.0f')}; retention at p = {p:g} with the camera dropped "
             f"and proprioception kept {_met_retention(row, 'retention', 0.8)} ({worst.removesuffix('-v3')}).",
             f"- {_label(membot)}, per training seed ({' / '.join(seeds)}): the minimum over tasks at p = 1.0 "
             + " / ".join(f"{v:.0f}" for v in clean_seeds) + f" (mean {clean_seeds.mean():.0f}, sd "
             f"{clean_seeds.std(ddof=1):.0f}; {int((clean_seeds >= 90).sum())} of {len(seeds)} seeds meet 90); "
             "camera-only retention " + " / ".join(f"{v:.3f}" for v in kept_seeds)
             + f" (mean {kept_seeds.mean():.3f}, sd {kept_seeds.std(ddof=1):.3f}; {int((kept_seeds >= 0.8).sum())} "
             f"of {len(seeds)} meet 0.8)."]
    for method in _ordered(scale["methods"]):
        if method == membot:
            continue
        gaps = []
        for setting, what in (("all", "every sensor dropping"), ("cameras", "the camera alone")):
            each = []
            for task in tasks:
                (_, k1, n1), (_, k2, n2) = cell(setting, membot, task, p), cell(setting, method, task, p)
                low, high = difference_interval(k1, n1, k2, n2)
                each.append(f"{task.removesuffix('-v3')} {100 * (k1 / n1 - k2 / n2):+.0f} "
                            f"[{100 * low:+.0f}, {100 * high:+.0f}]")
            gaps.append(f"{what}: " + ", ".join(each))
        notes.append(f"- {_label(membot)} minus {_label(method)} at p = {p:g}, pooled (points, Newcombe 95%): "
                     + "; ".join(gaps) + ".")
        notes.append(f"- {_label(method)}, pooled: the minimum over tasks at p = 1.0 "
                     f"{min(pooled_clean[method, 'all']):.0f}; camera-only retention "
                     f"{min(pooled_kept[method, 'cameras'])[0]:.3f}; every sensor dropping "
                     f"{min(pooled_kept[method, 'all'])[0]:.3f} (MEMBOT: {min(pooled_kept[membot, 'all'])[0]:.3f}).")
    walls = sum(m["wall_time_s"] for name in names[1:] for m in metas[name]) / 60  # the first's is in its block
    targets = ", ".join(f"`make {make_target(n)}`" for n in names)
    return (f"Training seeds {' / '.join(seeds)} of the setting above ({scale['train_steps']} steps, the same test "
            f"split: {len(scale['seeds'])} seeds x {scale['episodes']} episodes a cell and seed), success (%) per "
            "training seed and pooled over them. The pooled interval counts "
            f"{len(seeds) * len(scale['seeds']) * scale['episodes']} episodes a cell as independent; the training "
            "seeds share the test positions and masks, so it is narrower than a fresh draw of positions would give. "
            f"Retention is pooled success(p = {p:g}) / success(1.0) with its MOVER-R interval:\n\n" + "\n".join(lines)
            + "\n\nTargets (issue 21), per task:\n\n" + "\n".join(notes)
            + f"\n\n{targets} (the seeds after the first: {walls:.1f} min; "
            + ", ".join(f"[{n}/](results/eval_dropout/{n}/table_intervals.md)" for n in names) + ")\n")


def _steps_validation(selection: dict, tasks: list[str]) -> str:
    """The validation scores that chose each row's training steps (``selection.json`` of scripts/choose_steps.py)."""
    lines = []
    for method in _ordered(selection["chosen"]):
        runs = []
        for steps in selection["steps"]:
            rows = {r["task"]: r["success"] for r in selection["validation"][str(steps)] if r["method"] == method}
            runs.append(f"{steps} steps " + " / ".join(f"{rows[t]:.0f}" for t in tasks)
                        + f" (min {min(rows.values()):.0f})")
        lines.append(f"- {_label(method)}: " + "; ".join(runs) + f"; chose {selection['chosen'][method]}.")
    return ("Validation scores (" + " / ".join(t.removesuffix("-v3") for t in tasks) + ": mean success % over the "
            f"validation p's; cells `{selection['validation_options']}` on the validation split, MT1 seed 2000 + s):"
            "\n\n" + "\n".join(lines))


def paper(results: Path) -> str:
    """Ours beside the paper's Table 2 at p = 0.5: under the paper's protocol, and ours under the standard one."""
    from membot.evaluation.report import paper_column

    theirs = pd.read_csv(results / "paper" / "table2_absolute.csv", comment="#")
    theirs = theirs[theirs["metric"] == "success"]
    ours = {name: pd.read_csv(results / "eval_dropout" / name / "summary.csv") for name in ("paper", "standard")}
    meta = json.loads((results / "eval_dropout" / "paper" / "summary.json").read_text())
    lines = ["| method | task | paper (paper protocol, 50 steps) | ours, paper protocol (50 steps) "
             "| ours, standard protocol (150 steps) |", "|---|---|---|---|---|"]
    for method in _ordered(ours["paper"]["method"]):
        for task in sorted(theirs["task"].unique()):
            row = theirs[(theirs["task"] == task) & (theirs["method"] == _label(method))]
            if row.empty:
                continue
            cells = []
            for name in ("paper", "standard"):
                s = ours[name]
                hit = s[(s["method"] == method) & (s["task"] == f"{task}-v3") & (s["mode"] == "iid")
                        & np.isclose(s["p"], 0.5)]
                cells.append(f"{hit['success_mean'].iloc[0]:.0f}" if len(hit) else "-")
            lines.append(f"| {_label(method)} | {task} | {row[paper_column(0.5)].iloc[0]:.0f} | "
                         + " | ".join(cells) + " |")
    return ("Success (%) at p = 0.5, iid dropout. Only the first two columns share a protocol "
            "([docs/protocol.md](docs/protocol.md)):\n\n" + "\n".join(lines)
            + f"\n\n`{meta['command']}` ({_wall(meta)}; "
            "[results/eval_dropout/paper/](results/eval_dropout/paper/comparison_paper.md))\n")


def _eval_ratio(bench: dict) -> str:
    """A sweep-vs-raw figure, its repeats' ratios when it has several, and 'missed' with three digits where the
    two-digit ratio would read as the target."""
    text = (f"{bench['sweep_steps_per_s']:.0f} vs {bench['raw_steps_per_s']:.0f} steps/s = "
            f"{bench['ratio_sweep_over_raw']:.2f}x")
    if len(bench.get("ratios_of_repeats", [])) > 1:
        text += " (median of repeats " + ", ".join(f"{r:.2f}" for r in bench["ratios_of_repeats"]) + ")"
    if not bench["met"]:
        text += f", missed: {bench['sweep_steps_per_s'] / bench['raw_steps_per_s']:.3f}"
    return text


def speed(results: Path) -> str:
    """The benchmark figures, each from its results/bench_*.json."""
    b = {name: json.loads((results / f"bench_{name}.json").read_text())
         for name in ("collect", "eval", "eval_robosuite", "train", "robomimic", "finetune", "membot_train")}
    train = b["train"]
    rows_latency = train["select_action_latency_batch10"]
    latency = [r["median_ms"] for r in rows_latency if r["history"] == "full"]
    lstm_k10 = [r["median_ms"] for r in rows_latency if r["observer"] == "lstm" and r["history"].startswith("partial")]
    steps = {(r["observer"], r["window"]): r["steps_per_s"] for r in train["train_step"]}
    loads = {r["window"]: r for r in train["data_loading"]}
    scans = train["diag_ssm_scan"]
    ups = {r["batch"]: r["updates_per_s"] for r in b["finetune"]["updates"]}
    mt = b["membot_train"]
    backends = json.loads((results / "bench_backends.json").read_text())
    gpu = _gpu_bench(results)
    render = json.loads((results / "bench_render.json").read_text())
    pix = json.loads((results / "bench_pixels.json").read_text())
    gpu_steps = {(r["observer"], r["window"]): r["steps_per_s"] for r in gpu["train_steps_per_s"]}
    p30_file = results / "bench_eval_robosuite_partial30.json"
    p30 = json.loads(p30_file.read_text()) if p30_file.is_file() else None
    rows = [
        ("`bench-collect`: collection vs raw expert + `env.step`",
         f"{b['collect']['collect_fps_workers1']:.0f} vs {b['collect']['raw_expert_step_fps']:.0f} frames/s = "
         f"{b['collect']['ratio_collect_over_raw']:.2f}x", f">= {b['collect']['target_ratio']}x"),
        ("`bench-eval`: sweep rollout vs raw `env.step` replaying its actions", _eval_ratio(b["eval"]),
         f">= {b['eval']['target_ratio']}x"),
        ("`bench-eval-robosuite`: the same on robosuite Lift", _eval_ratio(b["eval_robosuite"]),
         f">= {b['eval_robosuite']['target_ratio']}x"),
        *([("`bench-eval-robosuite-partial30`: the same with a 30-frame window (MEMBOT-LSTM (Partial-30))",
            _eval_ratio(p30), f">= {p30['target_ratio']}x")] if p30 else []),
        ("`bench-train`: diag_ssm scan vs its autograd loop, length 150, batch "
         + " / ".join(str(r["batch"]) for r in scans),
         " / ".join(f"{r['recurrence_speedup']:.1f}x" for r in scans) + " (whole observer: "
         + " / ".join(f"{r['speedup']:.1f}x" for r in scans) + ")", ">= 5x (the scan)"),
        ("`bench-train`: `select_action`, 10 envs, median",
         f"{min(latency):.3f}-{max(latency):.3f} ms, full history" + (f"; LSTM K=10: {lstm_k10[0]:.3f} ms" if lstm_k10
                                                                     else ""),
         "< 2 ms"),
        ("`bench-train`: train step (model only), batch 256, LSTM window 10 / 150",
         f"{steps[('lstm', 10)]:.2f} / {steps[('lstm', 150)]:.2f} steps/s", ""),
        ("`bench-train`: a batch of 256 windows, LeRobot's loader vs in-memory windows, window 10 / 150",
         " / ".join(f"{loads[w]['batch_s']:.3f} s vs {1e3 * loads[w]['memory_batch_s']:.2f} ms "
                    f"({loads[w]['batch_s'] / loads[w]['memory_batch_s']:.0f}x)" for w in (10, 150)), ""),
        (f"`bench-membot-train`: `membot train` vs `lerobot-train`, same config, {mt['window']} history, batch "
         f"{mt['batch_size']}", f"{mt['runs']['membot']['steps_per_s']:.2f} vs "
         f"{mt['runs']['lerobot-train']['steps_per_s']:.2f} steps/s = {mt['speedup']:.1f}x", ""),
        ("`bench-render`: MetaWorld camera frames/s (" + ", ".join(f"{r['camera']} {r['size']}" for r in
         render["render"]) + "); expert loop with corner2 vs states only",
         ", ".join(f"{r['fps']:.0f}" for r in render["render"]) + f"; {render['expert_corner2_fps']:.0f} vs "
         f"{render['expert_state_fps']:.0f} frames/s", ""),
        (f"`bench-pixels`: pretraining samples/s, pixels ({pix['camera']} {pix['image_size']}, proprioception) vs "
         "states, " + " / ".join(r["method"] for r in pix["training"]) + "; sweep env steps/s, pixel env vs states",
         " / ".join(f"{r['pixel_samples_per_s']:.0f} vs {r['state_samples_per_s']:.0f} ({r['ratio']:.2f}x)"
                    for r in pix["training"]) + f"; {pix['eval_pixel_steps_per_s']:.0f} vs "
         f"{pix['eval_state_steps_per_s']:.0f} ({pix['eval_pixel_steps_per_s'] / pix['eval_state_steps_per_s']:.2f}x)",
         ""),
        ("`bench-robomimic`: scripted experts over 50 episodes",
         ", ".join(f"{k} {100 * v['success_rate']:.0f}%" for k, v in b["robomimic"]["experts"].items()),
         " / ".join(f">= {100 * v['target']:.0f}%" for v in b["robomimic"]["experts"].values())),
        ("`bench-finetune`: acting; SAC updates by batch",
         f"{b['finetune']['acting_env_steps_per_s']:.0f} env steps/s; "
         + ", ".join(f"{k}: {v:.1f}/s" for k, v in ups.items()), ""),
        ("`bench-backends`: sweep wall time"
         + (" (whole commands)" if _whole_commands(backends) else "")
         + ", Ray vs process pool (2 workers), preset "
         + " / ".join(f"`{p['preset']}`" for p in backends["presets"]) + "; the pool, 1 -> 2 workers",
         " / ".join(_times(p["ray_over_pool"]) for p in backends["presets"])
         + (" (joining a running instance: " + " / ".join(_times(p["ray_joined_over_pool"]) for p in
                                                            backends["presets"]) + ")"
            if "ray_joined_over_pool" in backends["presets"][0] else "") + "; "
         + " / ".join(f"{p['pool_speedup_1_to_2']:.2f}x faster" for p in backends["presets"]), "<= 1.2x"),
        (f"`bench-gpu` on {gpu['device']}: LSTM pretraining, batch 256, window 10 / 150; `--preset=full` estimate, "
         "1 machine", f"{gpu_steps[('lstm', 10)]:.2f} / {gpu_steps[('lstm', 150)]:.2f} steps/s; "
         f"{gpu['full_preset_estimate']['machines']['1']['total_h']:.0f} h", ""),
    ]
    lines = ["| benchmark | figure | target |", "|---|---|---|"] + [f"| {a} | {f} | {t} |" for a, f, t in rows]
    return "\n".join(lines) + "\n"


def _ratio(r: float | None) -> str:
    """A sample-efficiency ratio, bold where it meets the 2x target."""
    if not r:
        return "n/a"
    text = f"{r:.1f}x" if r >= 0.1 else f"{r:.2f}x"
    return f"**{text}**" if r >= 2 else text


# results folder, pretraining set; the first's from-scratch rows serve every belief trained at its settings, and a
# belief of another tuning run (tcp5) brings its own
TRANSFER_BELIEFS = (("transfer", "5 tasks"), ("transfer_wide15", "15 tasks"),
                    ("transfer_tcp5", "5 tasks, TCP reach demos"))
OWN_SCRATCH = ("transfer_tcp5",)
TRANSFER_LABELS = {"transfer": "frozen + map", "transfer_unmapped": "frozen, no map", "transfer_finetune": "finetuned"}


def transfer(results: Path) -> str:
    """Offline transfer to held-out tasks at p = 0.5: success against N demos per variant and pretrained belief, and
    the sample-efficiency ratios (p = 1.0 is in each summary.md)."""
    runs = [(folder, label, json.loads((results / folder / "summary.json").read_text()))
            for folder, label in TRANSFER_BELIEFS if (results / folder / "summary.json").is_file()]
    first = runs[0][2]
    cells = {folder: pd.DataFrame(meta["cells"]).query("p == 0.5") for folder, _, meta in runs}
    demos, columns = first["demos"], [(runs[0][0], v, v) for v in ("scratch", "memoryless")]
    for folder, label, meta in runs:
        if folder in OWN_SCRATCH:
            columns += [(folder, v, f"{v} ({folder.removeprefix('transfer_')} settings)")
                        for v in ("scratch", "memoryless")]
        columns += [(folder, v, f"{TRANSFER_LABELS[v]} ({label})") for v in TRANSFER_LABELS if v in meta["variants"]]
    lines = ["| task | N | " + " | ".join(c[2] for c in columns) + " |", "|---|---|" + "---|" * len(columns)]
    for task in first["tasks"]:
        for n in demos:
            row = []
            for folder, variant, _ in columns:
                c = cells[folder]
                c = c[(c.task == task) & (c.variant == variant) & (c.demos == n)]
                row.append(f"{c.success.iloc[0]:.0f} [{c.low.iloc[0]:.0f}-{c.high.iloc[0]:.0f}]")
            lines.append(f"| {task} | {n} | " + " | ".join(row) + " |")
    summary = []
    for folder, label, meta in runs:
        ratios = [e for e in meta["efficiency"] if e["p"] == 0.5]
        for v in TRANSFER_LABELS:
            if v not in meta["variants"]:
                continue
            got = [(e["task"], e["ratios"][v]) for e in ratios]
            met = sum((r or 0) >= 2 for _, r in got)
            text = ", ".join(f"{t} {_ratio(r)}" for t, r in got)
            summary.append(f"- {TRANSFER_LABELS[v]}, belief of {label}: {text}; >= 2x on {met} of {len(got)}"
                           + (" (the target's variant)" if v == "transfer" else ""))
        summary.append(f"  (`{meta['command']}`, {meta['wall_time_s'] / 60:.1f} min; "
                       f"[results/{folder}/](results/{folder}/summary.md))")
    met = max(sum((e["ratio_scratch_over_transfer"] or 0) >= 2 for e in meta["efficiency"] if e["p"] == 0.5)
              for _, _, meta in runs)
    return ("\n".join(lines) + f"\n\nSuccess (%) at iid p = 0.5 [Wilson 95%], {len(first['seeds'])} seeds x "
            f"{first['episodes']} test episodes a cell, {first['steps']} training steps for every variant. "
            "Sample-efficiency ratio at p = 0.5 (demos from scratch / with transfer to reach 90% of the from-scratch "
            f"plateau on N in {demos}; n/a: the bar is not reached on the grid). Target >= 2x on at least three "
            f"held-out tasks: {'met' if met >= 3 else 'missed'} (best belief: {met} of {len(first['tasks'])}).\n\n"
            + "\n".join(summary) + "\n")


def transfer_belief_seeds(results: Path) -> str:
    """The frozen + map ratio at p = 0.5 per held-out task for the belief's recipe pretrained with other training
    seeds, beside the committed five-task run's belief (the default training seed)."""
    from membot.protocols import TRAIN_SEED  # the committed belief's: results/transfer's pretraining set no other

    meta = json.loads((results / "transfer_belief_seeds" / "summary.json").read_text())
    first = json.loads((results / "transfer" / "summary.json").read_text())
    beliefs = [v for v in meta["variants"] if v.startswith("transfer_b")]
    eff = {e["task"]: e for e in meta["efficiency"] if e["p"] == 0.5}
    committed = {e["task"]: e for e in first["efficiency"] if e["p"] == 0.5}
    lines = [f"| task | seed {TRAIN_SEED} (`make results-transfer`): scratch needs, transfer needs (ratio) | "
             "scratch needs here | "
             + " | ".join(f"seed {v.removeprefix('transfer_b')}: needs (ratio)" for v in beliefs) + " |",
             "|---|---|---|" + "---|" * len(beliefs)]
    for task in meta["tasks"]:
        e, need, c = eff[task], eff[task]["demos_needed"], committed[task]
        lines.append(f"| {task} | {c['demos_needed']['scratch'] or 'not reached'}, "
                     f"{c['demos_needed']['transfer'] or 'not reached'} ({_ratio(c['ratios']['transfer'])}) | "
                     f"{need['scratch'] or 'not reached'} | " + " | ".join(
                         f"{need[v] or 'not reached'} ({_ratio(e['ratios'][v])})" for v in beliefs) + " |")
    met = {str(TRAIN_SEED): sum((e["ratios"]["transfer"] or 0) >= 2 for e in committed.values())}
    met |= {v.removeprefix("transfer_b"): sum((e["ratios"][v] or 0) >= 2 for e in eff.values()) for v in beliefs}
    done = ", ".join(f"seed {k} on {m} of {len(eff)}" for k, m in met.items())
    return ("\n".join(lines) + f"\n\nDemos to reach 90% of the from-scratch plateau at iid p = 0.5, and the ratio "
            f"scratch / transfer ({len(meta['seeds'])} adaptation seeds x {meta['episodes']} test episodes a cell; "
            f"N in {first['demos']} for seed {TRAIN_SEED}, {meta['demos']} for the others, each against scratch "
            f"trained on its own machine: {first['machine']['cpu']} and {meta['machine']['cpu']}). >= 2x: {done}; "
            f"the target (three of four) is met by {sum(m >= 3 for m in met.values())} of {len(met)} beliefs.\n\n"
            f"`{meta['command']}` ({_wall(meta)}; `make results-transfer-belief-seeds`; "
            "[results/transfer_belief_seeds/](results/transfer_belief_seeds/summary.md))\n")


STEPS_LABELS = {"scratch": "scratch", "memoryless": "memoryless", **TRANSFER_LABELS}


def transfer_steps(results: Path) -> str:
    """Offline transfer with each run's steps chosen on the validation split: success at p = 0.5, the steps chosen,
    and the ratios beside those of the same runs at the grid's largest step count."""
    folder = results / "transfer_steps"
    meta = json.loads((folder / "summary.json").read_text())
    variants = [v for v in STEPS_LABELS if v in meta["variants"]]
    transfers = [v for v in variants if v in TRANSFER_LABELS]
    cells = pd.DataFrame(meta["cells"]).query("p == 0.5")
    lines = ["| task | N | " + " | ".join(STEPS_LABELS[v] for v in variants) + " |",
             "|---|---|" + "---|" * len(variants)]
    for task in meta["tasks"]:
        for n in meta["demos"]:
            row = [cells[(cells.task == task) & (cells.variant == v) & (cells.demos == n)].iloc[0] for v in variants]
            lines.append(f"| {task} | {n} | " + " | ".join(f"{c.success:.0f} [{c.low:.0f}-{c.high:.0f}]" for c in row)
                         + " |")
    chosen = pd.read_csv(folder / "runs.csv").groupby(["variant", "task", "demos", "seed"])["steps"].first()
    median = ", ".join(f"{STEPS_LABELS[v]} {chosen[v].median():.0f}" for v in variants)
    first, last = min(meta["steps_grid"]), max(meta["steps_grid"])
    at_last = pd.DataFrame(meta["cells_last_step"]).query("p == 0.5")
    pooled = ", ".join(f"{STEPS_LABELS[v]} {meta['validation_by_steps'][v][str(first)]:.0f} -> "
                       f"{meta['validation_by_steps'][v][str(last)]:.0f}" for v in variants)
    means = ", ".join(f"{STEPS_LABELS[v]} {cells[cells.variant == v].success.mean():.0f} / "
                      f"{at_last[at_last.variant == v].success.mean():.0f}" for v in variants)
    eff = {e["task"]: e for e in meta["efficiency"] if e["p"] == 0.5}
    eff_last = {e["task"]: e for e in meta["efficiency_last_step"] if e["p"] == 0.5}
    ratios = ["| task | scratch needs (chosen / " + str(last) + " steps) | " + " | ".join(
        f"{TRANSFER_LABELS[v]}: chosen steps | {TRANSFER_LABELS[v]}: {last} steps" for v in transfers) + " |",
              "|---|---|" + "---|---|" * len(transfers)]
    for task in meta["tasks"]:
        e, f = eff[task], eff_last[task]
        ratios.append(f"| {task} | {e['demos_needed']['scratch'] or 'not reached'} / "
                      f"{f['demos_needed']['scratch'] or 'not reached'} | " + " | ".join(
                          f"{x['demos_needed'][v] or 'not reached'} ({_ratio(x['ratios'][v])})"
                          for v in transfers for x in (e, f)) + " |")
    met = {v: sum((e["ratios"][v] or 0) >= 2 for e in eff.values()) for v in transfers}
    met_last = {v: sum((e["ratios"][v] or 0) >= 2 for e in eff_last.values()) for v in transfers}
    counts = "; ".join(f"{TRANSFER_LABELS[v]} on {met[v]} of {len(eff)} ({met_last[v]} at {last} steps)"
                       for v in transfers)
    return ("\n".join(lines) + f"\n\nSuccess (%) at iid p = 0.5 [Wilson 95%], {len(meta['seeds'])} seeds x "
            f"{meta['episodes']} test episodes a cell; each run tested at the checkpoint, among {meta['steps_grid']} "
            f"steps, with the best validation success ({meta['val_episodes']} episodes at each p, MT1 seed 2000 + s). "
            f"Median steps chosen: {median}. Mean success over the {len(cells) // len(variants)} cells, chosen / "
            f"{last} steps: {means}. Validation success pooled over every run of a variant, {first} -> {last} "
            f"steps: {pooled}.\n\n" + "\n".join(ratios)
            + "\n\nDemos to reach 90% of the from-scratch plateau at p = 0.5 and the ratio scratch / transfer, with "
            f"the validation-chosen steps and with {last} steps for every run (the same runs). >= 2x: {counts}. "
            "Target (>= 2x on at least three held-out tasks) by frozen + map: "
            f"{'met' if met.get('transfer', 0) >= 3 else 'missed'}.\n\n"
            f"`{meta['command']}` ({_wall(meta)}; {meta['machine']['cpu']}; `make results-transfer-steps`; "
            "[results/transfer_steps/](results/transfer_steps/summary.md))\n")


def _needs(efficiency: dict, variant: str) -> str:
    """Demos a variant needs to reach scratch's bar, as the tables print it."""
    return str(efficiency["demos_needed"][variant] or "not reached")


# the held-out tasks the transfer target was first measured on, and on which the rule fixed before the later runs
# counts it (make results-transfer)
FIRST_FOUR = ("button-press-topdown-v3", "coffee-button-v3", "window-open-v3", "faucet-open-v3")


def transfer_wider10(results: Path) -> str:
    """The five-task belief on the ten wider held-out tasks at p = 0.5: success against N demos per variant, the
    ratio per task, and the count over these ten and the four of the steps run (same belief, same machine)."""
    meta = json.loads((results / "transfer_wider10" / "summary.json").read_text())
    variants = [v for v in STEPS_LABELS if v in meta["variants"]]
    cells = pd.DataFrame(meta["cells"]).query("p == 0.5")
    lines = ["| task | variant | " + " | ".join(f"N={n}" for n in meta["demos"]) + " |",
             "|---|---|" + "---|" * len(meta["demos"])]
    for task in meta["tasks"]:
        for v in variants:
            row = cells[(cells.task == task) & (cells.variant == v)].set_index("demos")
            lines.append(f"| {task} | {STEPS_LABELS[v]} | " + " | ".join(
                f"{row.loc[n, 'success']:.0f} [{row.loc[n, 'low']:.0f}-{row.loc[n, 'high']:.0f}]"
                for n in meta["demos"]) + " |")
    eff = {(e["task"], e["p"]): e for e in meta["efficiency"]}
    ratios = ["| task | scratch plateau (p = 0.5) | scratch needs | frozen + map needs (ratio) | at p = 1.0: scratch "
              "needs, frozen + map needs (ratio) |", "|---|---|---|---|---|"]

    for task in meta["tasks"]:
        e, f = eff[task, 0.5], eff[task, 1.0]
        ratios.append(f"| {task} | {e['scratch_plateau']:.0f}% | {_needs(e, 'scratch')} | {_needs(e, 'transfer')} "
                      f"({_ratio(e['ratios']['transfer'])}) | {_needs(f, 'scratch')}, {_needs(f, 'transfer')} "
                      f"({_ratio(f['ratios']['transfer'])}) |")
    at_half = [e for e in meta["efficiency"] if e["p"] == 0.5]
    met = [e["task"] for e in at_half if (e["ratios"]["transfer"] or 0) >= 2]
    ceiling = [e["task"] for e in at_half if e["demos_needed"]["scratch"] == min(meta["demos"])]
    steps = json.loads((results / "transfer_steps" / "summary.json").read_text())
    if (steps["pretrained"], steps["machine"]["cpu"]) != (meta["pretrained"], meta["machine"]["cpu"]):
        raise ValueError("results/transfer_wider10 and results/transfer_steps adapted different beliefs or ran on "
                         f"different CPUs ({meta['pretrained']}, {meta['machine']['cpu']} against "
                         f"{steps['pretrained']}, {steps['machine']['cpu']}): their counts do not add up")
    four = [e for e in steps["efficiency_last_step"] if e["p"] == 0.5]
    met_four = [e["task"] for e in four if (e["ratios"]["transfer"] or 0) >= 2]
    total, every = len(met) + len(met_four), len(at_half) + len(four)
    never = sum(e["demos_needed"]["transfer"] is None for e in [*at_half, *four])
    return ("\n".join(lines) + f"\n\nSuccess (%) at iid p = 0.5 [Wilson 95%], {len(meta['seeds'])} seeds x "
            f"{meta['episodes']} test episodes a cell, {meta['steps']} training steps for every variant.\n\n"
            + "\n".join(ratios)
            + "\n\nDemos to reach 90% of the from-scratch plateau (its best over the N grid) and the ratio scratch / "
            f"transfer. Frozen + map is >= 2x at p = 0.5 on {len(met)} of {len(at_half)} of these tasks"
            + (f" ({', '.join(met)})" if met else "") + f"; scratch reaches its bar with {min(meta['demos'])} demo on "
            f"{len(ceiling)} of them, where no ratio above 1 can be read on this grid. With the four held-out tasks "
            f"of `make results-transfer-steps` at {meta['steps']} steps (the same belief checkpoint, the same CPU "
            f"model: {len(met_four)} of {len(four)}), {total} of {every} held-out tasks reach 2x, and on {never} of "
            f"the {every} the frozen belief never reaches scratch's bar. The issue's count of three is "
            + (f"reached only over a set widened after the first four fell short ({total / every:.0%} of the "
               f"tasks against {len(met_four) / len(four):.0%} of those four), so it is not counted as met"
               if total >= 3 and len(met_four) < 3 else
               "met on the first four" if len(met_four) >= 3 else "missed")
            + ".\n\n"
            f"`{meta['command']}` ({_wall(meta)}; {meta['machine']['cpu']}; `make results-transfer-wider10`; "
            "[results/transfer_wider10/](results/transfer_wider10/summary.md))\n")


def transfer_no_prev14(results: Path) -> str:
    """The five-task belief at the settings the validation split now chooses (no a_{t-1}) on all fourteen held-out
    tasks, beside the same tasks' runs with a_{t-1} (transfer_wider10 and transfer_steps' 1,000-step runs): success
    against N demos at p = 0.5, demos needed and ratio per task under both, and the counts."""
    meta = json.loads((results / "transfer_no_prev14" / "summary.json").read_text())
    wider = json.loads((results / "transfer_wider10" / "summary.json").read_text())
    steps = json.loads((results / "transfer_steps" / "summary.json").read_text())
    cpus = {meta["machine"]["cpu"], wider["machine"]["cpu"], steps["machine"]["cpu"]}
    if len(cpus) > 1:
        raise ValueError(f"results/transfer_no_prev14, transfer_wider10 and transfer_steps ran on different CPUs "
                         f"({sorted(cpus)}): their runs are not set side by side")

    def recipe(m: dict) -> dict:
        """What must match for the rows to differ by a_{t-1} alone: the belief's recipe and the test protocol."""
        policy = {k: v for k, v in m["settings"]["policy"].items() if k != "observer_input_prev_action"}
        return {**{k: v for k, v in m["settings"].items() if k not in ("candidate", "policy")}, "policy": policy,
                **{k: m[k] for k in ("belief", "belief_seeds", "steps", "episodes", "seeds", "demos")}}

    for name, other in (("transfer_wider10", wider), ("transfer_steps", steps)):
        if recipe(other) != recipe(meta):
            raise ValueError(f"results/{name} and results/transfer_no_prev14 differ in more than a_{{t-1}}: "
                             f"{recipe(other)} against {recipe(meta)}")
    if meta["settings"]["policy"].get("observer_input_prev_action", True):
        raise ValueError("results/transfer_no_prev14's belief takes a_{t-1}: its candidate is "
                         f"{meta['settings']['candidate']}")
    cells = pd.DataFrame(meta["cells"]).query("p == 0.5")
    lines = ["| task | variant | " + " | ".join(f"N={n}" for n in meta["demos"]) + " |",
             "|---|---|" + "---|" * len(meta["demos"])]
    for task in meta["tasks"]:
        for v in ("scratch", "transfer"):
            row = cells[(cells.task == task) & (cells.variant == v)].set_index("demos")
            lines.append(f"| {task} | {STEPS_LABELS[v]} | " + " | ".join(
                f"{row.loc[n, 'success']:.0f} [{row.loc[n, 'low']:.0f}-{row.loc[n, 'high']:.0f}]"
                for n in meta["demos"]) + " |")
    now = {(e["task"], e["p"]): e for e in meta["efficiency"]}
    before = {(e["task"], e["p"]): e for e in [*wider["efficiency"], *steps["efficiency_last_step"]]}
    missing = [t for t in meta["tasks"] if (t, 0.5) not in before]
    if missing:
        raise ValueError(f"no run with a_{{t-1}} for {missing} in results/transfer_wider10 or transfer_steps")

    ratios = ["| task | p = 0.5, with a_{t-1}: scratch needs, frozen + map needs (ratio) | without: scratch needs, "
              "frozen + map needs (ratio) | scratch plateau at p = 1.0, with / without |", "|---|---|---|---|"]
    for task in meta["tasks"]:
        b, e = before[task, 0.5], now[task, 0.5]
        ratios.append(f"| {task} | {_needs(b, 'scratch')}, {_needs(b, 'transfer')} "
                      f"({_ratio(b['ratios']['transfer'])}) | {_needs(e, 'scratch')}, {_needs(e, 'transfer')} "
                      f"({_ratio(e['ratios']['transfer'])}) | "
                      f"{before[task, 1.0]['scratch_plateau']:.0f} / {now[task, 1.0]['scratch_plateau']:.0f} |")
    four = [t for t in meta["tasks"] if t in FIRST_FOUR]

    def met(table: dict, tasks) -> list[str]:
        return [t for t in tasks if (table[t, 0.5]["ratios"]["transfer"] or 0) >= 2]

    met_now, met_before = met(now, meta["tasks"]), met(before, meta["tasks"])
    # the stricter reading: frozen + map without a_{t-1} against whichever scratch (with or without it) needs fewer
    # demos to reach its own bar, the belief's curve read at that scratch's bar
    old_cells = pd.DataFrame([*wider["cells"], *steps["cells_last_step"]]).query("p == 0.5")

    def curve(frame: pd.DataFrame, task: str, v: str) -> pd.Series:
        return frame[(frame.task == task) & (frame.variant == v)].set_index("demos")["success"].sort_index()

    from transfer import first_at_bar

    strict = []
    for task in meta["tasks"]:
        belief = curve(cells, task, "transfer")
        reads = []
        for scratch in (curve(cells, task, "scratch"), curve(old_cells, task, "scratch")):
            bar = 0.9 * scratch.max()
            reads.append((first_at_bar(scratch, bar), first_at_bar(belief, bar)))
        scratch_needs, belief_needs = min(reads, key=lambda r: (r[0] is None, r[0] or 0))
        if scratch_needs and belief_needs and scratch_needs / belief_needs >= 2:
            strict.append(task)
    never = [t for t in meta["tasks"] if now[t, 0.5]["demos_needed"]["transfer"] is None]
    met_four = met(now, four)
    verdict = ("met on the first four held-out tasks" if len(met_four) >= 3 else
               f"reached only over the set widened after the first four fell short ({len(met_four)} of {len(four)} "
               "of those), so it is not counted as met" if len(met_now) >= 3 else "missed")
    return ("\n".join(lines) + f"\n\nSuccess (%) at iid p = 0.5 [Wilson 95%] without a_{{t-1}}, "
            f"{len(meta['seeds'])} seeds x {meta['episodes']} test episodes a cell, {meta['steps']} training steps "
            "for both variants.\n\n" + "\n".join(ratios)
            + "\n\nDemos to reach 90% of the from-scratch plateau at p = 0.5 (its best over the N grid) and the ratio "
            "scratch / frozen + map, for the belief and scratch rows with a_{t-1} (`make results-transfer-wider10` and "
            "`make results-transfer-steps`' 1,000-step runs) and without it (this run; same pretraining tasks, "
            f"recipe and seed, same CPU model). Without a_{{t-1}} frozen + map is >= 2x at p = 0.5 on "
            f"{len(met_now)} of {len(meta['tasks'])}" + (f" ({', '.join(met_now)})" if met_now else "")
            + f", against {len(met_before)} of {len(meta['tasks'])} with it"
            + (f" ({', '.join(met_before)})" if met_before else "")
            + f"; it never reaches scratch's bar on {len(never)} of the {len(meta['tasks'])}. Against whichever "
            "scratch row, with or without a_{t-1}, needs fewer demos to reach its own bar (the belief's curve read at "
            f"that bar), it is >= 2x on {len(strict)} of {len(meta['tasks'])}"
            + (f" ({', '.join(strict)})" if strict else "") + f". The issue's count of three is {verdict}.\n\n"
            f"`{meta['command']}` ({_wall(meta)}; {meta['machine']['cpu']}; `make results-transfer-no-prev14`; "
            "[results/transfer_no_prev14/](results/transfer_no_prev14/summary.md))\n")



def transfer_wide36(results: Path) -> str:
    """A belief of every MT50 task but the fourteen held out, by transfer_no_prev14's recipe, frozen + map on the
    fourteen beside that run's from-scratch rows and five-task belief: success against N demos at p = 0.5, demos
    needed and ratio per task for both beliefs, and the counts."""
    meta = json.loads((results / "transfer_wide36" / "summary.json").read_text())
    five = json.loads((results / "transfer_no_prev14" / "summary.json").read_text())
    if meta["machine"]["cpu"] != five["machine"]["cpu"]:
        raise ValueError(f"results/transfer_wide36 and transfer_no_prev14 ran on different CPUs "
                         f"({meta['machine']['cpu']}, {five['machine']['cpu']}): their rows are not set side by side")

    def recipe(m: dict) -> dict:
        """What must match for the rows to differ by the pretraining tasks alone."""
        return {**{k: v for k, v in m["settings"].items()
                   if k not in ("pretraining_tasks", "pretraining_expert_success", "expert_aim")},
                **{k: m[k] for k in ("steps", "episodes", "seeds", "demos", "tasks")}}

    if recipe(meta) != recipe(five):
        raise ValueError(f"results/transfer_wide36 and transfer_no_prev14 differ in more than the pretraining tasks: "
                         f"{recipe(meta)} against {recipe(five)}")
    scratch = [pd.DataFrame(m["cells"]).query("variant == 'scratch'").reset_index(drop=True) for m in (meta, five)]
    if not scratch[0].equals(scratch[1]):
        raise ValueError("results/transfer_wide36's from-scratch cells are not transfer_no_prev14's: the run did not "
                         "share its work folder")
    cells = pd.DataFrame(meta["cells"]).query("p == 0.5 and variant == 'transfer'")
    lines = ["| task | " + " | ".join(f"N={n}" for n in meta["demos"]) + " |", "|---|" + "---|" * len(meta["demos"])]
    for task in meta["tasks"]:
        row = cells[cells.task == task].set_index("demos")
        lines.append(f"| {task} | " + " | ".join(
            f"{row.loc[n, 'success']:.0f} [{row.loc[n, 'low']:.0f}-{row.loc[n, 'high']:.0f}]"
            for n in meta["demos"]) + " |")
    wide = {e["task"]: e for e in meta["efficiency"] if e["p"] == 0.5}
    narrow = {e["task"]: e for e in five["efficiency"] if e["p"] == 0.5}

    n_tasks = len(meta["settings"]["pretraining_tasks"])
    ratios = [f"| task | scratch needs | 5 tasks: frozen + map needs (ratio) | {n_tasks} tasks: frozen + map needs "
              "(ratio) |", "|---|---|---|---|"]
    for task in meta["tasks"]:
        a, b = narrow[task], wide[task]
        ratios.append(f"| {task} | {_needs(a, 'scratch')} | {_needs(a, 'transfer')} "
                      f"({_ratio(a['ratios']['transfer'])}) | {_needs(b, 'transfer')} "
                      f"({_ratio(b['ratios']['transfer'])}) |")

    def met(table: dict, tasks) -> list[str]:
        return [t for t in tasks if (table[t]["ratios"]["transfer"] or 0) >= 2]

    four = [t for t in meta["tasks"] if t in FIRST_FOUR]
    met_wide, met_narrow, met_four = met(wide, meta["tasks"]), met(narrow, meta["tasks"]), met(wide, four)
    rows = {"scratch": (five, "scratch"), "five-task frozen + map": (five, "transfer"),
            f"{n_tasks}-task frozen + map": (meta, "transfer")}
    by_n = ["| over the fourteen, p = 0.5 | " + " | ".join(f"N={n}" for n in meta["demos"]) + " |",
            "|---|" + "---|" * len(meta["demos"])]
    for label, (m, v) in rows.items():
        frame = pd.DataFrame(m["cells"]).query(f"p == 0.5 and variant == '{v}'").groupby("demos")["success"]
        by_n.append(f"| {label}: mean (min) | " + " | ".join(
            f"{frame.mean()[n]:.0f} ({frame.min()[n]:.0f})" for n in meta["demos"]) + " |")
    never = [t for t in meta["tasks"] if wide[t]["demos_needed"]["transfer"] is None]
    experts = meta["settings"]["pretraining_expert_success"]
    worst = min(experts, key=experts.get)
    verdict = "met" if len(met_four) >= 3 else "missed"
    return ("\n".join(lines) + f"\n\nSuccess (%) at iid p = 0.5 [Wilson 95%] of the {n_tasks}-task belief, frozen + "
            f"map, {len(meta['seeds'])} seeds x {meta['episodes']} test episodes a cell, {meta['steps']} training "
            "steps; the from-scratch and five-task rows are in the block above.\n\n" + "\n".join(by_n)
            + "\n\nSuccess (%) per N, its mean and its minimum over the fourteen held-out tasks (each task's cell "
            "pools its seeds).\n\n" + "\n".join(ratios)
            + "\n\nDemos to reach 90% of the from-scratch plateau at p = 0.5 (its best over the N grid) and the ratio "
            "scratch / frozen + map, for the five-task belief (`make results-transfer-no-prev14`) and the "
            f"{n_tasks}-task one, both measured against the same from-scratch runs (the same work folder; the cells "
            f"are checked equal), the same recipe, seed and CPU model. The {n_tasks}-task belief is >= 2x at p = 0.5 "
            f"on {len(met_wide)} of {len(meta['tasks'])}" + (f" ({', '.join(met_wide)})" if met_wide else "")
            + f", against {len(met_narrow)} of {len(meta['tasks'])} for the five-task one; it never reaches scratch's "
            f"bar on {len(never)} of the {len(meta['tasks'])}" + (f" ({', '.join(never)})" if never else "")
            + f". On the first four held-out tasks, where the rule fixed before these runs counts the target, it is "
            f"{len(met_four)} of 4: {verdict}. Its pretraining demos keep every scripted episode; the experts "
            f"succeeded on {min(experts.values()) * 100:.0f}% ({worst}) to "
            f"{max(experts.values()) * 100:.0f}% of them.\n\n"
            f"`{meta['command']}` ({_wall(meta)}; {meta['machine']['cpu']}; `make results-transfer-wide36`; "
            "[results/transfer_wide36/](results/transfer_wide36/summary.md))\n")


def transfer_wide36_seeds(results: Path) -> str:
    """The 36-task recipe pretrained with another training seed, adapted the same way against the same from-scratch
    runs: demos needed and ratio per task for both pretraining seeds, and each seed's counts."""
    from membot.protocols import TRAIN_SEED  # the base run's belief: results/transfer_wide36 set no other

    base = json.loads((results / "transfer_wide36" / "summary.json").read_text())
    meta = json.loads((results / "transfer_wide36_seeds" / "summary.json").read_text())
    if meta["machine"]["cpu"] != base["machine"]["cpu"]:
        raise ValueError(f"results/transfer_wide36_seeds and transfer_wide36 ran on different CPUs "
                         f"({meta['machine']['cpu']}, {base['machine']['cpu']})")
    same = ("settings", "steps", "episodes", "seeds", "demos", "tasks", "belief")
    differ = [k for k in same if meta[k] != base[k]]
    if differ:
        raise ValueError(f"results/transfer_wide36_seeds and transfer_wide36 differ in {differ}")
    scratch = [pd.DataFrame(m["cells"]).query("variant == 'scratch'").reset_index(drop=True) for m in (meta, base)]
    if not scratch[0].equals(scratch[1]):
        raise ValueError("results/transfer_wide36_seeds' from-scratch cells are not transfer_wide36's")
    seeds = sorted(v for v in meta["variants"] if v.startswith("transfer_b"))
    first = {e["task"]: e for e in base["efficiency"] if e["p"] == 0.5}
    other = {e["task"]: e for e in meta["efficiency"] if e["p"] == 0.5}
    columns = [(str(TRAIN_SEED), first, "transfer")] + [(v.removeprefix("transfer_b"), other, v) for v in seeds]
    lines = ["| task | scratch needs | " + " | ".join(f"pretraining seed {k}: needs (ratio)" for k, _, _ in columns)
             + " |", "|---|---|" + "---|" * len(columns)]
    for task in meta["tasks"]:
        lines.append(f"| {task} | {_needs(first[task], 'scratch')} | " + " | ".join(
            f"{_needs(table[task], v)} ({_ratio(table[task]['ratios'][v])})"
            for _, table, v in columns) + " |")
    four = [t for t in meta["tasks"] if t in FIRST_FOUR]
    counts = []
    for k, table, v in columns:
        met = [t for t in meta["tasks"] if (table[t]["ratios"][v] or 0) >= 2]
        never = [t for t in meta["tasks"] if table[t]["demos_needed"][v] is None]
        counts.append(f"Pretraining seed {k}: >= 2x on {len(met)} of {len(meta['tasks'])}, "
                      f"{sum(t in four for t in met)} of the first four, never at the bar on {len(never)}")
    both = [t for t in meta["tasks"] if all((table[t]["ratios"][v] or 0) >= 2 for _, table, v in columns)]
    return ("\n".join(lines) + "\n\nDemos to reach 90% of the from-scratch plateau at p = 0.5 and the ratio "
            f"scratch / frozen + map, for the {len(base['settings']['pretraining_tasks'])}-task recipe pretrained "
            f"with {len(columns)} training seeds (the same tasks, demos, settings and steps), each adapted on the "
            "same N demos and seeds against the same from-scratch runs (their cells checked equal). "
            + "; ".join(counts) + f". >= 2x under {'both' if len(columns) == 2 else 'every'} seed"
            f"{'s' if len(columns) == 2 else ''}: {len(both)} of "
            f"{len(meta['tasks'])}" + (f" ({', '.join(both)})" if both else "") + ".\n\n"
            f"`{meta['command']}` ({_wall(meta)}; {meta['machine']['cpu']}; `make results-transfer-wide36-seeds`; "
            "[results/transfer_wide36_seeds/](results/transfer_wide36_seeds/summary.md))\n")


def _run_minutes(meta: dict) -> float:
    """Minutes of finetuning that the runs' logs record, over resumes: a rerun that reuses them takes seconds."""
    return sum(r["seconds"] for r in meta["speed"]) / 60


ONLINE_LABELS = {"transfer": "frozen + map", "scratch": "scratch", "new_head": "new head, online only"}


def transfer_online(results: Path) -> str:
    """Online adaptation: success at p = 0.5 against env steps of recurrent SAC from each start, and the env-step
    ratio per held-out task."""
    meta = json.loads((results / "transfer_online" / "summary.json").read_text())
    cells = pd.DataFrame(meta["cells"])
    steps = sorted(cells.env_steps.unique())
    variants = [v for v in ONLINE_LABELS if v in meta["variants"]]
    lines = ["| task | start | " + " | ".join(f"{s:,}" for s in steps) + " |", "|---|---|" + "---|" * len(steps)]
    for task in meta["tasks"]:
        for v in variants:
            row = cells[(cells.task == task) & (cells.variant == v)].set_index("env_steps")
            if row.empty:  # a start run on some tasks only (--transfer-tasks)
                continue
            lines.append(f"| {task} | {ONLINE_LABELS[v]} | " + " | ".join(
                f"{row.loc[s, 'success']:.0f} [{row.loc[s, 'low']:.0f}-{row.loc[s, 'high']:.0f}]"
                if s in row.index else "-" for s in steps) + " |")
    ratios = []
    for e in meta["efficiency"]:
        need = e["env_steps_needed"]
        texts = []
        for v, r in e["ratios"].items():
            if r is None:
                texts.append(f"{ONLINE_LABELS[v]} n/a ({'scratch' if need['scratch'] is None else v} never reaches it)")
            elif r == float("inf"):
                texts.append(f"{ONLINE_LABELS[v]} at the bar before any env step, scratch after {need['scratch']:,}")
            elif need["scratch"] == 0:
                texts.append(f"{ONLINE_LABELS[v]} 0x (scratch at the bar before any env step)")
            else:
                texts.append(f"{ONLINE_LABELS[v]} {_ratio(r)} ({need['scratch']:,} / {need[v]:,} env steps)")
        ratios.append(f"- {e['task']}: bar {e['bar']:.0f}% (scratch's best {e['scratch_plateau']:.0f}%); "
                      + "; ".join(texts))
    if "at_target" in meta:
        ratios.append("- at >= 2x (the target asks for three tasks): " + "; ".join(
            f"{ONLINE_LABELS[v]} {len(a['tasks'])} of {a['of']}" + (f" ({', '.join(a['tasks'])})" if a["tasks"] else "")
            for v, a in meta["at_target"].items()))
    return ("\n".join(lines) + f"\n\nSuccess (%) at iid p = {meta['p']} [Wilson 95%] against env steps online, "
            f"pooled over {len(meta['seeds'])} seeds x {meta['eval_episodes']} test episodes an evaluation; env step "
            f"0 is the offline start ({meta['demos']} demos, {meta['env_steps']:,} env steps a run). Env-step ratio "
            "(from scratch / from the start, to reach 90% of scratch's best evaluation):\n\n" + "\n".join(ratios)
            + f"\n\n`{meta['command']}` ({_wall(meta)}, the runs' own logs {_run_minutes(meta):.0f} min of "
            f"finetuning; {meta['machine']['cpu']}; `make results-transfer-online`; "
            "[results/transfer_online/](results/transfer_online/summary.md))\n")


CROSS_BELIEFS = (("transfer_robomimic3", "robosuite -> MetaWorld"), ("transfer_metaworld5", "MetaWorld -> robosuite"),
                 ("transfer_metaworld5_no_prev", "MetaWorld -> robosuite, no a_{t-1}"),
                 ("transfer_robomimic3_no_prev", "robosuite -> MetaWorld, no a_{t-1}"),
                 ("transfer_both8", "MetaWorld + robosuite -> MetaWorld"),
                 ("transfer_both8_no_prev", "MetaWorld + robosuite -> MetaWorld, no a_{t-1}"))
CROSS_LABELS = {"transfer": "frozen", "transfer_finetune": "finetuned"}


def _every_frame_baselines(cells: pd.DataFrame, meta: dict) -> str:
    """The from-scratch MEMBOT and memoryless rows at p = 1.0 and the largest N, per task: what the data allows each
    baseline with nothing missing, so that a MEMBOT row far below the memoryless one shows."""
    n, texts = max(meta["demos"]), []
    for task in meta["tasks"]:
        parts = []
        for v, label in (("scratch", "MEMBOT"), ("memoryless", "memoryless")):
            c = cells[(cells.task == task) & (cells.variant == v) & (cells.demos == n) & (cells.p == 1.0)]
            if len(c):
                parts.append(f"{label} {c.success.iloc[0]:.0f} [{c.low.iloc[0]:.0f}-{c.high.iloc[0]:.0f}]")
        texts.append(f"{task} " + ", ".join(parts))
    return "; ".join(texts)


def transfer_cross(results: Path) -> str:
    """Cross-source transfer at p = 0.5: a belief pretrained on one simulator, the held-out tasks of the other as a
    new source, against the same rows from scratch; both directions, each where its results exist."""
    lines = ["| direction | task | N | scratch | memoryless | " + " | ".join(CROSS_LABELS.values()) + " |",
             "|---|---|---|---|---|" + "---|" * len(CROSS_LABELS)]
    summary, found = [], []
    for folder, direction in CROSS_BELIEFS:
        path = results / folder / "summary.json"
        if not path.is_file():
            summary.append(f"- {direction}: not measured (`make {make_target(folder)}`)")
            continue
        meta = json.loads(path.read_text())
        found.append(meta)
        cells = pd.DataFrame(meta["cells"]).query("p == 0.5")
        for task in meta["tasks"]:
            for n in meta["demos"]:
                row = []
                for v in ("scratch", "memoryless", *CROSS_LABELS):
                    c = cells[(cells.task == task) & (cells.variant == v) & (cells.demos == n)]
                    row.append(f"{c.success.iloc[0]:.0f} [{c.low.iloc[0]:.0f}-{c.high.iloc[0]:.0f}]" if len(c)
                               else "-")
                lines.append(f"| {direction} | {task} | {n} | " + " | ".join(row) + " |")
        ratios = [e for e in meta["efficiency"] if e["p"] == 0.5]
        for v, label in ((v, label) for v, label in CROSS_LABELS.items() if v in meta["variants"]):
            text = ", ".join(f"{e['task']} {_ratio(e['ratios'][v])}" for e in ratios)
            summary.append(f"- {direction}, {label}: {text}")
        summary.append(f"  with every frame (p = 1.0) at N = {max(meta['demos'])}, from scratch: "
                       + _every_frame_baselines(pd.DataFrame(meta["cells"]), meta))
        summary.append(f"  (pretrained on {', '.join(meta['settings']['pretraining_tasks'])}; `{meta['command']}`, "
                       f"{meta['wall_time_s'] / 60:.1f} min; [results/{folder}/](results/{folder}/summary.md))")
    if not found:
        return "Not measured yet.\n\n" + "\n".join(summary) + "\n"
    scale = ", ".join(f"{len(m['seeds'])} seeds x {m['episodes']} test episodes a cell" for m in found)
    return ("\n".join(lines) + f"\n\nSuccess (%) at iid p = 0.5 [Wilson 95%] ({scale}; "
            f"{found[0]['steps']} training steps for every variant; frozen: a new head, and a new adapter for a new "
            "source or the input map for a known one). Sample-efficiency ratio at p = 0.5, as above "
            "(demos from scratch / with transfer to reach 90% of the from-scratch plateau; n/a: not reached):\n\n"
            + "\n".join(summary) + "\n")


def _gpu_bench(results: Path) -> dict:
    """``make bench-gpu``'s newest figures, from a CUDA run when one is committed, else from the CPU run."""
    for device in ("cuda", "cpu"):
        path = results / f"bench_gpu_{device}.json"
        if path.is_file():
            return json.loads(path.read_text())
    raise FileNotFoundError(f"no results/bench_gpu_*.json under {results}: run make bench-gpu")


def _repeats(preset: dict) -> str:
    """' (median of N runs)' where bench_backends repeated a preset's commands (results before that ran each once)."""
    n = preset.get("repeats", 1)
    return f" (median of {n})" if n > 1 else ""


def _times(ratio: float, target: float = 1.2) -> str:
    from membot.results import ratio_text

    return ratio_text(ratio, target)


def scaling(results: Path) -> str:
    """docs/scaling.md: the backends' wall times, pretraining and rollout throughput, the full preset's estimate."""
    b = json.loads((results / "bench_backends.json").read_text())
    f = b["ray_fixed_costs"]
    g = _gpu_bench(results)
    runs = "\n".join(f"| `{p['preset']}` ({p['episodes']} episodes) | {r['backend']}"
                     f"{' (joins a running instance)' if r.get('joined') else ''} | {r['workers']} | "
                     f"{r['wall_s']:.1f}{_repeats(p)} |" for p in b["presets"] for r in p["runs"])

    def ratio(p: dict, key: str = "") -> str:
        r = p[f"ray{key}_over_pool"]
        extra = p[f"ray{key}_overhead_s"]
        return (f"`{p['preset']}` **{_times(r, b['target_ray_over_pool'])}** ({abs(extra):.0f} s "
                f"{'more' if extra >= 0 else 'less'}: "
                f"{'met' if r <= b['target_ray_over_pool'] else 'missed'})")

    ratios = "; ".join(ratio(p) for p in b["presets"])
    if "ray_joined_over_pool" in b["presets"][0]:
        ratios += (". Joining an instance that `ray start --head` put up before the command, as on a cluster: "
                   + "; ".join(ratio(p, "_joined") for p in b["presets"]))
    speedups = "; ".join(f"`{p['preset']}` **{p['pool_speedup_1_to_2']:.2f}x**" for p in b["presets"])
    cpu = ""
    if "ray_extra_cpu_s" in b["presets"][0]:  # since 2026-12-22 the benchmark also counts the cores' busy time
        cpu = ("\nCounted as the cores' busy time, Ray's command costs more work, not only more waiting: "
               + "; ".join(f"`{p['preset']}` {p['ray_extra_cpu_s']:.0f} CPU-seconds more than the pool's" for p in
                           b["presets"])
               + f" (its spawned workers' imports and its own processes; {f['cpu_s']:.0f} CPU-seconds timed alone).")
    steps = {(r["observer"], r["window"]): r["steps_per_s"] for r in g["train_steps_per_s"]}
    observers = list(dict.fromkeys(o for o, _ in steps))
    train = "\n".join(f"| {o} | {steps[(o, 10)]:.2f} | {steps[(o, 150)]:.2f} |" for o in observers)
    e = g["full_preset_estimate"]
    est = "\n".join(f"| {n} | {v['train_h']:.1f} | {v['eval_h']:.1f} | {v['total_h']:.1f} |"
                     for n, v in e["machines"].items())
    what = ("a whole `membot eval-dropout` command, its imports included, that" if _whole_commands(b)
            else "one warm call that")
    return f"""**Backends** (`make bench-backends`, {b['machine']['cpu']}, {b['machine']['cores']} cores; each run is
{what} trains and evaluates from an empty work folder, the same episodes on every backend):

| preset | backend | workers | wall time (s) |
|---|---|---|---|
{runs}

Ray (its own local instance, started inside the run) over the process pool at 2 workers, target <=
{b['target_ray_over_pool']}x: {ratios}. The pool from 1 to 2 workers: {speedups} faster.
Ray's fixed costs, timed alone in the same run: start {f['start_s']:.1f} s, {f['workers']} fresh workers importing
the jobs' modules (LeRobot, torchvision, torch; a fork pool's workers inherit them) {f['workers_import_s']:.1f} s,
stop {f['stop_s']:.1f} s: {f['total_s']:.1f} s a run, whatever its size, so the ratio falls as runs grow.{cpu}

**Pretraining steps/s, batch {g['batch']}, on {g['device']}** ({g['card']}; `make bench-gpu`):

| observer | window 10 | window 150 |
|---|---|---|
{train}

Sweep rollout on {g['device']}, one process: **{g['rollout_env_steps_per_s_per_process']:.0f} env steps/s**.

**Estimated wall time of `--preset=full`** at these rates ({e['train_jobs']} pretraining jobs of 10,000 steps,
{e['cells']:,} cells x {e['episodes_per_cell']} episodes x {e['mean_episode_length']} steps, {e['workers_per_machine']}
worker processes a machine; model only, no start-up):

| machines | pretraining (h) | evaluation (h) | total (h) |
|---|---|---|---|
{est}

[results/bench_backends.md](../results/bench_backends.md), [results/bench_gpu_{g['device'].split(':')[0]}.md]\
(../results/bench_gpu_{g['device'].split(':')[0]}.md)
"""


# membot tune-dropout folders on robosuite tasks, each written by `make results-<name with dashes>`
TUNED_ROBOMIMIC = ("tuned_robomimic", "tuned_square", "tuned_square_dart", "tuned_square_dart3", "tuned_square_clean3",
                   "tuned_square_matrix3", "tuned_can_matrix3", "tuned_can_matrix3_prev",
                   "tuned_can_matrix_memoryless", "tuned_can_matrix_encoder", "tuned_square_matrix_encoder",
                   "tuned_square_matrix_memoryless",
                   "tuned_can_long", "tuned_can_sample", "tuned_can_val2",
                   "tuned_can_gmm", "tuned_square_matrix3_1000_x5",
                   "tuned_square_matrix3_1000_x5_memoryless", "tuned_square_matrix3_1000_x5_framestack",
                   "tuned_square_matrix3_1000_x5_partial30", "tuned_can_matrix3_partial30",
                   "tuned_lift_matrix3_1000_x5_partial30",
                   "tuned_lift_matrix3", "tuned_lift_matrix3_acting", "tuned_lift_matrix3_prev",
                   "tuned_lift_matrix3_1000_x5",
                   "tuned_lift_matrix3_1000_x5_val3", "tuned_lift_matrix3_1000_x5_memoryless",
                   "tuned_lift_matrix3_1000_x5_framestack")
RENDERERS = {"demo": demo, "headline": headline, "tuned": tuned,
             "tuned_tcp": functools.partial(tuned, name="tuned_tcp"),
             "tuned_tcp_gru": functools.partial(tuned_beside, name="tuned_tcp_gru", beside="tuned_tcp"),
             "tuned_tcp_gru_val3": functools.partial(tuned_beside, name="tuned_tcp_gru_val3", beside="tuned_tcp"),
             "new_tasks": new_tasks, "robomimic": robomimic,
             "robomimic_object": robomimic_object, "robomimic_pixels": robomimic_pixels, "paper": paper, "speed": speed,
             "scaling": scaling, "transfer": transfer, "transfer_online": transfer_online,
             "transfer_belief_seeds": transfer_belief_seeds,
             "transfer_steps": transfer_steps, "transfer_wider10": transfer_wider10,
             "transfer_no_prev14": transfer_no_prev14,
             "transfer_wide36": transfer_wide36,
             "transfer_wide36_seeds": transfer_wide36_seeds,
             "transfer_cross": transfer_cross, "pixels": pixels,
             **{name: functools.partial(tuned_robomimic, name=name) for name in TUNED_ROBOMIMIC},
             "square_sources3": functools.partial(runs3, runs=SQUARE_RUNS3, task="NutAssemblySquare"),
             "can_runs3": functools.partial(runs3, runs=CAN_RUNS3, task="PickPlaceCan",
                                            methods=("membot_lstm_partial10", "memoryless_encoder", "framestack4")),
             "can_matrix_rows": functools.partial(rows_against, runs=CAN_MATRIX_ROWS, task="PickPlaceCan"),
             "square_matrix_rows": functools.partial(rows_against, runs=SQUARE_MATRIX_ROWS, task="NutAssemblySquare"),
             "square_1000_rows": functools.partial(rows_against, runs=SQUARE_1000_ROWS, task="NutAssemblySquare"),
             "lift_1000_rows": functools.partial(rows_against, runs=LIFT_1000_ROWS, task="Lift"),
             "square_window_rows": functools.partial(rows_against, runs=SQUARE_WINDOW_ROWS, task="NutAssemblySquare",
                                                     reference="membot_lstm_partial30"),
             "can_window_rows": functools.partial(rows_against, runs=CAN_WINDOW_ROWS, task="PickPlaceCan",
                                                  reference="membot_lstm_partial30"),
             "lift_window_rows": functools.partial(rows_against, runs=LIFT_WINDOW_ROWS, task="Lift",
                                                   reference="membot_lstm_partial30"),
             "lift_window_validation": functools.partial(validation_beside, runs=LIFT_WINDOW_VALIDATION, task="Lift"),
             "square_window_validation": functools.partial(validation_beside, runs=SQUARE_WINDOW_VALIDATION,
                                                           task="NutAssemblySquare"),
             "outage_lengths": outage_lengths,
             **{f"encoder_runs_{task}": functools.partial(runs3, runs=runs, task=task,
                                                          methods=("membot_lstm_partial10", "memoryless_encoder"))
                for task, runs in ENCODER_RUNS.items()},
             "square_grasp": square_grasp, "square_sources": square_sources,
             **{name: functools.partial(pixels, name=name, target=make_target(name))
                for name in ("pixels_no_prev", *PIXEL_SEED_RUNS, "pixels_act")},
             "pixels_seeds": pixels_seeds}
# the files whose generated blocks this script keeps
DOCUMENTS = ("README.md", "docs/scaling.md", "docs/results-transfer.md", "docs/results-robosuite.md",
             "docs/results-pixels.md")
# a relative Markdown link target, which renderers write from the repository's root
LINK = re.compile(r"\]\((?!https?:|#|\.\./|/|mailto:)([^)#\s]+)(#[^)]*)?\)")


def relink(text: str, folder: str) -> str:
    """``text``'s root-relative links made relative to ``folder`` (a document's folder in the repository)."""
    if folder in ("", "."):
        return text

    def fix(match: re.Match) -> str:
        target = os.path.relpath(ROOT / match.group(1), ROOT / folder)
        return f"]({target}{'/' if match.group(1).endswith('/') else ''}{match.group(2) or ''})"

    return LINK.sub(fix, text)


def render(text: str, results: Path, folder: str = "") -> str:
    """``text`` with every generated block filled from ``results``; its links point from ``folder``."""
    def fill(match: re.Match) -> str:
        name = match.group("name")
        if name not in RENDERERS:
            raise KeyError(f"README block {name!r} has no renderer; known: {sorted(RENDERERS)}")
        return match.group(1) + relink(RENDERERS[name](results), folder) + match.group(4)

    return BLOCK.sub(fill, text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="exit 1 if the README is stale; write nothing")
    parser.add_argument("--readme", type=Path, default=None, help="one file to render (default: every file in "
                        "DOCUMENTS)")
    parser.add_argument("--results", type=Path, default=ROOT / "results")
    args = parser.parse_args(argv)
    stale = False
    for path in [args.readme] if args.readme else [ROOT / d for d in DOCUMENTS]:
        text = path.read_text()
        where = path.resolve().parent
        rendered = render(text, args.results, where.relative_to(ROOT).as_posix() if where.is_relative_to(ROOT) else "")
        if args.check and rendered != text:
            sys.stderr.write(f"{path} is stale against {args.results}: run python scripts/render_readme.py\n")
            stale = True
        elif not args.check:
            path.write_text(rendered)
    return int(stale)


if __name__ == "__main__":
    raise SystemExit(main())
