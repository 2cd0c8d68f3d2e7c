"""eval-dropout: the harness on the scripted expert, metrics by hand, resume, determinism, bad input,
and the whole pipeline (train -> sweep -> tables and plots) on a tiny collected dataset."""

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from membot.evaluation.report import paper_column, per_seed, summarize
from membot.evaluation.sweep import EvalDropoutConfig, checkpoint_dir, checkpoint_id, read_cells, run_eval_dropout


def expert_cfg(tmp_path: Path, **kw) -> EvalDropoutConfig:
    args = dict(preset="small", methods=["expert"], tasks=["push-v3"], obs_probs=[0.5, 1.0], seeds=[0],
                episodes=10, workers=1, num_envs=5, output_dir=str(tmp_path / "out"),
                work_dir=str(tmp_path / "work"), progress=False)
    args.update(kw)
    return EvalDropoutConfig(**args)


def success(out: Path, method: str, task: str, p: float, mode: str = "iid") -> float:
    s = pd.read_csv(out / "summary.csv")
    row = s[(s.method == method) & (s.task == task) & (s["mode"] == mode) & np.isclose(s.p, p)]
    assert len(row) == 1
    return float(row["success_mean"].iloc[0])


def test_expert_succeeds_at_full_observation_and_a_memoryless_expert_degrades_under_dropout(tmp_path):
    out = run_eval_dropout(expert_cfg(tmp_path))
    assert success(out, "expert", "push-v3", 1.0) >= 90.0
    # the scripted expert has no memory: zeroed frames send it the wrong way
    assert success(out, "expert", "push-v3", 0.5) <= success(out, "expert", "push-v3", 1.0) - 30.0
    episodes = pd.read_csv(out / "episodes.csv")
    assert len(episodes) == 20 and set(episodes["episode"]) == set(range(10))
    # the observed fraction follows p (10 episodes of up to 150 steps: loose bounds)
    seen = episodes.groupby("p")["available_fraction"].mean()
    assert seen[1.0] == 1.0 and 0.4 < seen[0.5] < 0.6
    for name in ("table_absolute.md", "table_relative.md", "summary.json", "fig_dropout_iid.png",
                 "fig_retention_iid.png"):
        assert (out / name).is_file(), name
    meta = json.loads((out / "summary.json").read_text())
    assert meta["scale"]["episodes"] == 10 and meta["machine"]["cores"] >= 1


def test_degradation_and_retention_match_hand_computed_values():
    rows = []
    # seed 0: 8/10 at p=1, 4/10 at p=0.5; seed 1: 10/10 and 5/10; returns 10 vs 6 and 20 vs 10
    for seed, (n1, n05, r1, r05) in enumerate([(8, 4, 10.0, 6.0), (10, 5, 20.0, 10.0)]):
        for p, n, r in ((1.0, n1, r1), (0.5, n05, r05)):
            rows += [{"method": "m", "task": "t", "mode": "iid", "p": p, "seed": seed, "episode": k,
                      "success": k < n, "episode_return": r} for k in range(10)]
    df = pd.DataFrame(rows)
    seeds = per_seed(df).set_index(["seed", "p"])
    assert seeds.loc[(0, 0.5), "success"] == pytest.approx(40.0)
    assert seeds.loc[(0, 0.5), "success_retention"] == pytest.approx(0.5)
    assert seeds.loc[(0, 0.5), "success_degradation"] == pytest.approx(-50.0)
    assert seeds.loc[(0, 0.5), "ret_retention"] == pytest.approx(0.6)
    s = summarize(df).set_index("p")
    assert s.loc[0.5, "success_mean"] == pytest.approx(45.0)
    assert s.loc[0.5, "success_std"] == pytest.approx(5.0)  # population std of (40, 50)
    assert s.loc[0.5, "success_retention_mean"] == pytest.approx(0.5)
    assert s.loc[0.5, "ret_degradation_mean"] == pytest.approx((-40.0 + -50.0) / 2)
    assert s.loc[1.0, "success_retention_mean"] == pytest.approx(1.0)
    assert paper_column(0.5) == "p0.5" and paper_column(0.55) == "p0.55" and paper_column(1.0) == "p1.0"


