"""The pixel blocks: MetaWorld camera sweeps and their training seeds."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from readme_blocks.common import in_method_order, make_target, met_text, method_label, retention_met_text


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
    for method in in_method_order(scale["methods"]):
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
            lines.append(f"| {method_label(method)} | {what} | " + " | ".join(row)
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
        held, floor = retention_met_text(row, "retention", 0.8), met_text(clean[membot, "all"], 90, ".0f")
        notes = (f"- {method_label(membot)}: success at p = 1.0 on both tasks {floor}; retention at "
                 f"p = {p:g} with the camera dropped and proprioception kept {held} ({worst.removesuffix('-v3')}; "
                 "every sensor dropping: "
                 f"{retention[membot, 'all']:.3f}).")
    if blind:  # what the camera is used for: success with it black throughout, beside every frame seen
        c = cells["cameras"]
        for method in in_method_order(scale["methods"]):
            never = {t: c.loc[(method, t, "iid", 0.0)] for t in tasks}
            seen = {t: c.loc[(method, t, "iid", 1.0)] for t in tasks}
            unused = all(never[t]["success"] >= seen[t]["success_low"] for t in tasks)
            notes += (("\n" if notes else "") + f"- {method_label(method)} with the camera never seen (p = 0): "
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
                 "steps per row (" + ", ".join(f"{method_label(m)} {n}" for m, n in sorted(selection["chosen"].items()))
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
    for method in in_method_order(scale["methods"]):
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
                lines.append(f"| {method_label(method)} | {what} | {task.removesuffix('-v3')} | {shown(*full)} | "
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
    notes = [f"- {method_label(membot)}, pooled: success at p = 1.0 on both tasks "
             f"{met_text(min(pooled_clean[membot, 'all']), 90, '.0f')}; retention at p = {p:g} with the camera dropped "
             f"and proprioception kept {retention_met_text(row, 'retention', 0.8)} ({worst.removesuffix('-v3')}).",
             f"- {method_label(membot)}, per training seed ({' / '.join(seeds)}): the minimum over tasks at p = 1.0 "
             + " / ".join(f"{v:.0f}" for v in clean_seeds) + f" (mean {clean_seeds.mean():.0f}, sd "
             f"{clean_seeds.std(ddof=1):.0f}; {int((clean_seeds >= 90).sum())} of {len(seeds)} seeds meet 90); "
             "camera-only retention " + " / ".join(f"{v:.3f}" for v in kept_seeds)
             + f" (mean {kept_seeds.mean():.3f}, sd {kept_seeds.std(ddof=1):.3f}; {int((kept_seeds >= 0.8).sum())} "
             f"of {len(seeds)} meet 0.8)."]
    for method in in_method_order(scale["methods"]):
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
        notes.append(f"- {method_label(membot)} minus {method_label(method)} at p = {p:g}, pooled "
                     "(points, Newcombe 95%): "
                     + "; ".join(gaps) + ".")
        notes.append(f"- {method_label(method)}, pooled: the minimum over tasks at p = 1.0 "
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
    for method in in_method_order(selection["chosen"]):
        runs = []
        for steps in selection["steps"]:
            rows = {r["task"]: r["success"] for r in selection["validation"][str(steps)] if r["method"] == method}
            runs.append(f"{steps} steps " + " / ".join(f"{rows[t]:.0f}" for t in tasks)
                        + f" (min {min(rows.values()):.0f})")
        lines.append(f"- {method_label(method)}: " + "; ".join(runs) + f"; chose {selection['chosen'][method]}.")
    return ("Validation scores (" + " / ".join(t.removesuffix("-v3") for t in tasks) + ": mean success % over the "
            f"validation p's; cells `{selection['validation_options']}` on the validation split, MT1 seed 2000 + s):"
            "\n\n" + "\n".join(lines))
