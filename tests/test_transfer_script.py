"""scripts/transfer.py: beliefs of other pretraining seeds come as transfer_b<seed>, named only with --belief-seeds,
and adapt as the transfer variant does; a steps grid chooses each run's steps on the validation split."""

import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[1] / "scripts" / "transfer.py"
spec = importlib.util.spec_from_file_location("transfer", SCRIPT)
transfer = importlib.util.module_from_spec(spec)
sys.modules["transfer"] = transfer  # its dataclasses look their module up there
spec.loader.exec_module(transfer)


def test_belief_seed_variants_are_transfers_of_the_membot_architecture():
    assert transfer.transfers_of(["scratch", "transfer", "transfer_b1001", "memoryless", "transfer_finetune"]) == (
        "transfer", "transfer_b1001", "transfer_finetune")
    assert transfer.method_of("transfer_b1002") == transfer.method_of("transfer") == "membot_lstm_partial10"
    assert transfer.method_of("memoryless") == "memoryless_encoder"


def test_a_belief_seed_variant_without_its_seed_is_refused():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--variants", "transfer_b7", "scratch"], capture_output=True,
                          text=True)
    assert proc.returncode != 0 and "transfer_b<seed> comes with --belief-seeds <seed>" in proc.stderr


def test_the_steps_chosen_are_the_best_on_validation_and_ties_go_to_the_fewest():
    assert transfer.choose_steps({125: 0.4, 250: 0.9, 500: 0.7, 1000: 0.9}) == 250
    assert transfer.choose_steps({1000: 0.5, 125: 0.5}) == 125
    assert transfer.choose_steps({125: 0.0, 1000: 0.05}) == 1000


def test_a_steps_grid_report_names_each_runs_choice_and_the_split_that_chose_it(tmp_path):
    import pandas as pd

    chosen = {("transfer", 1, 0): 125, ("transfer", 1, 1): 250, ("transfer", 3, 0): 1000, ("transfer", 3, 1): 125,
              ("scratch", 1, 0): 500, ("scratch", 1, 1): 500, ("scratch", 3, 0): 1000, ("scratch", 3, 1): 250}
    records = pd.DataFrame([{"variant": v, "task": "t-v3", "demos": n, "seed": s, "steps": k, "p": p, "episode": e,
                             "success": (e + s) % 2 == 0} for (v, n, s), k in chosen.items()
                            for p in transfer.PROBS for e in range(4)])
    meta = {"command": "python scripts/transfer.py --steps-grid 125 250 500 1000", "pretrained": "belief",
            "settings": {"candidate": "c", "pretraining_tasks": ["a", "b"]}, "tasks": ["t-v3"], "demos": [1, 3],
            "steps": 1000, "steps_grid": [125, 250, 500, 1000], "val_episodes": 10, "seeds": [0, 1], "episodes": 4,
            "variants": ["transfer", "scratch"], "belief": "tuned5", "machine": {"cpu": "cpu", "cores": 2},
            "wall_time_s": 60.0}
    # at the grid's largest step count every run fails but scratch with 3 demos: no transfer variant reaches its bar
    last = records.assign(steps=1000, success=(records.variant == "scratch") & (records.demos == 3))
    last.to_csv(tmp_path / "runs_last_step.csv", index=False)
    # validation: transfer succeeds in 1 of 4 episodes at 125 steps and 3 of 4 at 1000, scratch in none
    pd.DataFrame([{"variant": v, "task": "t-v3", "demos": 1, "seed": 0, "steps": k, "p": 0.5, "episode": e,
                   "success": v == "transfer" and e < {125: 1, 1000: 3}.get(k, 0)}
                  for v in ("transfer", "scratch") for k in (125, 250, 500, 1000) for e in range(4)]
                 ).to_csv(tmp_path / "validation.csv", index=False)
    transfer.report(records, meta, tmp_path)
    summary = (tmp_path / "summary.md").read_text()
    assert "| transfer | 25.0 | 0.0 | 0.0 | 75.0 |" in summary and "| scratch | 0.0 | 0.0 | 0.0 | 0.0 |" in summary
    assert "The same runs at the grid's largest step count, 1000," in summary
    assert "| t-v3 | 0.5 | 100% | 3 | not reached (n/a) |" in summary
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert [e["demos_needed"] for e in saved["efficiency_last_step"]] == [{"transfer": None, "scratch": 3}] * 2
    assert "(`make results-transfer-steps`)" in summary
    assert "steps chosen from [125, 250, 500, 1000] on the validation split" in summary
    assert "MT1(task, seed 2000 + s), 10 episodes a p" in summary
    assert "| t-v3 | transfer | 125/250 | 1000/125 |" in summary
    assert "| t-v3 | scratch | 500/500 | 1000/250 |" in summary
    # the same records without a grid: the fixed budget, and no table of choices
    transfer.report(records, {**meta, "steps_grid": None}, tmp_path)
    summary = (tmp_path / "summary.md").read_text()
    assert "1000 steps at batch 64 for every variant" in summary and "Steps chosen" not in summary


def test_a_steps_grid_of_non_positive_steps_is_refused():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--steps-grid", "0", "250"], capture_output=True, text=True)
    assert proc.returncode != 0 and "--steps-grid [0, 250]: step counts must be positive" in proc.stderr


