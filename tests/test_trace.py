"""membot trace: every step of a sweep's own episodes (same positions, masks and draws), the true state beside what
the policy saw, bad input."""

import dataclasses
from pathlib import Path

import pandas as pd
import pytest

from membot.evaluation.sweep import EvalDropoutConfig, run_eval_dropout
from membot.evaluation.trace import TraceConfig, trace


def as_trace(cfg: EvalDropoutConfig, out: Path, **kw) -> TraceConfig:
    fields = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(EvalDropoutConfig)}
    return TraceConfig(**{**fields, "trace_output": str(out), **kw})


def test_a_trace_replays_the_sweeps_episodes_step_by_step(tmp_path):
    cfg = EvalDropoutConfig(preset="small", methods=["expert"], tasks=["push-v3"], obs_probs=[0.5, 1.0],
                            modes=["iid"], seeds=[0], episodes=4, workers=1, num_envs=2,
                            output_dir=str(tmp_path / "sweep"), work_dir=str(tmp_path / "work"), progress=False)
    episodes = pd.read_csv(run_eval_dropout(cfg) / "episodes.csv")
    steps = pd.read_csv(trace(as_trace(cfg, tmp_path / "trace.csv")))
    per_episode = steps.groupby(["p", "episode"]).agg(success=("success", "max"), length=("step", "size"),
                                                      episode_return=("reward", "sum")).reset_index()
    expected = episodes.sort_values(["p", "episode"])[["p", "episode", "success", "length", "episode_return"]]
    pd.testing.assert_frame_equal(per_episode[expected.columns].reset_index(drop=True),
                                  expected.reset_index(drop=True), check_dtype=False)
    assert (steps.groupby(["p", "episode"])["step"].apply(lambda s: list(s) == list(range(len(s))))).all()
    assert [c for c in steps.columns if c.startswith("state_")] == [f"state_{j}" for j in range(39)]
    assert [c for c in steps.columns if c.startswith("action_")] == [f"action_{j}" for j in range(4)]
    assert steps.loc[steps.p == 1.0, "available"].all()
    hidden = steps[(steps.p == 0.5) & ~steps.available]
    assert 0.3 < len(hidden) / (steps.p == 0.5).sum() < 0.7
    # the state columns hold what the sensors gave, also where the policy saw a zeroed frame
    assert (hidden[[f"state_{j}" for j in range(3)]].abs().sum(axis=1) > 0).all()


def test_a_sampling_policys_trace_has_the_sweeps_draws(small_dataset, tmp_path):
    cfg_ds, root = small_dataset
    cfg = EvalDropoutConfig(
        preset="small", methods=["memoryless"], tasks=["reach-v3"], obs_probs=[1.0], modes=["iid"], seeds=[0],
        episodes=3, train_steps=20, batch_size=16, dataset_repo_id=cfg_ds.repo_id, dataset_root=str(root),
        policy_overrides={"action_selection": "sample"}, workers=1, num_envs=2, output_dir=str(tmp_path / "sweep"),
        work_dir=str(tmp_path / "work"), progress=False)
    episodes = pd.read_csv(run_eval_dropout(cfg) / "episodes.csv")
    steps = pd.read_csv(trace(as_trace(cfg, tmp_path / "trace.csv", trace_episodes=[1])))
    assert set(steps.episode) == {1}
    assert steps.reward.sum() == pytest.approx(episodes.set_index("episode").loc[1, "episode_return"])
    assert set(steps[["method", "task", "mode", "p", "seed"]].itertuples(index=False)) == {
        ("memoryless", "reach-v3", "iid", 1.0, 0)}


def test_bad_trace_input_names_what_is_missing_and_writes_nothing(small_dataset, tmp_path):
    cfg_ds, root = small_dataset
    out = tmp_path / "trace.csv"
    cfg = TraceConfig(preset="small", methods=["memoryless"], tasks=["reach-v3"], obs_probs=[1.0], modes=["iid"],
                      seeds=[0], episodes=2, dataset_repo_id=cfg_ds.repo_id, dataset_root=str(root), workers=1,
                      work_dir=str(tmp_path / "empty"), trace_output=str(out), progress=False)
    with pytest.raises(FileNotFoundError, match="trains none; missing: memoryless on reach-v3"):
        trace(cfg)
    assert not out.exists()
    with pytest.raises(ValueError, match=r"trace_episodes \[2\] are outside the cells' episodes 0..1"):
        dataclasses.replace(cfg, trace_episodes=[0, 2])
