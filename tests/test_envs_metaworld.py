import gymnasium as gym
import numpy as np
import pytest

from membot.dropout import INFO_KEY, DropoutConfig, ObservationDropout, episode_rng, sample_mask
from membot.envs.metaworld import (
    TASK_NAMES,
    MetaWorldEnvConfig,
    control_fps,
    make_metaworld_env,
    make_metaworld_vec_env,
    mt1_position_sets,
)
from membot.experts.metaworld import MetaWorldExpert


def rollout(env, steps, policy=None, episode_index=None):
    options = {"episode_index": episode_index} if episode_index is not None else None
    obs, info = env.reset(options=options)
    observations, masks = [obs], [info.get(INFO_KEY, True)]
    for _ in range(steps):
        action = policy(obs) if policy else env.action_space.sample()
        obs, _, terminated, truncated, info = env.step(action)
        observations.append(obs)
        masks.append(info.get(INFO_KEY, True))
        if terminated or truncated:
            break
    return observations, np.array(masks), info


def test_all_fifty_mt1_tasks_are_known_and_bad_names_list_them():
    assert len(TASK_NAMES) == 50 and "plate-slide-v3" in TASK_NAMES
    with pytest.raises(ValueError, match="Valid MT1 task names \\(50\\): assembly-v3"):
        MetaWorldEnvConfig(task="reach-v2")


def test_fps_comes_from_the_control_period():
    assert control_fps("push-v3") == 80  # 0.0025 s timestep x frame_skip 5