def test_a_single_step_count_is_not_a_grid():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--steps-grid", "500", "500"], capture_output=True, text=True)
    assert proc.returncode != 0 and "give at least two step counts to choose among" in proc.stderr


def test_the_wider_tasks_are_held_out_from_the_five_and_refused_for_a_belief_that_saw_them():
    five = ["drawer-close-v3", "handle-press-v3", "plate-slide-v3", "push-v3", "reach-v3"]
    assert transfer.held_out_data("lever-pull-v3")[0] == transfer.WIDER_DATASET
    assert transfer.held_out_data("faucet-open-v3")[0] == transfer.DATASET
    assert not set(transfer.WIDER) & set(five) and not set(transfer.WIDER) & set(transfer.HELD_OUT)
    transfer.check_held_out([*transfer.HELD_OUT, *transfer.WIDER], five)
    with pytest.raises(SystemExit, match=re.escape("--tasks ['dial-turn-v3', 'reach-v3']: the belief was pretrained")):
        transfer.check_held_out(["dial-turn-v3", "reach-v3"], [*five, *transfer.WIDER])



def test_the_widest_belief_pretrains_on_every_mt50_task_but_the_fourteen_held_out():
    from metaworld.env_dict import MT50_V3

    five = ["drawer-close-v3", "handle-press-v3", "plate-slide-v3", "push-v3", "reach-v3"]
    added = transfer.wide_tasks("wide36")
    held_out = [*transfer.HELD_OUT, *transfer.WIDER]
    assert len(set(added)) == len(added) == 31 and not set(added) & {*five, *held_out}
    assert sorted([*five, *added, *held_out]) == sorted(MT50_V3)
    assert transfer.wide_tasks("wide15") == transfer.WIDER
    transfer.check_held_out(held_out, [*five, *added])
    with pytest.raises(SystemExit, match=re.escape("--tasks ['assembly-v3']: the belief was pretrained")):
        transfer.check_held_out(["assembly-v3"], [*five, *added])


def test_belief_seeds_are_refused_for_a_cross_source_belief(tmp_path):
    with pytest.raises(SystemExit, match=re.escape("--belief-seeds applies to the tuned and wide beliefs")):
        transfer.pretrained_checkpoint("robomimic3", tmp_path, train_seed=1001)

def test_a_results_folder_names_the_make_target_that_writes_it(tmp_path):
    results = transfer.RESULTS
    assert transfer.make_target(results / "transfer_wider10", {}) == "make results-transfer-wider10"
    assert transfer.make_target(results / "transfer_belief_seeds", {}) == "make results-transfer-belief-seeds"
    assert transfer.make_target(results / "transfer", {}) == "make results-transfer"
    assert transfer.make_target(tmp_path, {"steps_grid": [1, 2]}) == "make results-transfer-steps"
    assert transfer.make_target(tmp_path, {"belief": "wide15"}) == "make results-transfer-wide15"
    assert transfer.make_target(tmp_path, {"belief": "wide36"}) == "make results-transfer-wide36"


def test_validation_episodes_without_a_steps_grid_are_refused():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--val-episodes", "20"], capture_output=True, text=True)
    assert proc.returncode != 0 and "without a grid nothing is chosen on the validation split" in proc.stderr


def _fake_run(out: Path, policy: dict) -> Path:
    """A run folder whose newest checkpoint (step 1000) holds a policy config with ``policy``'s settings."""
    from lerobot_policy_membot import MembotConfig

    model = out / "checkpoints" / "last" / "pretrained_model"
    model.mkdir(parents=True)
    MembotConfig(**policy, device="cpu")._save_pretrained(model)
    (out / "checkpoints" / "last" / "training_state").mkdir(parents=True)
    (out / "checkpoints" / "last" / "training_state" / "training_step.json").write_text(json.dumps({"step": 1000}))
    return out


def test_a_run_trained_with_another_candidate_is_refused_not_reused(tmp_path):
    from membot.evaluation.methods import get_method
    from membot.evaluation.tuning import CANDIDATES

    settings = {name: {"candidate": name, **vars(CANDIDATES[name])}
                for name in ("bounded_wide_mask", "bounded_wide_mask_no_prev")}
    with_prev = settings["bounded_wide_mask"]
    scratch = _fake_run(tmp_path / "scratch", {**get_method("membot_lstm_partial10").policy_settings(
        with_prev["policy"]), "optimizer_lr": with_prev["lr"]})
    with pytest.raises(SystemExit, match=r"observer_input_prev_action: True there, False here.*--work-dir"):
        transfer.train("scratch", "lever-pull-v3", [0], 0, 1000, settings["bounded_wide_mask_no_prev"], None,
                       scratch)
    assert (scratch / "checkpoints" / "last" / "pretrained_model" / "config.json").is_file()  # left as it was
    # the memoryless policy takes no a_{t-1} under either candidate: its run is the same run under both
    memoryless = _fake_run(tmp_path / "memoryless", {**with_prev["policy"], **get_method("memoryless_encoder").policy,
                                                     "optimizer_lr": with_prev["lr"]})
    for s in settings.values():
        transfer.check_run_settings(memoryless, {**s["policy"], **get_method("memoryless_encoder").policy,
                                                 "optimizer_lr": s["lr"]})
