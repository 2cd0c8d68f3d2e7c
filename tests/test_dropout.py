import numpy as np
import pytest
import torch
from lerobot_policy_membot.masks import min_mean_outage, sample_mask_torch

from membot.dropout import (
    DropoutConfig,
    MaskStream,
    burst_transition_probs,
    episode_rng,
    sample_mask,
)


def outage_lengths(mask: np.ndarray) -> np.ndarray:
    """Lengths of the runs of zeros in a 1-D bool mask."""
    m = np.concatenate([[True], mask.astype(bool), [True]])
    edges = np.flatnonzero(np.diff(m.astype(int)))
    return edges[1::2] - edges[0::2]


@pytest.mark.parametrize("p", [0.5, 0.7, 0.95])
def test_iid_availability_matches_p(p):
    mask = sample_mask(DropoutConfig("iid", p), 400_000, np.random.default_rng(0))
    # 5 standard errors of a Bernoulli mean over 400k draws is under 0.004
    assert abs(mask.mean() - p) < 0.004
    # iid outages are geometric with mean 1 / p
    assert abs(outage_lengths(mask).mean() - 1 / p) < 0.03


@pytest.mark.parametrize("p,L", [(0.5, 5.0), (0.8, 3.0), (0.6, 10.0)])
def test_burst_availability_and_mean_outage(p, L):
    mask = sample_mask(DropoutConfig("burst", p, L), 400_000, np.random.default_rng(1))
    assert abs(mask.mean() - p) < 0.01
    runs = outage_lengths(mask)
    assert abs(runs.mean() - L) / L < 0.05
    # outages really are bursts: far longer than iid ones at the same p
    assert runs.mean() > 1.4 / p


def test_burst_transition_probs_give_stationary_p():
    drop, recover = burst_transition_probs(0.7, 4.0)
    assert recover == pytest.approx(0.25)
    assert recover / (drop + recover) == pytest.approx(0.7)


def test_bad_dropout_settings_name_the_field():
    with pytest.raises(ValueError, match="p=1.5"):
        DropoutConfig("iid", 1.5)
    with pytest.raises(ValueError, match="mode 'gaussian'"):
        DropoutConfig("gaussian", 0.5)
    with pytest.raises(ValueError, match="mean_outage"):
        DropoutConfig("burst", 0.2, 1.0)  # needs L >= (1 - p) / p = 4
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        sample_mask_torch("iid", torch.tensor([0.5, -0.1]), (2, 4))


@pytest.mark.parametrize("mode", ["iid", "burst"])
def test_masks_are_a_function_of_seed_and_episode(mode):
    cfg = DropoutConfig(mode, 0.6, 3.0)
    a = sample_mask(cfg, 200, episode_rng(7, 3))
    b = sample_mask(cfg, 200, episode_rng(7, 3))
    c = sample_mask(cfg, 200, episode_rng(7, 4))
    d = sample_mask(cfg, 200, episode_rng(8, 3))
    np.testing.assert_array_equal(a, b)
    assert (a != c).any() and (a != d).any()
    stream = MaskStream(cfg, episode_rng(7, 3))
    np.testing.assert_array_equal(a, [stream.next() for _ in range(200)])


def test_p_one_never_drops_and_p_zero_always_drops():
    for mode in ("iid", "burst"):
        assert sample_mask(DropoutConfig(mode, 1.0), 1000, np.random.default_rng(0)).all()
        assert not sample_mask_torch(mode, 0.0, (4, 50)).any()
        assert sample_mask_torch(mode, 1.0, (4, 50)).all()


@pytest.mark.parametrize("mode", ["iid", "burst"])
def test_torch_masks_per_row_p_and_determinism(mode):
    p = torch.tensor([0.5, 0.9])
    gen = torch.Generator().manual_seed(0)
    mask = sample_mask_torch(mode, p.repeat_interleave(2000), (4000, 150), generator=gen, mean_outage=4.0)
    rates = mask.float().mean(dim=1).reshape(2, 2000).mean(dim=1)
    torch.testing.assert_close(rates, p, atol=0.01, rtol=0)
    again = sample_mask_torch(mode, p.repeat_interleave(2000), (4000, 150),
                              generator=torch.Generator().manual_seed(0), mean_outage=4.0)
    assert torch.equal(mask, again)


def test_torch_burst_mean_outage():
    mask = sample_mask_torch("burst", 0.5, (1, 300_000), generator=torch.Generator().manual_seed(2), mean_outage=6.0)
    runs = outage_lengths(mask[0].numpy())
    assert abs(runs.mean() - 6.0) / 6.0 < 0.05


@pytest.mark.parametrize("p", [0.2, 0.5, 0.9])
def test_one_feasibility_rule_for_numpy_and_torch_masks(p):
    """The shortest feasible mean outage is (1 - p) / p for the env masks and the training masks alike."""
    shortest = min_mean_outage(p)
    drop, _ = burst_transition_probs(p, max(1.0, shortest))
    assert drop <= 1.0 and (shortest < 1.0 or drop == pytest.approx(1.0))
    if shortest > 1.0:
        with pytest.raises(ValueError, match="mean_outage >="):
            burst_transition_probs(p, shortest * 0.9)
        with pytest.raises(ValueError, match="mean_outage >="):
            sample_mask_torch("burst", p, (2, 10), mean_outage=shortest * 0.9)
        with pytest.raises(ValueError, match="mean_outage >="):
            DropoutConfig("burst", p, shortest * 0.9)
