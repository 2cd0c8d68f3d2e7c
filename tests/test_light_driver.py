"""Under Ray the sweep's driver imports no torch, LeRobot or MetaWorld (its workers do): what it spells for itself
agrees with those libraries, its configs leave the checks that need them to a worker, and a whole command-line run
keeps them out of the driver."""

import json
import re
import subprocess
import sys

import pandas as pd
import pytest
from lerobot.utils.constants import CHECKPOINTS_DIR, LAST_CHECKPOINT_LINK, PRETRAINED_MODEL_DIR
from lerobot_policy_membot.masks import MASK_MODES

from membot import paths
from membot.evaluation.sweep_config import EVAL_MODES, EvalDropoutConfig, checked

STACK = ("torch", "lerobot", "lerobot_policy_membot", "metaworld", "mujoco")


def test_the_names_the_driver_spells_for_itself_are_the_libraries_own():
    assert (paths.CHECKPOINTS_DIR, paths.LAST_CHECKPOINT_LINK, paths.MODEL_DIR) == (
        CHECKPOINTS_DIR, LAST_CHECKPOINT_LINK, PRETRAINED_MODEL_DIR)
    assert EVAL_MODES == MASK_MODES


def test_the_sweep_and_tuning_modules_ray_configs_and_row_labels_import_none_of_the_stack():
    code = ("import sys; from membot.evaluation.sweep import EvalDropoutConfig\n"
            "from membot.evaluation.tuning import TuneDropoutConfig\n"
            "cfg = EvalDropoutConfig(preset='small', backend='ray', policy_overrides={'p_mask_max': 0.7})\n"
            "TuneDropoutConfig(backend='ray').validation_sweep('base')\n"
            "from membot.evaluation.report import label; assert label('lerobot_act').startswith('LeRobot ACT')\n"
            f"print(sorted(m for m in {STACK!r} if m in sys.modules))\n"
            f"import mujoco; print(sorted(m for m in {STACK!r} if m in sys.modules))")  # the check sees an import
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split("\n")[:2] == ["[]", "['mujoco']"]


def test_a_ray_config_is_checked_where_the_jobs_run(tmp_path):
    kwargs = dict(preset="small", tasks=["reach-v3", "nope-v3"], output_dir=str(tmp_path / "o"))
    with pytest.raises(ValueError, match="unknown MetaWorld task 'nope-v3'"):
        EvalDropoutConfig(**kwargs)  # the pool's driver checks at once
    on_ray = EvalDropoutConfig(backend="ray", **kwargs)  # the Ray driver leaves it to a worker
    with pytest.raises(ValueError, match="unknown MetaWorld task 'nope-v3'"):
        checked(on_ray)
    fine = EvalDropoutConfig(backend="ray", preset="small", output_dir=str(tmp_path / "o"))
    assert checked(fine) is fine and fine._checked


ray = pytest.importorskip("ray")


def test_a_ray_command_lines_driver_imports_none_of_the_stack_collects_on_a_worker_and_reports_bad_input(tmp_path):
    from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld

    ds = tmp_path / "ds"  # missing: a Ray task collects it, while the driver shows its episodes
    common = ["eval-dropout", "--preset=small", "--backend=ray", "--workers=2", "--methods=[memoryless]",
              "--obs_probs=[0.5,1.0]", "--seeds=[0]", "--episodes=2", "--train_steps=10", "--batch_size=8",
              "--num_envs=2", "--dataset_repo_id=local/ray_collected", f"--dataset_root={ds}", "--demo_episodes=3",
              f"--output_dir={tmp_path / 'out'}", f"--work_dir={tmp_path / 'work'}"]
    code = ("import sys; from membot.cli.main import main\n"
            "code = main(sys.argv[1:])\n"
            f"print('driver', code, sorted(m for m in {STACK!r} if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code, *common, "--tasks=[reach-v3]", "--progress=true"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "driver 0 []" in done.stdout, done.stdout[-3000:]
    assert re.search(r"collect metaworld: 100%.*3/3 \[", done.stderr), done.stderr[-3000:]
    # the frames the pool's way of collecting writes (forked experts, here)
    pool = collect_metaworld(CollectMetaWorldConfig(tasks=["reach-v3"], episodes=3, repo_id="local/pool_collected",
                                                    root=str(tmp_path / "pool_ds"), progress=False))

    def frames(root) -> pd.DataFrame:
        return pd.concat([pd.read_parquet(f) for f in sorted((root / "data").rglob("*.parquet"))], ignore_index=True)

    assert len(frames(ds)) > 0
    pd.testing.assert_frame_equal(frames(ds), frames(pool))
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["backend"] == "ray" and summary["device"] == "cpu"
    assert summary["machine"]["torch"]  # the machine the jobs ran on, read by a worker
    assert sorted(r["p"] for r in summary["summary"]) == [0.5, 1.0]

    bad = subprocess.run([sys.executable, "-c", code, *common, "--tasks=[reach-v3,nope-v3]", "--progress=false"],
                         capture_output=True, text=True, timeout=600)
    assert "driver 2" in bad.stdout, (bad.stdout[-2000:], bad.stderr[-2000:])
    error = [line for line in bad.stderr.splitlines() if line.startswith("membot eval-dropout: error:")]
    assert error and "unknown MetaWorld task 'nope-v3'" in error[0], bad.stderr[-3000:]
    assert "Traceback" not in bad.stderr


def test_tune_dropout_on_ray_keeps_its_driver_light_and_gives_the_pools_episodes(small_dataset, tmp_path):
    from membot.cli.main import main

    cfg_ds, root = small_dataset
    args = ["tune-dropout", "--methods=[memoryless_clean]", "--tasks=[reach-v3]",
            "--grid={a: {train_steps: 6, lr: 0.001}, b: {train_steps: 12, lr: 0.001}}", "--validation_episodes=2",
            "--test_seeds=[0]", "--test_episodes=2", "--train_seeds=[1000]", "--batch_size=8", "--num_envs=2",
            f"--dataset_repo_id={cfg_ds.repo_id}", f"--dataset_root={root}", "--workers=2", "--progress=false"]
    outs = {backend: tmp_path / backend / "out" for backend in ("process", "ray")}
    # the pool's run in this process (its workers fork from a driver that holds the stack anyway), Ray's as a command
    assert main([*args, "--backend=process", f"--output_dir={outs['process']}",
                 f"--work_dir={tmp_path / 'process' / 'work'}"]) == 0
    code = ("import sys; from membot.cli.main import main\n"
            "code = main(sys.argv[1:])\n"
            f"print('driver', code, sorted(m for m in {STACK!r} if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code, *args, "--backend=ray", f"--output_dir={outs['ray']}",
                           f"--work_dir={tmp_path / 'ray' / 'work'}"], capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "driver 0 []" in done.stdout, done.stdout[-3000:]
    selections = [json.loads((out / "selection.json").read_text()) for out in outs.values()]
    assert selections[0]["chosen"] == selections[1]["chosen"]
    pd.testing.assert_frame_equal(*(pd.read_csv(out / "episodes.csv") for out in outs.values()))
    assert json.loads((outs["ray"] / "summary.json").read_text())["backend"] == "ray"
