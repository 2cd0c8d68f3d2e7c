"""The transfer blocks: new tasks from a few demos (offline, online, across simulators)."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from readme_blocks.common import make_target, ratio_cell, wall_text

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
            text = ", ".join(f"{t} {ratio_cell(r)}" for t, r in got)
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
                     f"{c['demos_needed']['transfer'] or 'not reached'} ({ratio_cell(c['ratios']['transfer'])}) | "
                     f"{need['scratch'] or 'not reached'} | " + " | ".join(
                         f"{need[v] or 'not reached'} ({ratio_cell(e['ratios'][v])})" for v in beliefs) + " |")
    met = {str(TRAIN_SEED): sum((e["ratios"]["transfer"] or 0) >= 2 for e in committed.values())}
    met |= {v.removeprefix("transfer_b"): sum((e["ratios"][v] or 0) >= 2 for e in eff.values()) for v in beliefs}
    done = ", ".join(f"seed {k} on {m} of {len(eff)}" for k, m in met.items())
    return ("\n".join(lines) + f"\n\nDemos to reach 90% of the from-scratch plateau at iid p = 0.5, and the ratio "
            f"scratch / transfer ({len(meta['seeds'])} adaptation seeds x {meta['episodes']} test episodes a cell; "
            f"N in {first['demos']} for seed {TRAIN_SEED}, {meta['demos']} for the others, each against scratch "
            f"trained on its own machine: {first['machine']['cpu']} and {meta['machine']['cpu']}). >= 2x: {done}; "
            f"the target (three of four) is met by {sum(m >= 3 for m in met.values())} of {len(met)} beliefs.\n\n"
            f"`{meta['command']}` ({wall_text(meta)}; `make results-transfer-belief-seeds`; "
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
                          f"{x['demos_needed'][v] or 'not reached'} ({ratio_cell(x['ratios'][v])})"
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
            f"`{meta['command']}` ({wall_text(meta)}; {meta['machine']['cpu']}; `make results-transfer-steps`; "
            "[results/transfer_steps/](results/transfer_steps/summary.md))\n")


def _demo_table(cells: pd.DataFrame, tasks: list[str], demos: list[int],
                variants: tuple[str, ...] | list[str] | None = None) -> list[str]:
    """Markdown lines: success [Wilson 95%] at each number of demos, one row per task (and per variant, where
    ``variants`` are given; otherwise ``cells`` hold one variant)."""
    lines = ["| task | " + ("variant | " if variants else "") + " | ".join(f"N={n}" for n in demos) + " |",
             "|---|" + ("---|" if variants else "") + "---|" * len(demos)]
    for task in tasks:
        for v in variants or (None,):
            mine = cells[(cells.task == task) & ((cells.variant == v) if v else True)].set_index("demos")
            lines.append(f"| {task} | " + (f"{STEPS_LABELS[v]} | " if v else "") + " | ".join(
                f"{mine.loc[n, 'success']:.0f} [{mine.loc[n, 'low']:.0f}-{mine.loc[n, 'high']:.0f}]"
                for n in demos) + " |")
    return lines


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
    lines = _demo_table(cells, meta["tasks"], meta["demos"], variants)
    eff = {(e["task"], e["p"]): e for e in meta["efficiency"]}
    ratios = ["| task | scratch plateau (p = 0.5) | scratch needs | frozen + map needs (ratio) | at p = 1.0: scratch "
              "needs, frozen + map needs (ratio) |", "|---|---|---|---|---|"]

    for task in meta["tasks"]:
        e, f = eff[task, 0.5], eff[task, 1.0]
        ratios.append(f"| {task} | {e['scratch_plateau']:.0f}% | {_needs(e, 'scratch')} | {_needs(e, 'transfer')} "
                      f"({ratio_cell(e['ratios']['transfer'])}) | {_needs(f, 'scratch')}, {_needs(f, 'transfer')} "
                      f"({ratio_cell(f['ratios']['transfer'])}) |")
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
            f"`{meta['command']}` ({wall_text(meta)}; {meta['machine']['cpu']}; `make results-transfer-wider10`; "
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
    lines = _demo_table(cells, meta["tasks"], meta["demos"], ("scratch", "transfer"))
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
                      f"({ratio_cell(b['ratios']['transfer'])}) | {_needs(e, 'scratch')}, {_needs(e, 'transfer')} "
                      f"({ratio_cell(e['ratios']['transfer'])}) | "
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
            f"`{meta['command']}` ({wall_text(meta)}; {meta['machine']['cpu']}; `make results-transfer-no-prev14`; "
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
    lines = _demo_table(cells, meta["tasks"], meta["demos"])
    wide = {e["task"]: e for e in meta["efficiency"] if e["p"] == 0.5}
    narrow = {e["task"]: e for e in five["efficiency"] if e["p"] == 0.5}

    n_tasks = len(meta["settings"]["pretraining_tasks"])
    ratios = [f"| task | scratch needs | 5 tasks: frozen + map needs (ratio) | {n_tasks} tasks: frozen + map needs "
              "(ratio) |", "|---|---|---|---|"]
    for task in meta["tasks"]:
        a, b = narrow[task], wide[task]
        ratios.append(f"| {task} | {_needs(a, 'scratch')} | {_needs(a, 'transfer')} "
                      f"({ratio_cell(a['ratios']['transfer'])}) | {_needs(b, 'transfer')} "
                      f"({ratio_cell(b['ratios']['transfer'])}) |")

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
            f"`{meta['command']}` ({wall_text(meta)}; {meta['machine']['cpu']}; `make results-transfer-wide36`; "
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
            f"{_needs(table[task], v)} ({ratio_cell(table[task]['ratios'][v])})"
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
            f"`{meta['command']}` ({wall_text(meta)}; {meta['machine']['cpu']}; `make results-transfer-wide36-seeds`; "
            "[results/transfer_wide36_seeds/](results/transfer_wide36_seeds/summary.md))\n")


def _run_minutes(meta: dict) -> float:
    """Minutes of finetuning that the runs' logs record, over resumes: a rerun that reuses them takes seconds."""
    return sum(r["seconds"] for r in meta["speed"]) / 60