def test_resume_skips_finished_cells_and_same_seeds_give_same_numbers(tmp_path):
    cfg = expert_cfg(tmp_path, tasks=["reach-v3"], episodes=4, obs_probs=[0.6, 1.0])
    run_eval_dropout(cfg)
    log = Path(cfg.work_dir) / "cells.jsonl"
    first = read_cells(log)
    assert len(first) == 2
    # a crash mid-write leaves a cut line: it is ignored, and only missing cells run
    with open(log, "a") as f:
        f.write('{"method": "expert", "task": "reach-v3", "mo')
    more = expert_cfg(tmp_path, tasks=["reach-v3"], episodes=4, obs_probs=[0.6, 0.8, 1.0])
    out = run_eval_dropout(more)
    cells = read_cells(log)
    assert len(cells) == 3 and cells[:2] == first  # the two finished cells were not run again
    again = run_eval_dropout(expert_cfg(tmp_path / "b", tasks=["reach-v3"], episodes=4, obs_probs=[0.6, 0.8, 1.0]))
    a, b = pd.read_csv(out / "episodes.csv"), pd.read_csv(again / "episodes.csv")
    pd.testing.assert_frame_equal(a, b)


@pytest.mark.parametrize("args, match", [
    (["--obs_probs=[0.0,1.0]"], "outside \\(0, 1\\]"),
    (["--obs_probs=[0.5,1.5]"], "outside \\(0, 1\\]"),
    (["--tasks=[push-v9]"], "unknown MetaWorld task"),
    (["--methods=[membot_transformer]"], "unknown method"),
    (["--checkpoints={membot_lstm_full: /nonexistent/ckpt}"], "checkpoint for 'membot_lstm_full' not found"),
    (["--obs_probs=[0.5,0.9]"], "needs p=1.0"),
    (["--camera_dropout=cameras"], "need --cameras"),
    (["--cameras=[corner]", "--image_size=4"], "image_size=4 must be >= 8"),
])
def test_bad_input_is_a_clear_error_and_writes_nothing(tmp_path, args, match, membot_cli):
    out, work = tmp_path / "out", tmp_path / "work"
    argv = ["eval-dropout", f"--output_dir={out}", f"--work_dir={work}", "--progress=false", *args]
    code, stderr = membot_cli(argv, executable=args[0].startswith("--tasks="))  # the executable once, the rest here
    assert code == 2, stderr
    assert "membot eval-dropout: error:" in stderr
    assert re.search(match, stderr), stderr
    assert not out.exists() and not work.exists()


def _lstm_and_memoryless(small_dataset, out: Path, work: Path) -> EvalDropoutConfig:
    """A full-history LSTM and a memoryless policy on reach, iid and burst, 30 training steps, 2 workers."""
    cfg_ds, root = small_dataset
    return EvalDropoutConfig(
        preset="small", methods=["membot_lstm_full", "memoryless"], tasks=["reach-v3"], obs_probs=[0.5, 1.0],
        modes=["iid", "burst"], burst_obs_probs=[0.5, 1.0], seeds=[0, 1], episodes=3, train_steps=30,
        batch_size=16, dataset_repo_id=cfg_ds.repo_id, dataset_root=str(root), workers=2, num_envs=3,
        output_dir=str(out), work_dir=str(work), progress=False)


def test_several_configs_train_and_evaluate_on_one_pool_each_in_its_own_log(small_dataset, tmp_path):
    """tune-dropout's validation: configs whose runs share one training (b acts by draws, a by the mean) train once
    and run all their cells on one pool, b's cells as soon as a's run is copied to b, while a longer run trains."""
    from membot.evaluation.sweep import train_and_evaluate, train_and_evaluate_all

    a = _lstm_and_memoryless(small_dataset, tmp_path / "out_a", tmp_path / "a")
    b = dataclasses.replace(a, work_dir=str(tmp_path / "b"), output_dir=str(tmp_path / "out_b"),
                            policy_overrides={"action_selection": "sample"})
    (records_a, records_b), copied = train_and_evaluate_all([a, b])
    assert sorted(copied) == [str(tmp_path / "b/checkpoints" / m) for m in ("membot_lstm_full", "memoryless")]
    for cfg, records in ((a, records_a), (b, records_b)):
        logged = read_cells(Path(cfg.work_dir) / "cells.jsonl")
        # its own cells, each once (burst at p = 1 is iid's cell), and every cell's records
        assert len(logged) == len(cfg.run_cells()) == 12 and len(records) == len(cfg.cells()) * 3 == 48
        assert {r["checkpoint"] for r in logged if r["method"] == "memoryless"} == {
            checkpoint_id(checkpoint_dir(cfg, "memoryless"))}
        # the memoryless run trains in a fraction of the full-history LSTM's time: its cells, b's included (b's
        # checkpoints are copies made once a's run is written), run on the other worker while the LSTM trains
        assert logged[0]["method"] == "memoryless", [r["method"] for r in logged]
        # each log holds its config's cells: run alone now, the config evaluates nothing and gives the same records
        pd.testing.assert_frame_equal(records, train_and_evaluate(cfg))
    assert not records_a["episode_return"].equals(records_b["episode_return"])  # b acts by draws
    with pytest.raises(ValueError, match="must share backend, workers and ray_address"):
        train_and_evaluate_all([a, dataclasses.replace(b, workers=1)])


