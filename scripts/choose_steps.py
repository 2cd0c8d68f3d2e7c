"""Choose how long each method trains on the validation split, from the checkpoints of one run, then report the
chosen checkpoints on the test split.

Why: a run saves checkpoints along the way and its learning rate has no schedule over the steps, so the checkpoint at
step N of a longer run is the N-step run (tested). Scoring several step counts then costs one training and a few
validation cells, and the step count is chosen on validation positions and masks, never on the test ones.

    python scripts/choose_steps.py --steps 3000 6000 --out DIR \\
        --common="--preset=cpu --tasks=[...] --methods=[...] ... --work_dir=W" \\
        --validation="--camera_dropout=cameras --obs_probs=[0.5,1.0] --seeds=[0,1] --episodes=10" \\
        --test="--camera_dropout=all --output_dir=results/A" --test="--camera_dropout=cameras --output_dir=results/B"

``--common`` holds `membot eval-dropout`'s options for every stage (without ``--train_steps``, ``--split``,
``--output_dir`` and ``--checkpoints``, which this script sets; a ``--selection_note`` there says what chose the
other settings, and the test outputs add the steps' choice to it). The longest step count trains first (or is
reused) in the common ``--work_dir``. Each step count is scored on validation: per method and task, mean success
over the validation p's; per method, the minimum over tasks; the highest wins, a tie going to fewer steps. Writes
``DIR/selection.json`` and ``DIR/selection.md``; each step count's validation tables go to ``W/validation_steps<N>/``
(never to ``results/``) and its cell log to ``W/validation_steps<N>_cells/``, so a grid extended later reruns none of
its cells. Each ``--test`` runs the test split with every method's chosen checkpoint.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from membot.data.writing import write_json_atomic, write_text_atomic  # noqa: E402
from membot.machine import machine  # noqa: E402

SET_HERE = ("train_steps", "split", "output_dir", "checkpoints")


def step_model(run_model: Path, step: int) -> Path:
    """The ``pretrained_model`` of checkpoint ``step`` of the run whose newest one is ``run_model``
    (``<run>/checkpoints/last/pretrained_model``); a step the run did not save is an error naming those it did."""
    from membot.training.pretrain import step_folder

    return step_folder(run_model.parents[2], step) / "pretrained_model"


def _checkpoints_option(models: dict[str, str]) -> str:
    """eval-dropout's ``--checkpoints`` option acting each method with the given ``pretrained_model``."""
    return "--checkpoints={" + ", ".join(f"{m}: {p}" for m, p in models.items()) + "}"


def scores(episodes: pd.DataFrame) -> pd.DataFrame:
    """Per method and task (rows): mean success (%) over the validation p's, each p's episodes pooled over seeds."""
    per_p = episodes.groupby(["method", "task", "p"])["success"].mean().mul(100.0)
    return per_p.groupby(["method", "task"]).mean().rename("success").reset_index()


def choose(by_steps: dict[int, pd.DataFrame]) -> dict[str, int]:
    """Per method, the step count whose minimum over tasks of ``scores`` is highest; ties go to fewer steps."""
    chosen: dict[str, int] = {}
    methods = sorted(set().union(*(set(s["method"]) for s in by_steps.values())))
    for method in methods:
        best = None
        for steps in sorted(by_steps):
            table = by_steps[steps]
            rows = table[table["method"] == method]
            if rows.empty:
                raise ValueError(f"validation at {steps} steps has no cells of method {method!r}")
            score = float(rows["success"].min())
            if best is None or score > best[1]:
                best = (steps, score)
        chosen[method] = best[0]
    return chosen


