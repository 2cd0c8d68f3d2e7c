"""scripts/transfer_online.py pools each evaluation over seeds with a Wilson interval, and reads the env steps each
start needs to reach 90% of the from-scratch plateau from those pooled curves."""

import importlib.util
import math
import sys
from pathlib import Path

import pandas as pd
import pytest

SCRIPTS = Path(__file__).parents[1] / "scripts"
sys.path.insert(0, str(SCRIPTS))  # transfer_online imports scripts/transfer.py
spec = importlib.util.spec_from_file_location("transfer_online", SCRIPTS / "transfer_online.py")
online = importlib.util.module_from_spec(spec)
spec.loader.exec_module(online)


def curves(per_variant: dict[str, dict[int, list[float]]], task: str = "coffee-button-v3") -> pd.DataFrame:
    """Per-seed success (%) at each env step, {variant: {env_steps: [seed 0, seed 1, ...]}}, as finetune logs it (a
    fraction)."""
    return pd.DataFrame([{"variant": v, "task": task, "seed": s, "env_steps": step, "success": x / 100}
                         for v, points in per_variant.items() for step, xs in points.items()
                         for s, x in enumerate(xs)])


def test_evaluations_pool_over_seeds_with_a_wilson_interval():
    cells = online.pooled(curves({"scratch": {0: [50.0, 100.0, 0.0]}}), eval_episodes=20)
    row = cells.iloc[0]
    assert row.success == pytest.approx(50.0) and row.seeds == 3 and row.per_seed == [50.0, 100.0, 0.0]
    # Wilson 95% for 30 of 60: 37.7-62.3
    assert row.low == pytest.approx(37.7, abs=0.1) and row.high == pytest.approx(62.3, abs=0.1)
    assert row["std"] == pytest.approx(40.82, abs=0.01)


def test_env_steps_to_the_bar_and_the_ratio():
    cells = online.pooled(curves({
        "scratch": {0: [40.0] * 3, 1000: [60.0] * 3, 2000: [85.0] * 3, 3000: [100.0] * 3},
        "transfer": {0: [70.0] * 3, 1000: [95.0] * 3, 2000: [90.0] * 3, 3000: [100.0] * 3},
        "new_head": {1000: [0.0] * 3, 2000: [30.0] * 3, 3000: [50.0] * 3}}), eval_episodes=20)
    e = online.efficiency(cells, "coffee-button-v3")
    assert e["bar"] == pytest.approx(90.0)
    assert e["env_steps_needed"] == {"scratch": 3000, "transfer": 1000, "new_head": None}
    assert e["ratios"] == {"transfer": pytest.approx(3.0), "new_head": None}


def test_a_start_already_at_the_bar_has_an_infinite_ratio_unless_scratch_is_too():
    ahead = online.pooled(curves({"scratch": {0: [20.0], 1000: [100.0]}, "transfer": {0: [95.0], 1000: [100.0]}}),
                          eval_episodes=20)
    assert math.isinf(online.efficiency(ahead, "coffee-button-v3", ("transfer", "scratch"))["ratios"]["transfer"])
    level = online.pooled(curves({"scratch": {0: [100.0]}, "transfer": {0: [100.0]}}), eval_episodes=20)
    assert online.efficiency(level, "coffee-button-v3", ("transfer", "scratch"))["ratios"]["transfer"] == 1.0


def test_the_target_counts_only_the_tasks_a_start_ran_on():
    meta = {"tasks": ["a", "b"], "variants": ["transfer", "scratch", "new_head"], "transfer_tasks": ["a"]}
    assert online.starts_on(meta, "a") == ["transfer", "scratch", "new_head"]
    assert online.starts_on(meta, "b") == ["scratch", "new_head"]
    cells = online.pooled(pd.concat([
        curves({"scratch": {0: [40.0], 1000: [100.0]}, "transfer": {0: [95.0], 1000: [100.0]},
                "new_head": {1000: [100.0]}}, task="a"),
        curves({"scratch": {0: [40.0], 1000: [60.0], 2000: [100.0]}, "new_head": {1000: [50.0], 2000: [100.0]}},
               task="b")]), eval_episodes=20)
    eff = [online.efficiency(cells, t, online.starts_on(meta, t)) for t in meta["tasks"]]
    assert "transfer" not in eff[1]["ratios"]
    assert online.tasks_at_target(eff, "transfer") == (["a"], 1)  # at the bar from the start, scratch is not
    assert online.tasks_at_target(eff, "new_head") == ([], 2)  # a: 1x (1,000 / 1,000); b: 1x