ONLINE_LABELS = {"transfer": "frozen + map", "scratch": "scratch", "new_head": "new head, online only"}


def transfer_online(results: Path, folder: str = "transfer_online") -> str:
    """Online adaptation: success at the run's p against env steps of recurrent SAC from each start, and the env-step
    ratio per held-out task (the issue's target is at p = 0.5)."""
    meta = json.loads((results / folder / "summary.json").read_text())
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
                who = "scratch never reaches" if need["scratch"] is None else "never reaches"
                texts.append(f"{ONLINE_LABELS[v]} n/a ({who} the bar in {meta['env_steps']:,} env steps)")
            elif r == float("inf"):
                texts.append(f"{ONLINE_LABELS[v]} at the bar before any env step, scratch after {need['scratch']:,}")
            elif need["scratch"] == 0:
                texts.append(f"{ONLINE_LABELS[v]} 0x (scratch at the bar before any env step)")
            else:
                texts.append(f"{ONLINE_LABELS[v]} {ratio_cell(r)} ({need['scratch']:,} / {need[v]:,} env steps)")
        ratios.append(f"- {e['task']}: bar {e['bar']:.0f}% (scratch's best {e['scratch_plateau']:.0f}%); "
                      + "; ".join(texts))
    if "at_target" in meta:
        asks = {"target": "the target asks for three tasks", "no_target": f"no target at p = {meta['p']}",
                "other_tasks": "the target counts on the first four held-out tasks, not on these"}[
            meta["target_reading"]]  # scripts/transfer_online.py's target_reading
        ratios.append(f"- at >= 2x ({asks}): " + "; ".join(
            f"{ONLINE_LABELS[v]} {len(a['tasks'])} of {a['of']}" + (f" ({', '.join(a['tasks'])})" if a["tasks"] else "")
            for v, a in meta["at_target"].items()))
    return ("\n".join(lines) + f"\n\nSuccess (%) at iid p = {meta['p']} [Wilson 95%] against env steps online, "
            f"pooled over {len(meta['seeds'])} seed{'s' if len(meta['seeds']) != 1 else ''} x "
            f"{meta['eval_episodes']} test episodes an evaluation; env step "
            f"0 is the offline start ({meta['demos']} demos, {meta['env_steps']:,} env steps a run). Env-step ratio "
            "(from scratch / from the start, to reach 90% of scratch's best evaluation):\n\n" + "\n".join(ratios)
            + f"\n\n`{meta['command']}` ({wall_text(meta)}, the runs' own logs {_run_minutes(meta):.0f} min of "
            f"finetuning; {meta['machine']['cpu']}; `make {meta.get('target', 'results-transfer-online')}`; "
            f"[results/{folder}/](results/{folder}/summary.md))\n")


