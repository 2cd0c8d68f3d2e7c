"""Per-sensor outages: each camera of a pixel env drops on its own mask while proprioception stays, and a policy with
``sensor_masks`` trains and acts on one availability bit per sensor."""

import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION, OBS_STATE
from lerobot_policy_membot import MembotConfig, MembotPolicy

from membot.dropout import GROUPS_INFO_KEY, INFO_KEY, DropoutConfig, episode_rng, sample_mask
from membot.envs.metaworld import STATE_DIMS, MetaWorldEnvConfig, make_metaworld_env

SIZE = 16
CAMS = ["corner", "corner2"]


def camera_episode(group: str, episode: int, steps: int, action_seed: int, p: float = 0.5) -> list[dict]:
    env = make_metaworld_env(MetaWorldEnvConfig(task="plate-slide-v3", cameras=CAMS, image_size=SIZE, state="proprio",
                                                dropout_group=group, dropout=DropoutConfig(p=p), mask_seed=7))
    obs, info = env.reset(options={"episode_index": episode})
    rng = np.random.default_rng(action_seed)
    out = [{"obs": obs, **info}]
    for _ in range(steps - 1):
        obs, *_, info = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        out.append({"obs": obs, **info})
    env.close()
    return out


def test_each_camera_drops_on_its_own_mask_and_the_state_stays():
    steps = []
    for episode in range(3):
        run = camera_episode("cameras", episode, 40, action_seed=0)
        # the masks are a function of (seed, episode): other actions meet the same outages
        again = camera_episode("cameras", episode, 40, action_seed=1)
        assert [s[GROUPS_INFO_KEY] for s in run] == [s[GROUPS_INFO_KEY] for s in again]
        # the first camera drops exactly when the whole frame would (the frame mask of this seed and episode)
        frame = sample_mask(DropoutConfig(p=0.5), 40, episode_rng(7, episode))
        np.testing.assert_array_equal([s[GROUPS_INFO_KEY]["corner"] for s in run], frame)
        steps += run
    bits = {c: np.array([s[GROUPS_INFO_KEY][c] for s in steps]) for c in CAMS}
    for c in CAMS:
        assert 0.35 < bits[c].mean() < 0.65  # p = 0.5 each
        for s, seen in zip(steps, bits[c], strict=True):
            assert (s["obs"]["pixels"][c].any()) == seen  # a dropped camera is black, a seen one is not
    assert not np.array_equal(bits["corner"], bits["corner2"])  # independent masks
    assert all(s[GROUPS_INFO_KEY]["state"] and s["obs"]["agent_pos"].any() for s in steps)  # proprioception stays
    assert all(s[INFO_KEY] == (s[GROUPS_INFO_KEY]["corner"] and s[GROUPS_INFO_KEY]["corner2"]) for s in steps)
    assert steps[0]["obs"]["agent_pos"].shape == (len(STATE_DIMS["proprio"]),)


def test_whole_frame_outages_hide_every_sensor_together():
    run = camera_episode("all", 0, 30, action_seed=0)
    for s in run:
        groups = s[GROUPS_INFO_KEY]
        assert len(set(groups.values())) == 1 and groups["state"] == s[INFO_KEY]
        assert s["obs"]["agent_pos"].any() == s[INFO_KEY]
        assert all(s["obs"]["pixels"][c].any() == s[INFO_KEY] for c in CAMS)
    assert 0 < np.mean([s[INFO_KEY] for s in run]) < 1


def test_a_pixel_setting_without_cameras_is_a_clear_error():
    with pytest.raises(ValueError, match="need cameras"):
        MetaWorldEnvConfig(task="reach-v3", dropout_group="cameras")
    with pytest.raises(ValueError, match=r"has no camera\(s\) \['nope'\]"):
        make_metaworld_env(MetaWorldEnvConfig(task="reach-v3", cameras=["nope"], image_size=SIZE))


def camera_policy(**kwargs) -> MembotPolicy:
    cam = "observation.images.corner"
    config = MembotConfig(
        input_features={OBS_STATE: PolicyFeature(FeatureType.STATE, (8,)),
                        cam: PolicyFeature(FeatureType.VISUAL, (3, SIZE, SIZE))},
        output_features={ACTION: PolicyFeature(FeatureType.ACTION, (4,))}, device="cpu",
        image_channels=[4], image_embedding_dim=8, history="partial", history_steps=4, **kwargs)
    return MembotPolicy(config)


def test_training_draws_a_mask_per_sensor_and_shares_one_in_half_the_windows():
    torch.manual_seed(0)
    policy = camera_policy(sensor_masks=True, mask_mode="iid")
    assert policy.sensors == ["state", "observation.images.corner"]
    masks = policy.sample_availability(4000, 20, torch.device("cpu"))
    assert masks.shape == (4000, 20, 2)
    missing = 1 - masks.float()
    # each sensor's masked fraction: E[U(0, 0.5)] = 0.25
    for k in range(2):
        assert abs(missing[..., k].mean().item() - 0.25) < 0.01
    shared = (masks[..., 0] == masks[..., 1]).all(1).float().mean().item()
    assert 0.47 < shared < 0.6  # the half drawn together, and the few independent windows that agree by chance
    single = camera_policy(mask_mode="iid").sample_availability(8, 5, torch.device("cpu"))
    assert single.shape == (8, 5)  # without sensor_masks: one bit per frame, as before


def test_sensor_masks_need_a_camera_and_a_bit_per_sensor():
    config = MembotConfig(input_features={OBS_STATE: PolicyFeature(FeatureType.STATE, (8,))},
                          output_features={ACTION: PolicyFeature(FeatureType.ACTION, (4,))}, device="cpu",
                          sensor_masks=True)
    with pytest.raises(ValueError, match="sensor_masks=true gives each camera its own mask"):
        MembotPolicy(config)
    with pytest.raises(ValueError, match="do not combine"):
        MembotConfig(sensor_masks=True, mask_dims=[0])
    policy = camera_policy(sensor_masks=True)
    with pytest.raises(ValueError, match=r"one per sensor \['state', 'observation.images.corner'\]"):
        policy.sensor_bits(torch.ones(2, 3, 3), (2, 3))
