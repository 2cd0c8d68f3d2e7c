"""Step-by-step traces of a sweep's own episodes (``membot trace``): what each policy saw, did and reached at every
step, so a failure read off a result can be checked by anyone who runs the command that produced it.

``membot trace`` takes eval-dropout's options: copy a sweep's command, change the verb, and its cells run again, in
this process, on the checkpoints the sweep trained (nothing is trained here). The episodes are the sweep's: the same
positions, masks and draws (a sampling policy's draws come from the cell's seeded stream, and every episode of a cell
runs in the sweep's waves, so a trace keeps the episodes it is asked for but runs them all).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from membot.evaluation.sweep import EXPERT, EvalDropoutConfig, checked, checkpoint_dir, eval_cell

CELL_COLUMNS = ("method", "task", "mode", "p", "seed")


@dataclass
class TraceConfig(EvalDropoutConfig):
    # the CSV of every step: the cell (method, task, mode, p, seed), then episode, step, available (whether the policy
    # saw that frame), state_<j> (the true state, before the mask), action_<j>, reward, success (so far)
    trace_output: str = "outputs/trace/steps.csv"
    # the episodes of each cell to keep (None: all); every episode of a cell runs, as in the sweep
    trace_episodes: list[int] | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.trace_episodes is not None:
            outside = sorted(set(self.trace_episodes) - set(range(self.episodes)))
            if outside:
                raise ValueError(f"trace_episodes {outside} are outside the cells' episodes 0..{self.episodes - 1}")


def missing_checkpoints(cfg: EvalDropoutConfig) -> list[str]:
    """The checkpoints of the sweep's work folder that the cells act with and that are not there (one named by
    --checkpoints is loaded as given: a folder or a Hub repo id)."""
    named = {Path(v) for v in cfg.checkpoints.values()}
    out = set()
    for method, task, *_ in cfg.run_cells():
        if method == EXPERT:
            continue
        path = checkpoint_dir(cfg, method, task if task in cfg.robomimic else None)
        if path not in named and not path.is_dir():
            out.add(f"{method} on {task}: {path}")
    return sorted(out)


def trace(cfg: TraceConfig) -> Path:
    """Run every cell of ``cfg`` with its steps recorded and write them to ``cfg.trace_output``; returns the path."""
    from membot.data.writing import write_text_atomic

    checked(cfg)  # a config naming the Ray backend leaves its checks to where the jobs run: here
    missing = missing_checkpoints(cfg)
    if missing:
        raise FileNotFoundError("membot trace acts with trained checkpoints and trains none; missing: "
                                + "; ".join(missing) + ". Run the sweep first (membot eval-dropout with the same "
                                "options) or name them with --checkpoints")
    keep = None if cfg.trace_episodes is None else set(cfg.trace_episodes)
    frames = []
    for cell in cfg.run_cells():
        steps: list[dict] = []
        eval_cell(cfg, cell, trace=steps)
        where = dict(zip(CELL_COLUMNS, cell, strict=True))
        rows = pd.DataFrame([{**where, **r} for r in steps if keep is None or r["episode"] in keep])
        frames.append(rows.sort_values(["episode", "step"], kind="stable"))
    out = Path(cfg.trace_output)
    write_text_atomic(out, pd.concat(frames, ignore_index=True).to_csv(index=False))
    return out