def selection_markdown(by_steps: dict[int, pd.DataFrame], chosen: dict[str, int], validation: str) -> str:
    """selection.md: every method's validation score per task at every step count, and which it chose."""
    tasks = sorted(set().union(*(set(s["task"]) for s in by_steps.values())))
    lines = [f"# Training steps chosen on the validation split\n\nValidation cells: `{validation}`. Score: per task "
             "the mean success (%) over the validation p's, then the minimum over tasks; the highest wins, a tie "
             "going to fewer steps. Every step count is a checkpoint of one run (the lr has no schedule over steps).",
             "", "| method | steps | " + " | ".join(tasks) + " | min | chosen |",
             "|---|---|" + "---|" * len(tasks) + "---|---|"]
    for method in sorted(chosen):
        for steps in sorted(by_steps):
            rows = by_steps[steps].set_index(["method", "task"])["success"]
            cells = [f"{rows[(method, t)]:.0f}" for t in tasks]
            mark = "yes" if chosen[method] == steps else ""
            lines.append(f"| {method} | {steps} | " + " | ".join(cells)
                         + f" | {min(rows[(method, t)] for t in tasks):.0f} | {mark} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, nargs="+", required=True)
    parser.add_argument("--common", required=True, help="membot eval-dropout options for every stage")
    parser.add_argument("--validation", required=True, help="options of the validation cells")
    parser.add_argument("--test", action="append", default=[], help="options of one test run (repeatable)")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    if len(set(args.steps)) != len(args.steps) or min(args.steps) < 1:
        raise SystemExit(f"--steps {args.steps}: distinct step counts >= 1")
    common = shlex.split(args.common)
    for arg in common + shlex.split(args.validation):
        if any(arg.startswith(f"--{name}=") for name in SET_HERE):
            raise SystemExit(f"{arg}: this script sets --{'/--'.join(SET_HERE)} itself")

    from membot.cli.main import _parse
    from membot.evaluation.sweep import EvalDropoutConfig, ensure_dataset, run_eval_dropout
    from membot.evaluation.sweep_training import checkpoint_dir, ensure_checkpoints

    start = time.perf_counter()
    longest = max(args.steps)
    run_cfg = _parse(EvalDropoutConfig, common + [f"--train_steps={longest}"])
    ensure_dataset(run_cfg)
    ensure_checkpoints(run_cfg)  # the longest run: every step count is one of its checkpoints
    by_steps: dict[int, pd.DataFrame] = {}
    for steps in sorted(args.steps, reverse=True):
        # each count's cell log in a work folder of its own, beside its tables (eval-dropout replaces an output
        # folder whole), so a grid extended later reruns none of its cells
        folder = Path(run_cfg.work_dir) / f"validation_steps{steps}"
        models = {m: str(step_model(checkpoint_dir(run_cfg, m), steps)) for m in run_cfg.methods}
        stage = common + shlex.split(args.validation) + [
            f"--train_steps={longest}", "--split=validation", f"--output_dir={folder}", _checkpoints_option(models),
            f"--work_dir={folder}_cells"]
        cfg = _parse(EvalDropoutConfig, stage)
        out = run_eval_dropout(cfg, command="python scripts/choose_steps.py (validation) membot eval-dropout "
                               + shlex.join(stage))
        by_steps[steps] = scores(pd.read_csv(out / "episodes.csv"))
    chosen = choose(by_steps)
    models = {m: str(step_model(checkpoint_dir(run_cfg, m), chosen[m])) for m in run_cfg.methods}
    # a method that chose the whole run acts with it as the run's own checkpoint; the others with an earlier one
    earlier = {m: p for m, p in models.items() if chosen[m] != longest}
    note = ("training steps chosen per method on the validation split from one run's checkpoints ("
            + ", ".join(f"{m}: {s}" for m, s in sorted(chosen.items())) + f"; {args.out}/selection.md)")
    if any(arg.startswith("--selection_note=") for arg in common):  # what chose the other settings, then the steps
        note = f"{run_cfg.selection_note}; {note}"
    tests = []
    for extra in args.test:
        stage = common + [f"--train_steps={longest}", f"--selection_note={note}"] + shlex.split(extra)
        if earlier:
            stage.append(_checkpoints_option(earlier))
        cfg = _parse(EvalDropoutConfig, stage)
        tests.append(str(run_eval_dropout(cfg, command="python scripts/choose_steps.py (test) membot eval-dropout "
                                          + shlex.join(stage))))
    # after the test runs, since a test output folder may be ``--out`` itself (eval-dropout replaces its folder whole)
    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out / "selection.md", selection_markdown(by_steps, chosen, args.validation))
    write_json_atomic(args.out / "selection.json", {
        "command": "python scripts/choose_steps.py " + shlex.join(sys.argv[1:] if argv is None else argv),
        "steps": sorted(args.steps), "validation_options": args.validation, "chosen": chosen, "checkpoints": models,
        "validation": {str(s): t.to_dict("records") for s, t in sorted(by_steps.items())},
        "test_outputs": tests, "machine": machine(), "wall_time_s": round(time.perf_counter() - start, 1)})
    print(f"chosen steps: {chosen}; {args.out}/selection.md")


if __name__ == "__main__":
    main()
