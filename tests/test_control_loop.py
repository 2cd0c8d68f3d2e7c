"""docs/guide.md's control loop, run as written: an all-zero state is an outage, the same as saying so with
observation.available, and reset() starts each episode from a fresh belief (without it the belief carries over)."""

import re
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.utils.constants import OBS_STATE
from lerobot_policy_membot import OBS_AVAILABLE, MembotConfig

from membot.checkpoints import load_pretrained
from membot.training.pretrain import PretrainConfig, pretrain

GUIDE = Path(__file__).resolve().parent.parent / "docs" / "guide.md"
DROPPED = {3, 4, 5, 9}


@pytest.fixture(scope="module")
def checkpoint(small_dataset, tmp_path_factory):
    cfg, root = small_dataset
    return pretrain(PretrainConfig(repo_id=cfg.repo_id, root=str(root), output_dir=str(tmp_path_factory.mktemp("loop")),
                                   policy=MembotConfig(observer="lstm", history="full", encoder_dims=[32, 32],
                                                       observer_dim=32, belief_dim=32, head_dims=[32],
                                                       decoder_dims=[32]),
                                   steps=20, batch_size=8, save_freq=20, progress=False))


def guide_loop() -> str:
    text = GUIDE.read_text()
    section = text[text.index("### Acting in your own control loop"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def run_guide_loop(checkpoint: Path, states: np.ndarray, dropped: set[int]) -> np.ndarray:
    """The guide's block as written, but for its checkpoint and task (the test dataset's) and a robot of arrays."""
    code = guide_loop().replace('"outputs/window_open/checkpoints/last/pretrained_model"', repr(str(checkpoint)))
    code = code.replace('"window-open-v3"', '"reach-v3"')
    sent = []
    here = {"steps": len(states), "send": sent.append}
    here["get_state"] = lambda: states[len(sent)].copy()
    here["frame_arrived"] = lambda: len(sent) not in dropped
    exec(compile(code, str(GUIDE), "exec"), here)
    assert len(sent) == len(states)
    return np.stack(sent)


def test_the_guides_loop_sees_zeros_as_outages_like_the_availability_bit(checkpoint):
    states = np.random.default_rng(0).normal(size=(12, 39)).astype(np.float32)
    with_outages = run_guide_loop(checkpoint, states, DROPPED)
    assert with_outages.shape == (12, 4) and np.abs(with_outages).max() <= 1.0
    every_frame = run_guide_loop(checkpoint, states, set())
    np.testing.assert_array_equal(every_frame[:3], with_outages[:3])  # before the first outage nothing differs
    assert all(not np.allclose(every_frame[t], with_outages[t]) for t in DROPPED)  # the outage reached the belief

    # the other way the guide names: the true state kept, the bit saying it is missing; two episodes on one policy
    policy, pre, post = load_pretrained(checkpoint)

    def episode(reset: bool) -> np.ndarray:
        if reset:
            policy.reset()
        flagged = []
        for t, state in enumerate(states):
            batch = pre({OBS_STATE: torch.as_tensor(state[None]),
                         OBS_AVAILABLE: torch.tensor([float(t not in DROPPED)]), "task": ["reach-v3"]})
            flagged.append(post(policy.select_action(batch)).numpy()[0])
        return np.stack(flagged)

    np.testing.assert_array_equal(episode(reset=True), with_outages)
    np.testing.assert_array_equal(episode(reset=True), with_outages)  # reset(): the next episode starts afresh
    assert not np.allclose(episode(reset=False), with_outages)  # without it the belief carries over