def transfer_online_p1(results: Path) -> str:
    """The same starts online at p = 1.0 (make results-transfer-online-p1)."""
    return transfer_online(results, "transfer_online_p1.0")


def transfer_online_wider10(results: Path) -> str:
    """The same starts online at p = 0.5 on the ten wider held-out tasks (make results-transfer-online-wider10)."""
    return transfer_online(results, "transfer_online_wider10")


# the runs of make results-transfer-online-memoryless, one folder of results/transfer_online_memoryless/ each
MEMORYLESS_ONLINE = ("p0.5", "p1.0")


def transfer_online_memoryless(results: Path) -> str:
    """The memoryless row online at p = 0.5 and 1.0, beside scratch MEMBOT's p = 0.5 curves of results/transfer_online
    (the same schedule, seeds and test episodes; its own machine, named)."""
    runs = [json.loads((results / "transfer_online_memoryless" / p / "summary.json").read_text())
            for p in MEMORYLESS_ONLINE]
    scratch_run = json.loads((results / "transfer_online" / "summary.json").read_text())
    scratch = pd.DataFrame(scratch_run["cells"])
    scratch = scratch[scratch.variant == "scratch"]
    steps = sorted({int(s) for meta in runs for s in pd.DataFrame(meta["cells"]).env_steps} | set(scratch.env_steps))
    lines = ["| task | start | p | " + " | ".join(f"{s:,}" for s in steps) + " |",
             "|---|---|---|" + "---|" * len(steps)]

    def row(task: str, cells: pd.DataFrame, label: str, p: float) -> str:
        cells = cells.set_index("env_steps")
        return f"| {task} | {label} | {p} | " + " | ".join(
            f"{cells.loc[s, 'success']:.0f} [{cells.loc[s, 'low']:.0f}-{cells.loc[s, 'high']:.0f}]"
            if s in cells.index else "-" for s in steps) + " |"

    last = {}
    for task in runs[0]["tasks"]:
        for meta in runs:
            cells = pd.DataFrame(meta["cells"])
            cells = cells[(cells.task == task) & (cells.variant == "memoryless")]
            lines.append(row(task, cells, "memoryless", meta["p"]))
            last[task, meta["p"]] = cells.sort_values("env_steps").iloc[-1]
        mine = scratch[scratch.task == task]
        lines.append(row(task, mine, "scratch MEMBOT", scratch_run["p"]))
        last[task, "scratch"] = mine.sort_values("env_steps").iloc[-1]
    p_low = runs[0]["p"]
    gaps = []
    for t in runs[0]["tasks"]:
        a, b = last[t, "scratch"], last[t, p_low]
        apart = "apart" if a.low > b.high or b.low > a.high else "intervals overlap"
        gaps.append(f"{t} {a.success - b.success:+.0f} ({apart})")
    first = runs[0]
    commands = "; ".join(f"`{meta['command']}` ({wall_text(meta)}, the runs' own logs {_run_minutes(meta):.0f} min of "
                         f"finetuning)" for meta in runs)
    return ("\n".join(lines) + f"\n\nSuccess (%) [Wilson 95%] against env steps online, pooled over "
            f"{len(first['seeds'])} seeds x {first['eval_episodes']} test episodes an evaluation (iid dropout at the "
            f"row's p, online and in evaluation); env step 0 is the offline start ({first['demos']} demos, "
            f"{first['env_steps']:,} env steps a run). The memoryless rows ran on {first['machine']['cpu']}; scratch "
            f"MEMBOT's are the table above's ({scratch_run['machine']['cpu']}). Scratch MEMBOT less the memoryless "
            f"policy at the last evaluation, p = {p_low}, in points: {'; '.join(gaps)}.\n\n{commands}; "
            "`make results-transfer-online-memoryless`; "
            "[results/transfer_online_memoryless/](results/transfer_online_memoryless/p0.5/summary.md)\n")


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
            text = ", ".join(f"{e['task']} {ratio_cell(e['ratios'][v])}" for e in ratios)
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