def test_env_spaces_time_limit_and_terminate_on_success():
    env = make_metaworld_env(MetaWorldEnvConfig("reach-v3", max_steps=12, terminate_on_success=False))
    assert env.observation_space.shape == (39,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (4,)
    obs, _, info = rollout(env, 100)
    assert len(obs) == 13 and obs[0].dtype == np.float32  # truncated at the 12-step limit
    expert = MetaWorldExpert("reach-v3")
    env = make_metaworld_env(MetaWorldEnvConfig("reach-v3", max_steps=150, terminate_on_success=True))
    obs, _, info = rollout(env, 150, policy=expert.act)
    assert info["success"] == 1.0 and len(obs) < 151  # ended at the first success


def test_position_schedule_pins_episodes_to_mt1_sets():
    env = make_metaworld_env(MetaWorldEnvConfig("push-v3", position_seed=1000))
    goals = []
    for k in range(3):
        obs, info = env.reset()
        assert info["episode_index"] == k and info["position_index"] == k
        goals.append(obs[-3:].copy())
    # explicit episode index: same episode -> same goal, and the schedule differs across MT1 seeds
    obs, _ = env.reset(options={"episode_index": 1})
    np.testing.assert_array_equal(obs[-3:], goals[1])
    other = make_metaworld_env(MetaWorldEnvConfig("push-v3", position_seed=0))
    assert not np.allclose(other.reset(options={"episode_index": 1})[0][-3:], goals[1])
    assert len(mt1_position_sets("push-v3", 1000)) == 50


def test_dropout_wrapper_zeroes_everything_and_reports_mask():
    drop = DropoutConfig("iid", 0.5)
    clean = make_metaworld_env(MetaWorldEnvConfig("reach-v3", max_steps=60, terminate_on_success=False))
    dropped = make_metaworld_env(MetaWorldEnvConfig("reach-v3", max_steps=60, terminate_on_success=False,
                                                    dropout=drop, mask_seed=3))
    expert = MetaWorldExpert("reach-v3")
    # drive both with the clean env's expert actions so the simulator states match step for step
    obs_c, _ = clean.reset(options={"episode_index": 4})
    obs_d, info = dropped.reset(options={"episode_index": 4})
    masks = [info[INFO_KEY]]
    pairs = [(obs_c, obs_d)]
    for _ in range(60):
        a = expert.act(obs_c)
        obs_c, _, te, tr, _ = clean.step(a)
        obs_d, _, _, _, info = dropped.step(a)
        masks.append(info[INFO_KEY])
        pairs.append((obs_c, obs_d))
        if te or tr:
            break
    masks = np.array(masks)
    np.testing.assert_array_equal(masks, sample_mask(drop, len(masks), episode_rng(3, 4)))
    assert 0 < masks.sum() < len(masks)
    for m, (c, d) in zip(masks, pairs, strict=True):
        if m:
            np.testing.assert_array_equal(c, d)
        else:
            assert not d.any()  # the whole 39-dim vector, goal and previous frame included


def test_masks_do_not_depend_on_the_policy():
    cfg = MetaWorldEnvConfig("reach-v3", max_steps=80, terminate_on_success=False,
                             dropout=DropoutConfig("burst", 0.6, 4.0), mask_seed=11)
    expert = MetaWorldExpert("reach-v3")
    _, m_expert, _ = rollout(make_metaworld_env(cfg), 80, policy=expert.act, episode_index=2)
    _, m_random, _ = rollout(make_metaworld_env(cfg), 80, episode_index=2)
    np.testing.assert_array_equal(m_expert, m_random)


def test_expose_mask_adds_an_observation_entry():
    env = make_metaworld_env(MetaWorldEnvConfig("reach-v3", dropout=DropoutConfig("iid", 0.5), expose_mask=True))
    assert isinstance(env.observation_space, gym.spaces.Dict)
    obs, info = env.reset()
    assert set(obs) == {"state", "available"} and obs["available"][0] == float(info[INFO_KEY])
    # an outage's all-zero observation lies inside the (widened) space; MetaWorld's own goal bounds do
    # not always contain its goals, so live observations are not checked against the space here
    assert env.observation_space["state"].contains(np.zeros(39, np.float32))
    assert env.observation_space["available"].contains(obs["available"])


def test_wrapper_counts_its_own_episodes_on_foreign_envs():
    env = ObservationDropout(gym.make("Pendulum-v1"), DropoutConfig("iid", 0.5), seed=5)
    masks = []
    for _ in range(2):
        _, info = env.reset(seed=0)
        m = [info[INFO_KEY]] + [env.step(env.action_space.sample())[4][INFO_KEY] for _ in range(30)]
        masks.append(m)
    np.testing.assert_array_equal(masks[0], sample_mask(DropoutConfig("iid", 0.5), 31, episode_rng(5, 0)))
    np.testing.assert_array_equal(masks[1], sample_mask(DropoutConfig("iid", 0.5), 31, episode_rng(5, 1)))


@pytest.mark.parametrize("asynchronous", [False, True])
def test_vector_env_runs_each_episode_once_with_its_own_mask(asynchronous):
    drop = DropoutConfig("iid", 0.5)
    cfg = MetaWorldEnvConfig("reach-v3", position_seed=1001, max_steps=20, terminate_on_success=False,
                             dropout=drop, mask_seed=9)
    venv = make_metaworld_vec_env(cfg, num_envs=3, asynchronous=asynchronous)
    obs, info = venv.reset()
    assert obs.shape == (3, 39) and obs.dtype == np.float32
    np.testing.assert_array_equal(info["episode_index"], [0, 1, 2])
    masks = [[m] for m in info[INFO_KEY]]
    for _ in range(20):
        obs, _, _, _, info = venv.step(venv.action_space.sample())
        for i in range(3):
            masks[i].append(info[INFO_KEY][i])
    venv.close()
    for i in range(3):
        np.testing.assert_array_equal(masks[i], sample_mask(drop, 21, episode_rng(9, i)))
    # sub-env i runs the same position set as a single env's episode i
    clean = MetaWorldEnvConfig("reach-v3", position_seed=1001, max_steps=20)
    vec_obs, _ = make_metaworld_vec_env(clean, num_envs=3).reset()
    for i in range(3):
        single_obs, _ = make_metaworld_env(clean).reset(options={"episode_index": i})
        np.testing.assert_array_equal(vec_obs[i], single_obs)
    assert not np.array_equal(vec_obs[0][-3:], vec_obs[1][-3:])


def test_reset_options_set_positions_and_dropout_for_that_episode_only():
    built = MetaWorldEnvConfig("reach-v3", position_seed=0, max_steps=20, dropout=DropoutConfig("iid", 1.0),
                               mask_seed=7)
    env = make_metaworld_env(built)
    other = make_metaworld_env(MetaWorldEnvConfig("reach-v3", position_seed=1000, max_steps=20,
                                                  dropout=DropoutConfig("iid", 0.5), mask_seed=1000))
    options = {"position_seed": 1000, "dropout": DropoutConfig("iid", 0.5), "mask_seed": 1000}
    for k in (0, 3):  # the options give exactly the episode of an env built with those settings
        obs, info = env.reset(options={**options, "episode_index": k})
        want, want_info = other.reset(options={"episode_index": k})
        np.testing.assert_array_equal(obs, want)
        masks = [info[INFO_KEY]] + [env.step(np.zeros(4))[4][INFO_KEY] for _ in range(15)]
        want_masks = [want_info[INFO_KEY]] + [other.step(np.zeros(4))[4][INFO_KEY] for _ in range(15)]
        assert masks == want_masks and not all(masks)
    # without options the next episode is the built env's again: its positions, every frame seen
    obs, info = env.reset(options={"episode_index": 0})
    np.testing.assert_array_equal(obs, make_metaworld_env(built).reset(options={"episode_index": 0})[0])
    assert not np.array_equal(obs, other.reset(options={"episode_index": 0})[0])  # the goals differ
    assert info[INFO_KEY] and all(env.step(np.zeros(4))[4][INFO_KEY] for _ in range(15))
