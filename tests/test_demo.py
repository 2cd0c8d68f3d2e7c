"""`make demo`'s preset keeps showing the product's point (fixed seeds, about 2 minutes on 2 cores)."""

import pandas as pd
import pytest

from membot.evaluation.report import success_intervals
from membot.evaluation.sweep import EvalDropoutConfig, run_eval_dropout
from membot.evaluation.sweep_config import PRESETS


@pytest.mark.slow  # `make demo` runs the same preset; about 2 minutes (make test-slow)
def test_demo_preset_shows_membot_holding_where_memoryless_collapses(tmp_path):
    cfg = EvalDropoutConfig(preset="demo", dataset_root=str(tmp_path / "ds"), output_dir=str(tmp_path / "out"),
                            work_dir=str(tmp_path / "work"), progress=False)
    out = run_eval_dropout(cfg)
    cells = success_intervals(pd.read_csv(out / "episodes.csv")).set_index(["method", "task", "p"])
    membot, memoryless = PRESETS["demo"].methods
    for task in PRESETS["demo"].tasks:
        ours, base = cells.loc[(membot, task, 0.5)], cells.loc[(memoryless, task, 0.5)]
        # the intervals do not overlap: MEMBOT's lowest plausible rate beats the baseline's highest
        assert ours["success_low"] > base["success_high"], (task, ours.to_dict(), base.to_dict())
        # and the baseline is not a strawman: with every frame it does what its information allows
        assert cells.loc[(memoryless, task, 1.0), "success"] >= 90, task
    assert (out / "fig_success_iid.png").is_file() and (out / "table_intervals.md").is_file()
