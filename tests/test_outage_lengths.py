"""scripts/outage_lengths.py rebuilds each evaluation episode's burst mask from its (seed, episode) exactly as the
sweep's wrapper draws it, and bins a run's burst episodes by the longest outage that mask holds."""

import importlib.util
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest

from membot.dropout import INFO_KEY, DropoutConfig, ObservationDropout
from membot.evaluation.rollout import eval_options
from membot.protocols import get_protocol

spec = importlib.util.spec_from_file_location("outage_lengths",
                                              Path(__file__).parents[1] / "scripts" / "outage_lengths.py")
outage_lengths = importlib.util.module_from_spec(spec)
spec.loader.exec_module(outage_lengths)
BURST = DropoutConfig(mode="burst", p=0.5, mean_outage=5.0)


class Counter(gym.Env):
    """A one-number env that publishes the episode index its reset was given, as the robosuite env does."""

    observation_space = gym.spaces.Box(-1.0, 1.0, shape=(1,))
    action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,))

    def reset(self, *, seed=None, options=None):
        return np.ones(1, dtype=np.float32), {"episode_index": (options or {}).get("episode_index", 0)}

    def step(self, action):
        return np.ones(1, dtype=np.float32), 0.0, False, False, {}


def test_longest_outage_counts_the_longest_run_of_missing_frames():
    assert outage_lengths.longest_outage(np.array([1, 0, 0, 1, 0, 0, 0, 1], dtype=bool)) == 3
    assert outage_lengths.longest_outage(np.ones(5, dtype=bool)) == 0
    assert outage_lengths.longest_outage(np.zeros(4, dtype=bool)) == 4


@pytest.mark.parametrize(("seed", "episode", "split"), [(0, 0, "test"), (0, 17, "test"), (1, 3, "validation")])
def test_the_rebuilt_mask_is_the_one_an_evaluation_episode_drew(seed, episode, split):
    protocol = get_protocol("standard")
    env = ObservationDropout(Counter(), BURST)
    options = {**eval_options(protocol, seed, BURST, robosuite=True, split=split), "episode_index": episode}
    _, info = env.reset(options=options)
    drawn = [info[INFO_KEY]] + [env.step(np.zeros(1))[4][INFO_KEY] for _ in range(199)]
    assert np.array_equal(outage_lengths.episode_mask(BURST, protocol, split, seed, episode, 200), drawn)


def test_a_runs_burst_episodes_are_binned_by_their_masks_longest_outage(tmp_path):
    protocol = get_protocol("standard")
    horizon, rows = 120, []
    for e in range(40):
        longest = outage_lengths.longest_outage(outage_lengths.episode_mask(BURST, protocol, "test", 0, e, horizon))
        # a made-up policy that fails whenever its mask holds an outage of over 10 frames, and stops early on success
        rows.append({"method": "membot_lstm_partial10", "mode": "burst", "p": 0.5, "seed": 0, "episode": e,
                     "success": longest <= 10, "length": 50 if longest <= 10 else horizon})
    rows.append({**rows[0], "mode": "iid"})  # other cells are left out
    run = tmp_path / "eval_dropout" / "fake"
    run.mkdir(parents=True)
    pd.DataFrame(rows).to_csv(run / "episodes.csv", index=False)
    (run / "summary.json").write_text(json.dumps({"scale": {"protocol": "standard", "split": "test",
                                                            "burst_mean_outage": 5.0}}))
    bins, seen = outage_lengths.run_bins("fake", tmp_path, BURST, [10, 20])
    assert seen == horizon
    assert bins["episodes"].sum() == 40
    by_bin = bins.set_index("longest_outage")
    assert by_bin.loc["1-10", "success"] == 100
    assert by_bin.drop(index="1-10")["successes"].sum() == 0 and by_bin.drop(index="1-10")["episodes"].sum() > 0


def test_a_missing_run_and_another_burst_length_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing_here"):
        outage_lengths.run_bins("nothing_here", tmp_path, BURST, [10])
    run = tmp_path / "eval_dropout" / "other_l"
    run.mkdir(parents=True)
    pd.DataFrame([{"method": "m", "mode": "burst", "p": 0.5, "seed": 0, "episode": 0, "success": True,
                   "length": 10}]).to_csv(run / "episodes.csv", index=False)
    (run / "summary.json").write_text(json.dumps({"scale": {"protocol": "standard", "split": "test",
                                                            "burst_mean_outage": 3.0}}))
    with pytest.raises(ValueError, match="other_l.*L = 3"):
        outage_lengths.run_bins("other_l", tmp_path, BURST, [10])


def test_the_process_alone_needs_a_horizon_and_starts_at_the_stationary_p(tmp_path):
    with pytest.raises(ValueError, match="one is needed"):
        outage_lengths.main(["--output", str(tmp_path / "none")])
    outage_lengths.main(["--horizon", "1", "--p", "0.5", "--windows", "0", "--process_episodes", "4000",
                         "--output", str(tmp_path / "one")])
    out = json.loads((tmp_path / "one" / "outages.json").read_text())
    # one frame: missing with probability 1 - p, from the chain's stationary start
    assert out["process"]["outlasts"]["0"] == pytest.approx(0.5, abs=0.03)
    assert out["bins"] == [] and "mask seed 9000" in (tmp_path / "one" / "outages.md").read_text()