def test_pipeline_trains_missing_checkpoints_then_writes_tables_and_plots(small_dataset, tmp_path):
    cfg = _lstm_and_memoryless(small_dataset, tmp_path / "out", tmp_path / "work")
    out = run_eval_dropout(cfg)
    # one pool trains and evaluates: the memoryless run trains in a fraction of the full-history LSTM's time, and
    # its cells run on the other worker while the LSTM still trains, so they are the first the log holds
    logged = [r["method"] for r in read_cells(tmp_path / "work" / "cells.jsonl")]
    assert logged[0] == "memoryless", logged
    for method in cfg.methods:
        state = tmp_path / "work" / "checkpoints" / method / "checkpoints/last/training_state/training_step.json"
        assert json.loads(state.read_text())["step"] == 30  # membot train's (lerobot-train's) layout
        assert (checkpoint_dir(cfg, method) / "train_config.json").is_file()  # rerun with membot/lerobot-train
    episodes = pd.read_csv(out / "episodes.csv")
    assert len(episodes) == 2 * 2 * 2 * 2 * 3  # methods x modes x p x seeds x episodes
    table = (out / "table_absolute.md").read_text()
    assert "MEMBOT - LSTM (Full)" in table and "Memoryless Policy" in table and "burst dropout" in table
    assert "**" in table  # the best value per column is marked
    for name in ("fig_dropout_iid.png", "fig_dropout_burst.png", "fig_retention_burst.png"):
        assert (out / name).stat().st_size > 1000
    card_table = (checkpoint_dir(cfg, "membot_lstm_full") / "eval_dropout.md")
    assert "| reach-v3 | burst |" in card_table.read_text()
    # rerun: nothing to train, nothing to evaluate, same numbers
    again = run_eval_dropout(cfg)
    pd.testing.assert_frame_equal(episodes, pd.read_csv(again / "episodes.csv"))


def test_a_work_folder_never_passes_off_a_run_or_cells_for_other_settings(small_dataset, tmp_path):
    cfg_ds, root = small_dataset
    cfg = EvalDropoutConfig(
        preset="small", methods=["memoryless"], tasks=["reach-v3"], obs_probs=[0.5, 1.0], modes=["iid"], seeds=[0],
        episodes=2, train_steps=20, batch_size=16, dataset_repo_id=cfg_ds.repo_id, dataset_root=str(root),
        workers=1, num_envs=2, output_dir=str(tmp_path / "out"), work_dir=str(tmp_path / "work"), progress=False)
    run_eval_dropout(cfg)
    log = tmp_path / "work" / "cells.jsonl"
    first = read_cells(log)
    weights = checkpoint_id(checkpoint_dir(cfg, "memoryless"))
    assert len(first) == 2 and all(c["checkpoint"] == weights for c in first)
    # other training settings, or fewer steps than the run has, are refused before anything runs
    for change, match in (({"lr": 3e-4}, r"policy.optimizer_lr: trained with 0.001, asked 0.0003"),
                          ({"batch_size": 8}, r"batch_size: trained with 16, asked 8"),
                          ({"train_steps": 10}, r"trained to step 20, past the 10 steps")):
        with pytest.raises(ValueError, match=match):
            run_eval_dropout(dataclasses.replace(cfg, **change))
        assert read_cells(log) == first
    # a run saved before a setting existed ran with its default: still the same run
    saved = checkpoint_dir(cfg, "memoryless") / "train_config.json"
    config = json.loads(saved.read_text())
    del config["policy"]["observer_skip"]
    saved.write_text(json.dumps(config))
    run_eval_dropout(cfg)
    assert read_cells(log) == first
    # more steps continue the run, and the cells of the old weights run again with the new ones
    longer = dataclasses.replace(cfg, train_steps=30)
    run_eval_dropout(longer)
    cells = read_cells(log)
    new_id = checkpoint_id(checkpoint_dir(longer, "memoryless"))
    assert len(cells) == 4 and new_id != first[0]["checkpoint"]
    assert {c["checkpoint"] for c in cells[2:]} == {new_id}
    run_eval_dropout(dataclasses.replace(cfg, train_steps=40))  # a run resumed once is still the same run
    assert len(read_cells(log)) == 6


