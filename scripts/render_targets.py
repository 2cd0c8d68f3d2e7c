"""Re-render every tuned folder's targets (``targets.md`` and the ``targets`` of ``selection.json``) from its own
test episodes, by the current rules: what a rule's change needs, without rerunning a tuning (make render-targets).

    python scripts/render_targets.py [--root results/eval_dropout]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from membot.data.writing import write_text_atomic
from membot.evaluation.tuning import write_targets

ROOT = Path(__file__).resolve().parent.parent


def render(folder: Path) -> None:
    """One tune-dropout output folder: its p, MEMBOT rows, episodes a cell and training seeds as it recorded them."""
    sel_path = folder / "selection.json"
    sel = json.loads(sel_path.read_text())
    scale = json.loads((folder / "summary.json").read_text())["scale"]
    result = write_targets(folder, min(scale["obs_probs"]), list(sel["targets"]), sel["test_episodes_per_cell"],
                           sel.get("train_seeds"))
    sel["targets"] = json.loads(json.dumps(result))  # as tune_dropout writes it (numpy scalars made plain)
    write_text_atomic(sel_path, json.dumps(sel, indent=1) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--root", type=Path, default=ROOT / "results" / "eval_dropout")
    args = parser.parse_args()
    folders = sorted(p.parent for p in args.root.glob("*/selection.json") if (p.parent / "targets.md").is_file())
    if not folders:
        raise SystemExit(f"no tune-dropout folder (selection.json and targets.md) under {args.root}")
    for folder in folders:
        render(folder)
        print(f"re-rendered {folder}")


if __name__ == "__main__":
    main()
