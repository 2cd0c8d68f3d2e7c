"""membot tune-dropout: candidates scored on the validation split only, the choice rule, the test run of the chosen
checkpoints, and the per-task targets computed from episode records."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from membot.evaluation.report import difference_interval, ratio_interval
from membot.evaluation.sweep import read_cells
from membot.evaluation.tuning import Candidate, TuneDropoutConfig, choose, targets, task_scores, tune_dropout


def records(rows: list[tuple]) -> pd.DataFrame:
    """(method, task, mode, p, successes, episodes) -> one record per episode, seed 0."""
    out = []
    for method, task, mode, p, k, n in rows:
        out += [{"method": method, "task": task, "mode": mode, "p": p, "seed": 0, "episode": i, "success": i < k,
                 "episode_return": 0.0, "length": 150, "available_fraction": p} for i in range(n)]
    return pd.DataFrame(out)


def cells_of(method: str, task: str, clean: int, iid: int, burst: int, n: int = 10) -> list[tuple]:
    return [(method, task, "iid", 1.0, clean, n), (method, task, "burst", 1.0, clean, n),
            (method, task, "iid", 0.5, iid, n), (method, task, "burst", 0.5, burst, n)]


def test_choice_maximises_the_worst_task_then_the_mean_then_the_earlier_candidate():
    a = task_scores(records(cells_of("m", "t1", 10, 10, 10) + cells_of("m", "t2", 4, 4, 4)), 0.5)  # min 40, mean 70
    b = task_scores(records(cells_of("m", "t1", 6, 6, 6) + cells_of("m", "t2", 6, 6, 6)), 0.5)  # min 60
    c = task_scores(records(cells_of("m", "t1", 6, 6, 6) + cells_of("m", "t2", 6, 6, 6)), 0.5)  # tie with b
    assert a.set_index("task").loc["t2", "score"] == pytest.approx(40.0)
    assert choose({"a": a, "b": b, "c": c}, ["a", "b", "c"]) == {"m": "b"}
    assert choose({"a": a, "c": c, "b": b}, ["a", "c", "b"]) == {"m": "c"}


def test_newcombe_difference_interval_matches_the_published_examples():
    # Newcombe (1998), Statistics in Medicine 17:873, Table II, method 10 (hybrid score)
    for (k1, n1, k2, n2), (low, high) in {(56, 70, 48, 80): (0.0524, 0.3339), (9, 10, 3, 10): (0.1705, 0.8090),
                                          (5, 56, 0, 29): (-0.0381, 0.1926), (0, 10, 0, 20): (-0.1611, 0.2775),
                                          (10, 10, 0, 20): (0.6791, 1.0000)}.items():
        assert difference_interval(k1, n1, k2, n2) == pytest.approx((low, high), abs=1e-4)
    with pytest.raises(ValueError, match="11/10"):
        difference_interval(11, 10, 3, 10)


def test_retention_interval_covers_the_true_ratio_and_meets_wilson_at_a_perfect_denominator():
    from scipy.stats import binomtest

    rng = np.random.default_rng(0)
    for p1, p2, n in ((0.7, 0.99, 300), (0.5, 0.8, 100)):  # a retention like push's under bursts, and a middling one
        draws = zip(rng.binomial(n, p1, 1000), rng.binomial(n, p2, 1000), strict=True)
        hits = [low <= p1 / p2 <= high for low, high in (ratio_interval(int(a), n, int(b), n) for a, b in draws)]
        assert 0.93 <= np.mean(hits) <= 0.98, (p1, p2, np.mean(hits))
    # over a cell that always succeeds, the lower end is the numerator's own Wilson lower end
    wilson = binomtest(209, 300).proportion_ci(confidence_level=0.95, method="wilson")
    assert ratio_interval(209, 300, 300, 300)[0] == pytest.approx(wilson.low)
    low, high = ratio_interval(30, 30, 30, 30)
    assert low < 1.0 < high
    assert ratio_interval(0, 30, 30, 30)[0] == 0.0
    with pytest.raises(ValueError, match="0 < k2"):
        ratio_interval(3, 10, 0, 10)


def test_targets_are_per_task_minima_with_the_memoryless_comparison():
    recs = records(cells_of("membot_lstm_partial10", "t1", 10, 9, 7) + cells_of("membot_lstm_partial10", "t2", 8, 8, 8)
                   + cells_of("membot_lstm_partial10", "t3", 3, 3, 3)
                   + cells_of("memoryless", "t1", 10, 0, 0) + cells_of("memoryless", "t2", 10, 1, 1)
                   + cells_of("memoryless", "t3", 10, 0, 0)
                   + cells_of("memoryless_encoder", "t1", 9, 0, 0) + cells_of("memoryless_encoder", "t2", 7, 0, 0)
                   + cells_of("memoryless_encoder", "t3", 0, 0, 0))
    r = targets(recs, 0.5, ["membot_lstm_partial10"])["membot_lstm_partial10"]
    assert r["min_success_1"] == pytest.approx(30.0)
    assert r["min_retention_iid"] == pytest.approx(0.9)  # t1: 90 / 100
    assert r["min_retention_burst"] == pytest.approx(0.7)
    # each retention carries its interval, and the minimum the interval of the task that gives it (t1: 7/10 over 10/10)
    assert r["tasks"]["t2"]["retention_iid_interval"] == pytest.approx(list(ratio_interval(8, 10, 8, 10)))
    assert r["min_retention_burst_interval"] == pytest.approx(list(ratio_interval(7, 10, 10, 10)))
    assert r["tasks"]["t2"]["best_memoryless"] == "memoryless" and r["tasks"]["t2"]["best_memoryless_1"] == 100.0
    # 8/10 against 10/10: the difference's interval reaches 0 (-20 [-49.0, +11.0]), so t2 is not worse; its own
    # Wilson upper end (94.3) stays below 100, which the earlier rule counted as worse
    t1, t2, t3 = (r["tasks"][t] for t in ("t1", "t2", "t3"))
    assert t2["difference_1"] == pytest.approx([100 * x for x in difference_interval(8, 10, 10, 10)])
    assert t2["difference_1"][0] < 0 < t2["difference_1"][1]
    assert t2["not_worse_than_memoryless"] and not t2["high_reaches_memoryless"]
    # 3/10 against 10/10 is worse by both rules; 10/10 against 10/10 by neither
    assert not t3["not_worse_than_memoryless"] and not t3["high_reaches_memoryless"] and t3["difference_1"][1] < 0
    assert t1["not_worse_than_memoryless"] and t1["high_reaches_memoryless"]
    assert r["not_worse_than_memoryless_every_task"] is False and r["high_reaches_memoryless_every_task"] is False


def test_tune_dropout_chooses_on_validation_and_reports_the_chosen_checkpoints_on_test(small_dataset, tmp_path):
    cfg_ds, root = small_dataset
    cfg = TuneDropoutConfig(
        methods=["membot_lstm_partial10", "memoryless_clean"], tasks=["reach-v3"],
        grid={"a": Candidate(6, 1e-3), "b": Candidate(12, 1e-3, {"p_mask_max": 0.7})},
        validation_episodes=2, test_seeds=[0], test_episodes=3, train_seeds=[1000, 1001], batch_size=8,
        dataset_repo_id=cfg_ds.repo_id,
        dataset_root=str(root), output_dir=str(tmp_path / "out"), work_dir=str(tmp_path / "work"), workers=1,
        num_envs=2, progress=False)
    out = tune_dropout(cfg)
    selection = json.loads((out / "selection.json").read_text())
    assert set(selection["chosen"]) == set(cfg.methods) and set(selection["chosen"].values()) <= {"a", "b"}
    # both candidates' validation runs shared one pool, and each one's tables say what their wall time covers
    for name in ("a", "b"):
        header = (tmp_path / "work" / name / "validation" / "table_intervals.md").read_text()
        assert "min (all 2 validation runs of this tuning, on one pool)." in header, header[:1500]
        assert f"{cfg.grid[name].train_steps} pretraining steps" in header  # the sweep that trained says how
    # the test run trains nothing (it acts the chosen checkpoints): its tables give no training scale of their own
    test_header = (out / "table_intervals.md").read_text().split("\n\n| ")[0]
    assert "no pretraining here (every method acts a given checkpoint)" in test_header, test_header[:1500]
    assert "pretraining steps" not in test_header
    # the candidates ran on validation positions only, the test run on test positions only
    for name in ("a", "b"):
        assert {c["split"] for c in read_cells(tmp_path / "work" / name / "cells.jsonl")} == {"validation"}
    test_logs = sorted((tmp_path / "work" / "test").glob("*/cells.jsonl"))  # one folder per choice and seed
    test_cells = [c for log in test_logs for c in read_cells(log)]
    assert {c["split"] for c in test_cells} == {"test"}
    assert not [c for c in test_cells if c["mode"] == "burst" and c["p"] == 1.0]  # reported from the iid cell
    episodes = pd.read_csv(out / "episodes.csv")
    clean = episodes[episodes["p"] == 1.0].set_index(["method", "train_seed", "mode", "episode"])["success"]
    # two training seeds: every cell pools both runs' episodes, on the same positions and masks
    assert len(episodes) == 2 * 2 * 4 * 3 and sorted(episodes["train_seed"].unique()) == [1000, 1001]
    clean = clean.xs(1000, level="train_seed") if "train_seed" in clean.index.names else clean
    assert clean.xs("burst", level="mode").equals(clean.xs("iid", level="mode"))
    # the test run evaluated the chosen candidate's checkpoints, and the overrides reached only the masked method
    summary = json.loads((out / "summary.json").read_text())
    for method, name in selection["chosen"].items():
        assert summary["scale"]["checkpoints"][method].startswith(str(tmp_path / "work" / name))
    lstm_b = json.loads((tmp_path / "work/b/checkpoints/membot_lstm_partial10/checkpoints/last/pretrained_model"
                         "/config.json").read_text())
    clean_b = json.loads((tmp_path / "work/b/checkpoints/memoryless_clean/checkpoints/last/pretrained_model"
                          "/config.json").read_text())
    assert lstm_b["p_mask_max"] == 0.7 and clean_b["p_mask_max"] == 0.0
    # the second training seed's runs of the chosen settings: trained with that seed, other weights, own test cells
    from safetensors.torch import load_file

    for method, name in selection["chosen"].items():
        runs = {k: tmp_path / "work" / name / "checkpoints" / sub / method / "checkpoints/last/pretrained_model"
                for k, sub in ((1000, ""), (1001, "train_seed_1001"))}
        train = json.loads((runs[1001] / "train_config.json").read_text())
        assert train["seed"] == 1001
        w0, w1 = (load_file(runs[k] / "model.safetensors") for k in (1000, 1001))
        assert any(not (w0[k] == w1[k]).all() for k in w0)
        assert summary["test_checkpoints"]["1001"][method] == str(runs[1001])
    assert len(list((tmp_path / "work" / "test").glob("*/cells.jsonl"))) == 2
    assert set(selection["targets"]["membot_lstm_partial10"]["per_train_seed"]) == {"1000", "1001"}
    assert "seed 1001" in (out / "targets.md").read_text()
    assert "training seeds 1000, 1001" in summary["selection"]
    assert "validation split" in summary["selection"] and "selection.md" in summary["selection"]
    assert "| reach-v3 |" in (out / "targets.md").read_text()
    assert "**" in (out / "selection.md").read_text()


def test_targets_pool_training_seeds_and_report_each():
    one = records(cells_of("membot_lstm_partial10", "t1", 10, 9, 6) + cells_of("memoryless", "t1", 10, 0, 0))
    two = records(cells_of("membot_lstm_partial10", "t1", 10, 9, 8) + cells_of("memoryless", "t1", 10, 0, 0))
    recs = pd.concat([one.assign(train_seed=1000), two.assign(train_seed=1001)], ignore_index=True)
    r = targets(recs, 0.5, ["membot_lstm_partial10"])["membot_lstm_partial10"]
    assert r["min_retention_burst"] == pytest.approx(0.7)  # 14 of 20 pooled
    row = r["tasks"]["t1"]
    assert row["train_seeds"][1000]["retention_burst"] == pytest.approx(0.6)
    assert row["retention_burst_std"] == pytest.approx(0.1)
    assert r["per_train_seed"][1001]["min_retention_burst"] == pytest.approx(0.8)
    # runs are (training seed, evaluation seed) pairs: two per cell, std over them
    from membot.evaluation.report import summarize

    s = summarize(recs).set_index(["method", "mode", "p"]).loc[("membot_lstm_partial10", "burst", 0.5)]
    assert s["seeds"] == 2 and s["success_mean"] == pytest.approx(70.0) and s["success_std"] == pytest.approx(10.0)


def test_bad_tuning_config_names_the_field():
    with pytest.raises(ValueError, match="candidates \\['zz'\\] are unknown"):
        TuneDropoutConfig(candidates=["zz"])
    with pytest.raises(ValueError, match="p=1.0 must be in"):
        TuneDropoutConfig(p=1.0)
    with pytest.raises(ValueError, match="repeats a seed"):
        TuneDropoutConfig(train_seeds=[1000, 1000])
    with pytest.raises(ValueError, match="must start with 1000"):
        TuneDropoutConfig(train_seeds=[7])


def test_policy_overrides_must_be_membot_fields():
    from membot.evaluation.sweep import EvalDropoutConfig

    with pytest.raises(ValueError, match="\\['nope'\\], which are not MembotConfig fields"):
        EvalDropoutConfig(policy_overrides={"nope": 1})
    with pytest.raises(ValueError, match="p_mask_max"):
        EvalDropoutConfig(policy_overrides={"p_mask_max": 2.0})


def test_several_training_seeds_can_score_the_candidates_on_validation(small_dataset, tmp_path):
    from membot.evaluation.tuning import task_scores

    cfg_ds, root = small_dataset
    cfg = TuneDropoutConfig(
        methods=["membot_lstm_partial10"], tasks=["reach-v3"],
        grid={"a": Candidate(6, 1e-3), "b": Candidate(8, 1e-3, {"p_mask_max": 0.7})}, validation_episodes=2,
        test_seeds=[0], test_episodes=2, train_seeds=[1000, 1001, 1002], validation_train_seeds=2, batch_size=8,
        dataset_repo_id=cfg_ds.repo_id, dataset_root=str(root), output_dir=str(tmp_path / "out"),
        work_dir=str(tmp_path / "work"), workers=1, num_envs=2, progress=False)
    out = tune_dropout(cfg)
    selection = json.loads((out / "selection.json").read_text())
    assert selection["validation_train_seeds"] == [1000, 1001]
    for name in ("a", "b"):  # every candidate trained and scored at both seeds, on validation positions
        folders = [tmp_path / "work" / name / sub for sub in ("validation", "validation_train_seed_1001")]
        pooled = pd.concat([pd.read_csv(f / "episodes.csv") for f in folders], ignore_index=True)
        assert len(pooled) == 2 * 4 * 2  # seeds x cells x episodes
        expected = task_scores(pooled, cfg.p)
        got = pd.DataFrame(selection["validation_scores"][name])
        assert got["score"].tolist() == pytest.approx(expected["score"].tolist())
        assert not (tmp_path / "work" / name / "checkpoints" / "train_seed_1002").exists() or \
            selection["chosen"]["membot_lstm_partial10"] == name  # only the chosen setting trains the third seed
    assert "4 episodes a cell, pooled over training seeds 1000, 1001" in (out / "selection.md").read_text()
    # the test split pools all three seeds; the chosen setting's first two runs are validation's, not trained again
    episodes = pd.read_csv(out / "episodes.csv")
    assert sorted(episodes["train_seed"].unique()) == [1000, 1001, 1002]
    assert selection["reused_checkpoints"] == []
    assert "scored at 1000, 1001" in json.loads((out / "summary.json").read_text())["selection"]
    with pytest.raises(ValueError, match="validation_train_seeds=4 must be between 1 and len"):
        TuneDropoutConfig(validation_train_seeds=4)


def test_candidates_that_differ_only_in_how_the_policy_acts_share_one_training(small_dataset, tmp_path):
    """The sampled twin of a candidate is not trained again: the twin's checkpoints are copies of the one run (the
    weights training it would give, byte for byte), saying how the twin acts; each acts its own way on validation."""
    from membot.evaluation.sweep_training import _pretrain_config
    from membot.training.pretrain import copy_run, pretrain

    cfg_ds, root = small_dataset
    cfg = TuneDropoutConfig(
        methods=["membot_lstm_partial10"], tasks=["reach-v3"],
        grid={"mean": Candidate(6, 1e-3), "draws": Candidate(6, 1e-3, {"action_selection": "sample"})},
        validation_episodes=2, test_seeds=[0], test_episodes=2, train_seeds=[1000], batch_size=8,
        dataset_repo_id=cfg_ds.repo_id, dataset_root=str(root), output_dir=str(tmp_path / "out"),
        work_dir=str(tmp_path / "work"), workers=1, num_envs=2, progress=False)
    out = tune_dropout(cfg)
    selection = json.loads((out / "selection.json").read_text())
    assert selection["copied_checkpoints"] == ["draws/checkpoints/membot_lstm_partial10"]
    model = "checkpoints/membot_lstm_partial10/checkpoints/last/pretrained_model"
    mean, draws = (tmp_path / "work" / name / model for name in ("mean", "draws"))
    assert (mean / "model.safetensors").read_bytes() == (draws / "model.safetensors").read_bytes()
    assert json.loads((mean / "config.json").read_text())["action_selection"] == "mean"
    assert json.loads((draws / "config.json").read_text())["action_selection"] == "sample"
    saved = json.loads((draws / "train_config.json").read_text())
    assert saved["policy"]["action_selection"] == "sample" and "/draws/" in saved["output_dir"]
    # what training the twin itself gives: the same bytes
    twin = _pretrain_config(cfg.validation_sweep("draws"), "membot_lstm_partial10", None)
    trained = pretrain(type(twin)(**{**vars(twin), "output_dir": str(tmp_path / "trained")}))
    assert (trained / "model.safetensors").read_bytes() == (draws / "model.safetensors").read_bytes()
    # the two act differently on the same validation positions and masks: draws leave the mean's path
    returns = {name: pd.read_csv(tmp_path / "work" / name / "validation" / "episodes.csv")["episode_return"]
               for name in ("mean", "draws")}
    assert not returns["mean"].equals(returns["draws"])
    # a run stands for none longer than it
    longer = type(twin)(**{**vars(twin), "steps": 12, "output_dir": str(tmp_path / "longer")})
    with pytest.raises(ValueError, match=r"reached step 6 with checkpoints at \[1, 2, 3, 4, 5, 6\], not the 12"):
        copy_run(tmp_path / "work" / "mean" / "checkpoints" / "membot_lstm_partial10", longer)
    assert not (tmp_path / "longer").exists()
    other = type(twin)(**{**vars(twin), "output_dir": str(tmp_path / "other"),
                          "policy": dataclasses.replace(twin.policy, p_mask_max=0.7)})
    with pytest.raises(ValueError, match="p_mask_max"):
        copy_run(tmp_path / "work" / "mean" / "checkpoints" / "membot_lstm_partial10", other)
    assert not (tmp_path / "other").exists() and not (tmp_path / "other.copying").exists()


def test_candidates_that_differ_only_in_steps_share_the_longest_training(small_dataset, tmp_path):
    """A candidate whose steps the longer candidate's run saves a checkpoint at is that checkpoint, not trained again:
    the bytes training it gives; one whose steps the longer run does not save at trains on its own."""
    from membot.evaluation.sweep_training import _pretrain_config
    from membot.training.pretrain import check_same_run, pretrain, saved_steps

    cfg_ds, root = small_dataset
    cfg = TuneDropoutConfig(
        methods=["membot_lstm_partial10"], tasks=["reach-v3"],
        grid={"short": Candidate(6, 1e-3), "long": Candidate(12, 1e-3), "odd": Candidate(8, 1e-3)},
        validation_episodes=1, test_seeds=[0], test_episodes=1, train_seeds=[1000], batch_size=8,
        dataset_repo_id=cfg_ds.repo_id, dataset_root=str(root), output_dir=str(tmp_path / "out"),
        work_dir=str(tmp_path / "work"), workers=1, num_envs=2, progress=False)
    out = tune_dropout(cfg)
    selection = json.loads((out / "selection.json").read_text())
    assert selection["copied_checkpoints"] == ["short/checkpoints/membot_lstm_partial10"]  # long saves 3, 6, 9, 12
    run = {name: tmp_path / "work" / name / "checkpoints" / "membot_lstm_partial10" for name in cfg.grid}
    assert saved_steps(run["long"]) == [3, 6, 9, 12] and saved_steps(run["short"]) == [3, 6]
    assert saved_steps(run["odd"]) == [2, 4, 6, 8]  # its own training (8 // 4 = 2)
    model = Path("checkpoints/last/pretrained_model")
    short = _pretrain_config(cfg.validation_sweep("short"), "membot_lstm_partial10", None)
    saved = json.loads((run["short"] / model / "train_config.json").read_text())
    assert (saved["steps"], saved["save_freq"], saved["log_freq"]) == (6, short.save_freq, short.log_freq)
    assert "/short/" in saved["output_dir"]
    check_same_run(short)  # the copy reads as the short candidate's own finished run
    trained = pretrain(type(short)(**{**vars(short), "output_dir": str(tmp_path / "trained")}))
    assert (trained / "model.safetensors").read_bytes() == (run["short"] / model / "model.safetensors").read_bytes()
    assert ((run["long"] / model / "model.safetensors").read_bytes()
            != (run["short"] / model / "model.safetensors").read_bytes())


def test_targets_name_each_tasks_success_target():
    """Square's success target is 80, every other task's 95: targets.md says which one its minimum is held to."""
    from membot.evaluation.tuning import targets_markdown

    square = records(cells_of("membot_lstm_partial10", "NutAssemblySquare", 9, 8, 7))
    md = targets_markdown(targets(square, 0.5, ["membot_lstm_partial10"]), 0.5, 10)
    assert "min success p=1.0 (target 80)" in md
    both = pd.concat([square, records(cells_of("membot_lstm_partial10", "Lift", 10, 10, 10))])
    md = targets_markdown(targets(both, 0.5, ["membot_lstm_partial10"]), 0.5, 10)
    assert "min success p=1.0 (targets Lift 95, NutAssemblySquare 80)" in md


def test_the_committed_targets_are_what_the_current_rules_give_their_episodes(tmp_path):
    """make render-targets re-renders a tuned folder from its own episodes: the committed TCP run's files come out
    unchanged, so they state the current rules (the retention intervals among them)."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    committed = root / "results" / "eval_dropout" / "tuned_tcp"
    shutil.copytree(committed, tmp_path / "tuned_tcp")
    proc = subprocess.run([sys.executable, str(root / "scripts" / "render_targets.py"), "--root", str(tmp_path)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    for name in ("targets.md", "selection.json"):
        assert (tmp_path / "tuned_tcp" / name).read_text() == (committed / name).read_text(), name
    assert "0.697 [0.642-0.749]" in (committed / "targets.md").read_text()