def test_a_policy_that_samples_its_actions_gives_each_cell_the_same_draws_every_run(small_dataset, tmp_path):
    from membot.evaluation.sweep import _eval_cell

    cfg_ds, root = small_dataset
    cfg = EvalDropoutConfig(
        preset="small", methods=["memoryless"], tasks=["reach-v3"], obs_probs=[0.5, 1.0], modes=["iid"], seeds=[0],
        episodes=2, train_steps=20, batch_size=16, dataset_repo_id=cfg_ds.repo_id, dataset_root=str(root),
        policy_overrides={"action_selection": "sample"}, workers=1, num_envs=2, output_dir=str(tmp_path / "out"),
        work_dir=str(tmp_path / "work"), progress=False)
    run_eval_dropout(cfg)
    saved = json.loads((checkpoint_dir(cfg, "memoryless") / "config.json").read_text())
    assert saved["action_selection"] == "sample"  # the checkpoint acts as it was configured, wherever it loads
    cell = ("memoryless", "reach-v3", "iid", 1.0, 0)
    torch.manual_seed(1)
    first = _eval_cell((cfg, cell))["episodes"]
    torch.manual_seed(2)  # whatever ran before in the worker
    assert _eval_cell((cfg, cell))["episodes"] == first
    other_seed = _eval_cell((cfg, ("memoryless", "reach-v3", "iid", 1.0, 1)))["episodes"]
    assert [e["episode_return"] for e in other_seed] != [e["episode_return"] for e in first]


def test_membot_rows_feed_the_previous_action_unless_a_run_turns_it_off(tmp_path):
    """The policy's default leaves a_{t-1} out of the observer's inputs; the sweep's MEMBOT rows keep it, the recipe
    their committed results were trained with, unless the run's policy_overrides say otherwise; a memoryless row never
    takes it, whatever the overrides say."""
    from lerobot_policy_membot import MembotConfig

    from membot.evaluation.sweep_training import _pretrain_config

    assert MembotConfig().observer_input_prev_action is False

    def prev_action(method: str, **overrides) -> bool:
        cfg = EvalDropoutConfig(preset="small", policy_overrides=overrides, work_dir=str(tmp_path / "work"),
                                output_dir=str(tmp_path / "out"), progress=False)
        return _pretrain_config(cfg, method, None).policy.observer_input_prev_action

    assert prev_action("membot_lstm_partial10") is True
    assert prev_action("membot_gru") is True
    assert prev_action("membot_lstm_partial10", observer_input_prev_action=False) is False
    assert prev_action("memoryless", observer_input_prev_action=True) is False
    assert prev_action("framestack4") is False


def test_a_dataset_without_a_requested_task_is_a_clear_error(small_dataset, tmp_path):
    cfg_ds, root = small_dataset  # reach-v3 and drawer-close-v3 only
    cfg = EvalDropoutConfig(preset="small", methods=["memoryless"], tasks=["push-v3"], obs_probs=[1.0],
                            dataset_repo_id=cfg_ds.repo_id, dataset_root=str(root), output_dir=str(tmp_path / "o"),
                            work_dir=str(tmp_path / "w"), progress=False)
    with pytest.raises(ValueError, match=r"has no demos of \['push-v3'\]"):
        run_eval_dropout(cfg)
    assert not (tmp_path / "w" / "checkpoints").exists()  # refused before training anything


