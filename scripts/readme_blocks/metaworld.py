"""The MetaWorld state blocks: the demo, the headline and tuned sweeps, the untuned new tasks, and the paper's
rows beside ours."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from readme_blocks.common import (
    in_method_order,
    make_target,
    met_text,
    method_label,
    retention_met_text,
    success_grid,
    wall_text,
)


def demo(results: Path) -> str:
    """`make demo`'s table: success with Wilson intervals, from the committed demo run."""
    folder = results / "demo"
    meta = json.loads((folder / "summary.json").read_text())
    text = (folder / "table_intervals.md").read_text()
    tables = text[text.index("| task |"):].strip()
    return (f"{tables}\n\n`{meta['command']}` ({wall_text(meta)}, {meta['machine']['cores']} cores; "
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
    for method in in_method_order(s["method"]):
        cells = []
        for task in tasks:
            c = s[(s["method"] == method) & (s["task"] == task)].set_index("p")["success_mean"]
            cells.append(f"{c.loc[0.5]:.0f} / {c.loc[1.0]:.0f}")
        ret = s[(s["method"] == method) & np.isclose(s["p"], 0.5)]["success_retention_mean"]
        lines.append(f"| {method_label(method)} | " + " | ".join(cells) + f" | {ret.min():.2f} ({ret.mean():.2f}) |")
    scale = meta["scale"]
    membot = [m for m in in_method_order(s["method"]) if m.startswith("membot")]
    half, full = s[np.isclose(s["p"], 0.5)], s[np.isclose(s["p"], 1.0)]
    worst_ret = {m: half[half["method"] == m]["success_retention_mean"].min() for m in membot}
    worst_full = {m: full[full["method"] == m].set_index("task")["success_mean"] for m in membot}
    ret_met = [m for m in membot if worst_ret[m] >= 0.9]
    full_met = [m for m in membot if worst_full[m].min() >= 95]
    best_ret = max(membot, key=lambda m: worst_ret[m])
    short = sorted({t for m in membot for t, v in worst_full[m].items() if v < 95})
    targets = (f"\n\nTargets, checked per task over the {len(membot)} MEMBOT variants: retention at p = 0.5 of at "
               f"least 0.9 on every task is met by {len(ret_met)} (best minimum: {worst_ret[best_ret]:.2f}, "
               f"{method_label(best_ret)}); "
               f"success of at least 95% at p = 1.0 on every task is met by {len(full_met)}"
               + (f" (tasks below it for some variant: {', '.join(short)})" if short else "") + ".")
    return ("Success (%) at p = 0.5 / 1.0, iid dropout, standard protocol (150-step episodes), mean over "
            f"{len(scale['seeds'])} evaluation seeds x {scale['episodes']} episodes on held-out positions:\n\n"
            + "\n".join(lines) + f"\n\n`{meta['command']}` ({wall_text(meta)}; "
            "[results/eval_dropout/standard/](results/eval_dropout/standard/))" + targets + "\n")


def _tuned_row(scores: pd.DataFrame, method: str, tasks: list[str], cells: list[str]) -> str:
    """One method's row of a tuned table: its leading ``cells``, then p = 1.0 / iid / burst per task and the minima
    over tasks of success and of each retention."""
    part = scores.loc[method].loc[tasks]
    retention = {mode: (part[mode] / part["clean"]).where(part["clean"] > 0, 0.0) for mode in ("iid", "burst")}
    row = [f"{r.clean:.0f} / {r.iid:.0f} / {r.burst:.0f}" for r in part.itertuples()]
    return (f"| {method_label(method)} | " + " | ".join([*cells, *row]) + f" | {part['clean'].min():.0f} | "
            f"{retention['iid'].min():.3f} | {retention['burst'].min():.3f} |")


def _tuned_note(method: str, target: dict) -> str:
    """A MEMBOT row's issue-16 targets, met or missed, as one line."""
    return (f"- {method_label(method)}: success at p = 1.0 on every task "
            f"{met_text(target['min_success_1'], 95, '.0f')}; "
            f"iid retention {retention_met_text(target, 'min_retention_iid', 0.9)}; burst retention "
            f"{retention_met_text(target, 'min_retention_burst', 0.7)}; " + _no_worse(target) + _per_train_seed(target))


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
    lines += [_tuned_row(scores, method, tasks, [sel["chosen"][method]]) for method in in_method_order(sel["chosen"])]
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
            f"{', '.join(method_label(m) for m in baselines)}.\n\n" + "\n".join(lines)
            + f"\n\n`{meta['command']}` ({wall_text(sel)}, validation runs included; "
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
              for method in own + in_method_order([m for m in sels[beside]["chosen"] if m not in own])]
    notes = [_tuned_note(method, r) for method, r in targets(records, p, own).items()]
    baselines = [m for m in MEMORYLESS if m in chosen]
    link = f"results/eval_dropout/{name}"
    candidates = ", ".join(f"`{c}`" for c in sels[name]["candidates"])
    return (f"Success (%) at p = 1.0 / iid p = {p} / burst p = {p} (L = {scale['burst_mean_outage']:g}) on the **test "
            f"split**, the same cells as `{beside}` ({sels[name]['test_episodes_per_cell']} episodes a cell, "
            f"{len(sels[name].get('train_seeds', [1000]))} training seeds pooled). Rows of `{name}` trained with "
            f"{candidates} ([selection.md]({link}/selection.md) has its validation scores); the rows of `{beside}` "
            "with the settings its validation split chose. Retention is success(p) / success(1.0) per task, each "
            f"column its minimum over tasks. Memoryless rows: {', '.join(method_label(m) for m in baselines)}.\n\n"
            + "\n".join(lines) + f"\n\n`{metas[name]['command']}` ({wall_text(sels[name])}, validation runs included; "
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


def new_tasks(results: Path) -> str:
    """The untuned pipeline on four MT1 tasks outside the five."""
    folder = results / "eval_dropout" / "new_tasks"
    table, meta, p = success_grid(folder)
    scale = meta["scale"]
    return (f"Success (%) at p = 1.0 [Wilson 95%] / iid p = {p} / burst p = {p}, test split, "
            f"{len(scale['seeds']) * scale['episodes']} episodes a cell, untuned: the cpu preset's settings "
            f"({scale['train_steps']} steps, lr {scale['lr']:g}, the paper's loss), {scale['demo_episodes']} demos per "
            f"task:\n\n{table}\n\n`make results-new-tasks` ({wall_text(meta)}; "
            "[results/eval_dropout/new_tasks/](results/eval_dropout/new_tasks/table_intervals.md))\n")


def paper(results: Path) -> str:
    """Ours beside the paper's Table 2 at p = 0.5: under the paper's protocol, and ours under the standard one."""
    from membot.evaluation.report import paper_column

    theirs = pd.read_csv(results / "paper" / "table2_absolute.csv", comment="#")
    theirs = theirs[theirs["metric"] == "success"]
    ours = {name: pd.read_csv(results / "eval_dropout" / name / "summary.csv") for name in ("paper", "standard")}
    meta = json.loads((results / "eval_dropout" / "paper" / "summary.json").read_text())
    lines = ["| method | task | paper (paper protocol, 50 steps) | ours, paper protocol (50 steps) "
             "| ours, standard protocol (150 steps) |", "|---|---|---|---|---|"]
    for method in in_method_order(ours["paper"]["method"]):
        for task in sorted(theirs["task"].unique()):
            row = theirs[(theirs["task"] == task) & (theirs["method"] == method_label(method))]
            if row.empty:
                continue
            cells = []
            for name in ("paper", "standard"):
                s = ours[name]
                hit = s[(s["method"] == method) & (s["task"] == f"{task}-v3") & (s["mode"] == "iid")
                        & np.isclose(s["p"], 0.5)]
                cells.append(f"{hit['success_mean'].iloc[0]:.0f}" if len(hit) else "-")
            lines.append(f"| {method_label(method)} | {task} | {row[paper_column(0.5)].iloc[0]:.0f} | "
                         + " | ".join(cells) + " |")
    return ("Success (%) at p = 0.5, iid dropout. Only the first two columns share a protocol "
            "([docs/protocol.md](docs/protocol.md)):\n\n" + "\n".join(lines)
            + f"\n\n`{meta['command']}` ({wall_text(meta)}; "
            "[results/eval_dropout/paper/](results/eval_dropout/paper/comparison_paper.md))\n")


def eval_offline(results: Path) -> str:
    """`make results-offline`: the action error on recorded demos beside the simulator's success, per method and p."""
    meta = json.loads((results / "eval_offline" / "beside_sim.json").read_text())
    off = {(s["checkpoint"], s["p"]): s for s in meta["offline"]}

    def err(s: dict, key: str) -> str:
        if s[key] is None or np.isnan(s[key]):
            return "-"
        return f"{s[key]:.2f} [{s[f'{key}_low']:.2f}-{s[f'{key}_high']:.2f}]"

    lines = ["| method | p | success in the simulator (%) | action error, every step | action error, dropped steps |",
             "|---|---|---|---|---|"]
    for r in sorted(meta["sim"], key=lambda r: (r["method"], r["p"])):
        s = off[r["method"], r["p"]]
        lines.append(f"| {method_label(r['method'])} | {r['p']} | {r['success']:.0f} [{r['low']:.0f}-"
                     f"{r['high']:.0f}] | {err(s, 'nmse')} | {err(s, 'nmse_dropped')} |")
    text = (results / "eval_offline" / "beside_sim.md").read_text()
    agreement = text[text.index("Agreement per p"):].strip()
    return ("\n".join(lines) + f"\n\n{agreement}\n\nSuccess: {meta['sweep_episodes']} test episodes a cell in the "
            "simulator, Wilson "
            f"95%. Action error: squared error over the dataset's action variance (1 = always acting the mean action) "
            f"on {meta['replayed']} recorded demos of {', '.join(meta['tasks'])} the checkpoints never saw, mean over "
            "episodes [95%]. `" + meta["command"] + f"` ({wall_text(meta)}; {meta['machine']['cpu']}; "
            "`make results-offline`; [results/eval_offline/](results/eval_offline/beside_sim.md))\n")


def eval_offline_methods(results: Path) -> str:
    """`make results-offline-methods`: six methods' success and action error per p, and how many of the pairs the
    simulator separates the error orders the same way."""
    meta = json.loads((results / "eval_offline_methods" / "beside_sim.json").read_text())
    ps = sorted({r["p"] for r in meta["sim"]})
    sim = {(r["method"], r["p"]): r for r in meta["sim"]}
    off = {(s["checkpoint"], s["p"]): s for s in meta["offline"]}
    methods = sorted({r["method"] for r in meta["sim"]}, key=lambda m: -sim[m, ps[0]]["success"])
    lines = ["| method | " + " | ".join(f"p = {p}: success (%) | error" for p in ps) + " |",
             "|---|" + "---|---|" * len(ps)]
    for m in methods:
        lines.append(f"| {method_label(m)} | " + " | ".join(
            f"{sim[m, p]['success']:.0f} [{sim[m, p]['low']:.0f}-{sim[m, p]['high']:.0f}] | {off[m, p]['nmse']:.3f}"
            for p in ps) + " |")
    lines += ["", "| p | pairs of methods apart in the simulator | the error orders them the same way | "
              "Spearman's rho |", "|---|---|---|---|"]
    for p in ps:
        here = [r for r in meta["pairs"] if r["p"] == p]
        rho = meta["spearman"][str(p)]
        lines.append(f"| {p} | {len(here)} | {sum(r['agree'] for r in here)} | "
                     + ("-" if rho is None else f"{rho:+.2f}") + " |")
    wrong = [r for r in meta["pairs"] if not r["agree"]]
    return ("\n".join(lines) + "\n\nOrdered the other way: " + ("none" if not wrong else "; ".join(
        f"p = {r['p']}, {method_label(r['ahead'])} {r['points']:.0f} points ahead of {method_label(r['behind'])}"
        for r in wrong)) + f". Success: {meta['sweep_episodes']} simulator episodes a cell, Wilson 95%; error: every "
        f"step of {meta['replayed']} recorded demos the checkpoints never saw, mean over episodes. `{meta['command']}` "
        f"({wall_text(meta)}; {meta['machine']['cpu']}; `make {meta['target']}`; "
        "[results/eval_offline_methods/](results/eval_offline_methods/beside_sim.md))\n")
