"""scripts/transfer_online.py pools each evaluation over seeds with a Wilson interval, and reads the env steps each
start needs to reach 90% of the from-scratch plateau from those pooled curves."""

import importlib.util
import json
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


def test_the_committed_summary_is_written_again_word_for_word_from_its_curves(tmp_path):
    """The summary's words follow the starts that ran; for the committed run they are the ones it was published with."""
    committed = Path(__file__).parents[1] / "results" / "transfer_online"
    saved = json.loads((committed / "summary.json").read_text())
    meta = {k: v for k, v in saved.items() if k not in ("cells", "efficiency", "at_target", "speed")}
    online.report(pd.read_csv(committed / "curves.csv"), saved["speed"], meta, tmp_path)
    assert (tmp_path / "summary.md").read_text() == (committed / "summary.md").read_text()
    assert json.loads((tmp_path / "summary.json").read_text()) == saved


def test_a_run_without_scratch_or_belief_reads_no_ratio_and_says_every_part_trains(tmp_path):
    meta = {"command": "python scripts/transfer_online.py --variants memoryless", "pretrained": None,
            "settings": {"candidate": "c", "pretraining_tasks": ["reach-v3"]}, "tasks": ["coffee-button-v3"],
            "demos": 3, "env_steps": 1000, "evals": 1, "eval_episodes": 20, "seeds": [0, 1], "p": 1.0,
            "variants": ["memoryless"], "transfer_tasks": ["coffee-button-v3"], "target": "results-x",
            "machine": {"cpu": "cpu", "cores": 2}, "wall_time_s": 1.0}
    online.report(curves({"memoryless": {0: [50.0, 60.0], 1050: [80.0, 90.0]}}), [], meta, tmp_path)
    text = (tmp_path / "summary.md").read_text()
    assert "(`make results-x`)" in text and "No belief: every start here is trained from random initialisation" in text
    assert "memoryless trains every part." in text and "frozen" not in text
    assert "No scratch start ran here, so no env-step ratio is read." in text and "Sample efficiency" not in text
    assert "| coffee-button-v3 | memoryless | 55 [" in text
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["efficiency"] == [] and saved["at_target"] == {}


@pytest.mark.parametrize(("tasks", "p", "reading", "says"), [
    (["coffee-button-v3"], 0.5, "target", "the target asks for at least three"),
    (["door-close-v3"], 0.5, "other_tasks", "the target counts on the first four, not on these"),
    (["coffee-button-v3"], 1.0, "no_target", "no target at p = 1.0"),
])
def test_the_summary_reads_the_target_only_at_its_p_on_the_tasks_it_counts_on(tmp_path, tasks, p, reading, says):
    """A run on the wider held-out tasks at the target's p reports its ratios without counting them to the target
    (the summary.json records the target's p and tasks)."""
    meta = {"command": "python scripts/transfer_online.py", "pretrained": "belief",
            "settings": {"candidate": "c", "pretraining_tasks": ["reach-v3"]}, "tasks": tasks, "demos": 3,
            "env_steps": 2000, "evals": 2, "eval_episodes": 20, "seeds": [0], "p": p,
            "variants": ["scratch", "new_head"], "transfer_tasks": tasks, "target": "results-x", "target_p": 0.5,
            "target_tasks": ["button-press-topdown-v3", "coffee-button-v3", "window-open-v3", "faucet-open-v3"],
            "machine": {"cpu": "cpu", "cores": 2}, "wall_time_s": 1.0}
    assert online.target_reading(meta) == reading
    online.report(curves({"scratch": {0: [40.0], 1000: [60.0], 2000: [100.0]},
                          "new_head": {1000: [95.0], 2000: [100.0]}}, task=tasks[0]), [], meta, tmp_path)
    text = (tmp_path / "summary.md").read_text()
    assert f"Tasks with a ratio >= 2 ({says}): new_head 1 of 1 ({tasks[0]})." in text
    assert json.loads((tmp_path / "summary.json").read_text())["target_tasks"] == meta["target_tasks"]