def test_an_existing_dataset_sets_the_demos_a_run_records_and_refuses_another_count(small_dataset, tmp_path):
    from membot.evaluation import sweep

    cfg_ds, root = small_dataset  # 3 demos per task; the small preset's default is 10

    def config(**kw) -> EvalDropoutConfig:
        return EvalDropoutConfig(preset="small", methods=["memoryless"], tasks=["reach-v3"], obs_probs=[1.0],
                                 dataset_repo_id=cfg_ds.repo_id, dataset_root=str(root), progress=False,
                                 output_dir=str(tmp_path / "o"), work_dir=str(tmp_path / "w"), **kw)

    unset, same = config(), config(demo_episodes=3)
    assert unset.demo_episodes == 10  # the preset's, until the dataset is read
    assert [c.demo_episodes for c, _, _ in sweep.prepare([unset, config(), same])] == [3, 3, 3]
    assert unset.scale()["demo_episodes"] == 3  # what the outputs record
    with pytest.raises(ValueError, match=r"holds 3 demos per task, but this run asks for demo_episodes=10"):
        sweep.prepare([config(demo_episodes=10)])


def test_a_dataset_made_elsewhere_records_its_own_demos_and_one_count_per_task(small_dataset, tmp_path):
    """A LeRobot dataset without our meta/membot.json (here cut by LeRobot's own tools) is counted from LeRobot's
    metadata: the run records its demos per task, and tasks holding different counts are refused by name."""
    from lerobot.datasets.dataset_tools import delete_episodes
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from membot.evaluation import sweep

    cfg_ds, root = small_dataset  # 3 demos of reach-v3 and of drawer-close-v3
    source = LeRobotDataset(cfg_ds.repo_id, root=root)
    task_of = {e["episode_index"]: e["tasks"][0] for e in source.meta.episodes}
    first = {t: min(e for e, u in task_of.items() if u == t) for t in set(task_of.values())}

    def cut(name: str, episodes: list[int]) -> Path:
        out = tmp_path / name
        delete_episodes(source, episodes, output_dir=out, repo_id=f"local/{name}")
        assert not (out / "meta" / "membot.json").exists()  # made elsewhere: no record of ours
        return out

    def config(out: Path) -> EvalDropoutConfig:
        return EvalDropoutConfig(preset="small", methods=["memoryless"], tasks=["reach-v3"], obs_probs=[1.0],
                                 dataset_repo_id=f"local/{out.name}", dataset_root=str(out), progress=False,
                                 output_dir=str(tmp_path / "o"), work_dir=str(tmp_path / "w"))

    balanced = config(cut("two_each", sorted(first.values())))
    assert [c.demo_episodes for c, _, _ in sweep.prepare([balanced])] == [2]  # not the preset's 10
    uneven = cut("uneven", [first["reach-v3"]])
    with pytest.raises(ValueError, match=r"holds 2-3 demos per task \(\{.*'reach-v3': 2.*\}\).*--episodes_per_task=N"):
        sweep.prepare([config(uneven)])


def test_tasks_beyond_the_presets_get_a_dataset_and_folders_of_their_own():
    from membot.evaluation.sweep_config import tasks_key

    demo = EvalDropoutConfig(preset="demo", progress=False)
    assert (demo.dataset_repo_id, demo.work_dir) == ("local/membot_demo_standard", "outputs/eval_dropout/standard/demo")
    subset = EvalDropoutConfig(preset="demo", tasks=["plate-slide-v3"], progress=False)  # the demo dataset has it
    assert (subset.dataset_repo_id, subset.work_dir, subset.output_dir) == (
        demo.dataset_repo_id, demo.work_dir, demo.output_dir)
    own = EvalDropoutConfig(preset="demo", tasks=["window-open-v3", "button-press-topdown-v3"], progress=False)
    assert own.dataset_repo_id == "local/membot_demo_standard_button-press-topdown_window-open"
    assert own.work_dir == "outputs/eval_dropout/standard/demo_button-press-topdown_window-open"
    assert own.output_dir == "outputs/eval_dropout/standard_button-press-topdown_window-open"
    # the cpu preset's would be results/: a run on other tasks stays under outputs/
    cpu = EvalDropoutConfig(preset="cpu", tasks=["door-open-v3"], progress=False)
    assert cpu.output_dir == "outputs/eval_dropout/standard_door-open" and cpu.dataset_repo_id.endswith("_door-open")
    many = [f"{t}-v3" for t in ("door-open", "door-close", "drawer-open", "window-close", "button-press")]
    assert tasks_key(many) == tasks_key(many[::-1]) and tasks_key(many).startswith("_tasks-")  # long: a digest
    given = EvalDropoutConfig(preset="demo", tasks=["window-open-v3"], dataset_repo_id="local/mine",
                              work_dir="w", output_dir="o", progress=False)
    assert (given.dataset_repo_id, given.work_dir, given.output_dir) == ("local/mine", "w", "o")


