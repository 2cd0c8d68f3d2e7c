"""scripts/choose_steps.py scores a run's checkpoints on the validation split and reports the chosen ones on the test
split; it rests on the checkpoint at step N of a longer run being the N-step run."""

import importlib.util
import json
import shlex
from pathlib import Path

import pandas as pd
import pytest
import torch
from safetensors.torch import load_file

spec = importlib.util.spec_from_file_location("choose_steps", Path(__file__).parents[1] / "scripts" / "choose_steps.py")
choose_steps = importlib.util.module_from_spec(spec)
spec.loader.exec_module(choose_steps)

COMMON = ("--preset=small --tasks=[reach-v3] --methods=[membot_lstm_partial10,memoryless_encoder] --modes=[iid] "
          "--batch_size=4 --workers=1 --num_envs=2")


def _weights(model: Path) -> dict[str, torch.Tensor]:
    return load_file(model / "model.safetensors")


def test_choose_takes_the_best_minimum_over_tasks_and_fewer_steps_on_a_tie():
    def table(rows):
        return pd.DataFrame(rows, columns=["method", "task", "success"])

    by_steps = {
        100: table([("a", "x", 90), ("a", "y", 40), ("b", "x", 50), ("b", "y", 50)]),
        200: table([("a", "x", 60), ("a", "y", 50), ("b", "x", 70), ("b", "y", 50)]),
    }
    # a: min 40 against 50, the longer run wins; b: min 50 both, the tie goes to fewer steps
    assert choose_steps.choose(by_steps) == {"a": 200, "b": 100}
    episodes = pd.DataFrame({"method": ["a"] * 4, "task": ["x"] * 4, "p": [0.5, 0.5, 1.0, 1.0],
                             "success": [True, False, True, True]})
    assert choose_steps.scores(episodes).to_dict("records") == [{"method": "a", "task": "x", "success": 75.0}]
    with pytest.raises(ValueError, match="no cells of method 'b'"):
        choose_steps.choose({100: by_steps[100], 200: by_steps[200][by_steps[200].method == "a"]})


def test_the_script_chooses_among_one_runs_checkpoints_which_equal_shorter_runs(small_dataset, tmp_path):
    cfg_ds, root = small_dataset
    work, out = tmp_path / "work", tmp_path / "out"
    common = f"{COMMON} --dataset_repo_id={cfg_ds.repo_id} --dataset_root={root} --work_dir={work} --progress=false"
    test_out = out  # the test tables and the selection share a folder, which eval-dropout replaces whole
    choose_steps.main(["--steps", "4", "8", f"--common={common}", "--out", str(out),
                       "--validation=--obs_probs=[0.5,1.0] --seeds=[0] --episodes=1",
                       f"--test=--obs_probs=[1.0] --seeds=[0] --episodes=1 --output_dir={test_out}"])
    selection = json.loads((out / "selection.json").read_text())
    assert selection["steps"] == [4, 8] and set(selection["chosen"]) == {"membot_lstm_partial10",
                                                                          "memoryless_encoder"}
    for method, steps in selection["chosen"].items():
        assert steps in (4, 8) and Path(selection["checkpoints"][method]).parent.name == f"{steps:06d}"
    assert {r["task"] for rows in selection["validation"].values() for r in rows} == {"reach-v3"}
    assert "| chosen |" in (out / "selection.md").read_text()
    for steps in (4, 8):  # validation tables stay in the work folder, never in the output
        summary = json.loads((work / f"validation_steps{steps}" / "summary.json").read_text())
        assert summary["scale"]["split"] == "validation"
    summary = json.loads((test_out / "summary.json").read_text())
    assert summary["scale"]["split"] == "test" and "chosen per method on the validation split" in summary["selection"]
    earlier = {m for m, s in selection["chosen"].items() if s == 4}
    assert set(summary["scale"]["checkpoints"]) == earlier  # the rest act with the run's own last checkpoint

    # the checkpoint at step 4 of the 8-step run is the 4-step run, weight for weight
    from membot.cli.main import _parse
    from membot.evaluation.sweep import EvalDropoutConfig
    from membot.evaluation.sweep_training import checkpoint_dir, ensure_checkpoints

    short = _parse(EvalDropoutConfig, shlex.split(common.replace(str(work), str(tmp_path / "short")))
                   + ["--train_steps=4"])
    ensure_checkpoints(short)
    run = _parse(EvalDropoutConfig, shlex.split(common) + ["--train_steps=8"])
    for method in short.methods:
        four = _weights(choose_steps.step_model(checkpoint_dir(run, method), 4))
        alone = _weights(checkpoint_dir(short, method))
        assert four.keys() == alone.keys()
        for key in four:
            torch.testing.assert_close(four[key], alone[key], rtol=0, atol=0, msg=key)
        eight = _weights(choose_steps.step_model(checkpoint_dir(run, method), 8))
        assert any(not torch.equal(four[k], eight[k]) for k in four)  # the later checkpoint has moved on
    with pytest.raises(ValueError, match=r"no checkpoint of step 5; it has \[2, 4, 6, 8\]"):
        choose_steps.step_model(checkpoint_dir(run, "memoryless_encoder"), 5)

    # a longer grid continues the run and reruns none of the shorter counts' validation cells
    choose_steps.main(["--steps", "4", "8", "16", f"--common={common}", "--out", str(out),
                       "--validation=--obs_probs=[0.5,1.0] --seeds=[0] --episodes=1",
                       f"--test=--obs_probs=[1.0] --seeds=[0] --episodes=1 --output_dir={test_out}"])
    for steps in (4, 8):
        summary = json.loads((work / f"validation_steps{steps}" / "summary.json").read_text())
        assert summary["reused_cells"] == 4  # 2 methods x 2 p's x 1 seed, logged by the first grid
    assert json.loads((out / "selection.json").read_text())["steps"] == [4, 8, 16]


def test_the_script_refuses_the_options_it_sets_itself(tmp_path):
    with pytest.raises(SystemExit, match="sets --train_steps"):
        choose_steps.main(["--steps", "4", "8", "--common", f"{COMMON} --train_steps=8", "--out", str(tmp_path),
                           "--validation=--seeds=[0]"])
    with pytest.raises(SystemExit, match="distinct step counts"):
        choose_steps.main(["--steps", "4", "4", "--common", COMMON, "--out", str(tmp_path), "--validation="])
    assert not any(tmp_path.iterdir())
