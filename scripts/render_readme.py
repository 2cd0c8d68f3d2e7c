"""Render the README's (and the result pages' in docs/) result tables from the files in results/, so that no figure
in them is typed by hand.

    python scripts/render_readme.py            # rewrite the generated blocks of every such file (make readme)
    python scripts/render_readme.py --check    # exit 1 if a block differs from what results/ says (a test runs it)

A generated block sits between ``<!-- generated:NAME -->`` and ``<!-- /generated:NAME -->``; NAME picks its
renderer in RENDERERS below (the renderers live in readme_blocks/). Text outside the blocks is left alone.
"""

from __future__ import annotations

import argparse
import functools
import os
import re
import sys
from pathlib import Path

from readme_blocks.common import ROOT, make_target
from readme_blocks.metaworld import (
    demo,
    eval_offline,
    eval_offline_methods,
    headline,
    new_tasks,
    paper,
    tuned,
    tuned_beside,
)
from readme_blocks.pixels import PIXEL_SEED_RUNS, pixels, pixels_seeds
from readme_blocks.robosuite import (
    CAN_MATRIX_ROWS,
    CAN_RUNS3,
    CAN_WINDOW_ROWS,
    ENCODER_RUNS,
    LIFT_1000_ROWS,
    LIFT_WINDOW_ROWS,
    LIFT_WINDOW_VALIDATION,
    SQUARE_1000_ROWS,
    SQUARE_MATRIX_ROWS,
    SQUARE_RUNS3,
    SQUARE_WINDOW_ROWS,
    SQUARE_WINDOW_VALIDATION,
    TUNED_ROBOMIMIC,
    outage_lengths,
    robomimic,
    robomimic_object,
    robomimic_pixels,
    rows_against,
    runs3,
    square_grasp,
    square_sources,
    tuned_robomimic,
    validation_beside,
)
from readme_blocks.speed import scaling, speed
from readme_blocks.transfer import (
    transfer,
    transfer_belief_seeds,
    transfer_cross,
    transfer_no_prev14,
    transfer_online,
    transfer_online_memoryless,
    transfer_online_p1,
    transfer_online_wider10,
    transfer_steps,
    transfer_wide36,
    transfer_wide36_seeds,
    transfer_wider10,
)

BLOCK = re.compile(r"(<!-- generated:(?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /generated:(?P=name) -->)", re.S)
RENDERERS = {"demo": demo, "eval_offline": eval_offline, "eval_offline_methods": eval_offline_methods,
             "headline": headline, "tuned": tuned,
             "tuned_tcp": functools.partial(tuned, name="tuned_tcp"),
             "tuned_tcp_gru": functools.partial(tuned_beside, name="tuned_tcp_gru", beside="tuned_tcp"),
             "tuned_tcp_gru_val3": functools.partial(tuned_beside, name="tuned_tcp_gru_val3", beside="tuned_tcp"),
             "new_tasks": new_tasks, "robomimic": robomimic,
             "robomimic_object": robomimic_object, "robomimic_pixels": robomimic_pixels, "paper": paper, "speed": speed,
             "scaling": scaling, "transfer": transfer, "transfer_online": transfer_online,
             "transfer_online_memoryless": transfer_online_memoryless, "transfer_online_p1": transfer_online_p1,
             "transfer_online_wider10": transfer_online_wider10,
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