def test_prepare_checks_a_shared_dataset_once_and_each_different_ask_of_it(small_dataset, tmp_path, monkeypatch):
    from membot.evaluation import sweep

    cfg_ds, root = small_dataset
    reads = []
    real = sweep._dataset_demos
    monkeypatch.setattr(sweep, "_dataset_demos", lambda *a: reads.append(a) or real(*a))  # counts, reads for real

    def config(seed: int, tasks: list[str]) -> EvalDropoutConfig:
        return EvalDropoutConfig(preset="small", methods=["memoryless"], tasks=tasks, obs_probs=[1.0],
                                 train_seed=seed, dataset_repo_id=cfg_ds.repo_id, dataset_root=str(root),
                                 output_dir=str(tmp_path / f"o{seed}"), work_dir=str(tmp_path / f"w{seed}"),
                                 progress=False)

    same = [config(s, ["reach-v3"]) for s in range(3)]  # tune-dropout's candidates and seeds: one dataset
    assert [missing for _, missing, _ in sweep.prepare(same)] == [False] * 3
    assert len(reads) == 1
    with pytest.raises(ValueError, match=r"has no demos of \['push-v3'\]"):  # another ask is checked anew
        sweep.prepare([*same, config(3, ["push-v3"])])
    assert len(reads) == 3


def test_validation_and_test_splits_share_no_positions_and_no_masks():
    import pickle

    from membot.dropout import DropoutConfig, episode_rng, sample_mask
    from membot.envs.metaworld import mt1_position_sets
    from membot.evaluation.rollout import eval_options
    from membot.protocols import METAWORLD_TASKS, get_protocol

    protocol = get_protocol("standard")
    seeds = {split: {protocol.eval_position_seed(s, split) for s in protocol.eval_seeds}
             for split in ("test", "validation")}
    assert not seeds["test"] & seeds["validation"]
    assert protocol.demo_position_seed not in seeds["test"] | seeds["validation"]
    for task in METAWORLD_TASKS:
        vectors = {split: {pickle.loads(t.data)["rand_vec"].round(6).tobytes() for seed in seeds[split]
                           for t in mt1_position_sets(task, seed)} for split in seeds}
        demos = {pickle.loads(t.data)["rand_vec"].round(6).tobytes() for t in mt1_position_sets(task, 0)}
        assert not vectors["test"] & vectors["validation"], task
        assert not (vectors["test"] | vectors["validation"]) & demos, task
    dropout = DropoutConfig("iid", 0.5)
    test, val = (eval_options(protocol, 0, dropout, split=split) for split in ("test", "validation"))
    assert (test["position_seed"], val["position_seed"]) == (1000, 2000) and test["mask_seed"] != val["mask_seed"]
    masks = {split: sample_mask(dropout, 150, episode_rng(opts["mask_seed"], 0)) for split, opts in
             (("test", test), ("validation", val))}
    assert not np.array_equal(masks["test"], masks["validation"])
    with pytest.raises(ValueError, match="split='train'"):
        EvalDropoutConfig(preset="small", split="train")


def test_a_validation_sweep_reuses_no_test_cells(tmp_path):
    test = run_eval_dropout(expert_cfg(tmp_path, tasks=["reach-v3"], episodes=3, obs_probs=[0.5, 1.0]))
    val = run_eval_dropout(expert_cfg(tmp_path, tasks=["reach-v3"], episodes=3, obs_probs=[0.5, 1.0],
                                      split="validation", output_dir=str(tmp_path / "val_out")))
    cells = read_cells(tmp_path / "work" / "cells.jsonl")
    assert sorted(c["split"] for c in cells) == ["test"] * 2 + ["validation"] * 2  # both ran, none reused
    a, b = pd.read_csv(test / "episodes.csv"), pd.read_csv(val / "episodes.csv")
    assert not np.allclose(a["episode_return"], b["episode_return"])  # other positions, other outcomes
    assert "validation split" in (val / "table_absolute.md").read_text()
    import json

    assert json.loads((val / "summary.json").read_text())["reused_cells"] == 0  # the test cells were not its own
    again = run_eval_dropout(expert_cfg(tmp_path, tasks=["reach-v3"], episodes=3, obs_probs=[0.5, 1.0]))
    summary = json.loads((again / "summary.json").read_text())
    assert summary["reused_cells"] == 2 and summary["device"] == ("cuda" if torch.cuda.is_available() else "cpu")
