"""The robosuite (robomimic tasks) blocks: sweeps, tunings, the runs set beside each other, outage lengths
and the Square grasp study."""

from __future__ import annotations

import json
import re
from pathlib import Path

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


def _robomimic(results: Path, name: str, what: str) -> str:
    folder = results / "eval_dropout" / name
    table, meta, p = success_grid(folder)
    scale = meta["scale"]
    return (f"Success (%) at p = 1.0 [Wilson 95%] / iid p = {p} / burst p = {p} (L = {scale['burst_mean_outage']:g}) "
            f"in robosuite, {what}, test placements, {len(scale['seeds']) * scale['episodes']} episodes a cell, "
            f"{scale['train_steps']} training steps per method and task (lr {scale['lr']:g}, bounded likelihood); "
            "the scripted expert acts on the frames it is given:\n\n"
            f"{table}\n\n`{meta['command']}` ({wall_text(meta)}; `make results-robomimic`; "
            f"[results/eval_dropout/{name}/](results/eval_dropout/{name}/table_intervals.md))\n")


def robomimic(results: Path) -> str:
    """The sweep on robosuite tasks trained from scripted robomimic-format demos, whole frames dropping."""
    return _robomimic(results, "robomimic", "whole frames dropping")


def robomimic_object(results: Path) -> str:
    """The same with only the object state dropping (proprioception stays)."""
    return _robomimic(results, "robomimic_object", "only the object state dropping (proprioception stays)")


def tuned_robomimic(results: Path, name: str = "tuned_robomimic") -> str:
    """membot tune-dropout on robosuite tasks: the test grid of the chosen settings, the validation scores beside it,
    and the robomimic targets per task (success at p = 1.0, retention under iid and burst dropout)."""
    from membot.evaluation.tuning import success_target

    folder = results / "eval_dropout" / name
    link = f"results/eval_dropout/{name}"
    target = make_target(name)
    table, meta, p = success_grid(folder)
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
            notes.append(f"- {method_label(method)} on {task}: success at p = 1.0 "
                         f"{met_text(row['success_1'], goal, '.0f')}; "
                         f"iid retention {retention_met_text(row, 'retention_iid', 0.9)}; burst retention "
                         f"{retention_met_text(row, 'retention_burst', 0.7)}.")
    return (f"Success (%) at p = 1.0 [Wilson 95%] / iid p = {p} / burst p = {p} (L = {scale['burst_mean_outage']:g}) "
            f"in robosuite, whole frames dropping, **test placements**, {_cell_episodes(scale, sel)}, "
            f"{_training_seeds(sel)}; candidates: {candidates}{', bounded likelihood' if shared else ''} "
            f"([selection.md]({link}/selection.md) has the validation scores){_choices(sel)}:\n\n{table}\n\n"
            f"`{sel['command']}` ({wall_text(sel)}, validation runs included; {meta['machine']['cpu']}; "
            f"`make {target}`; "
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
            f"`{meta['command']}` ({wall_text(meta)}; its checkpoint is the clean-demo one of "
            "`make results-square-grasp`; "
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
    return f"; chosen on validation{pooled}: " + ", ".join(f"{method_label(m)} `{c}`" for m, c in sel["chosen"].items())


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
    for method in in_method_order(scale["methods"]):
        for task in scale["tasks"]:
            row = [cells.loc[(method, task, "iid", q)] for q in probs]
            lines.append(f"| {method_label(method)} | {task} | " + " | ".join(
                f"{c['success']:.0f} [{c['success_low']:.0f}-{c['success_high']:.0f}]" for c in row) + " |")
    episodes = len(scale["seeds"]) * scale["episodes"]
    return (f"Success (%) [Wilson 95%] in robosuite from a camera and proprioception, the camera dropping on its own "
            f"(the state always seen; p = 0: the camera never seen), test placements, {episodes} episodes a cell, "
            f"{scale['robosuite_horizon']}-step episodes, {scale['train_steps']} training steps (batch "
            f"{scale['batch_size']}, lr {scale['lr']:g}):\n\n" + "\n".join(lines)
            + f"\n\n`{meta['command']}` ({wall_text(meta)}; `make results-robomimic-pixels`; "
            "[results/eval_dropout/robomimic_pixels/](results/eval_dropout/robomimic_pixels/table_intervals.md))\n")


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
