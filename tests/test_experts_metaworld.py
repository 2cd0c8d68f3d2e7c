"""What the reach experts steer onto the goal: the hand as shipped, or the TCP that reach's success measures."""

import json

import numpy as np
import pytest

from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld
from membot.data.writing import MEMBOT_META
from membot.dropout import DropoutConfig
from membot.envs.metaworld import MetaWorldEnvConfig, make_metaworld_env
from membot.evaluation.sweep import EvalDropoutConfig, ensure_dataset
from membot.experts.metaworld import HAND_ABOVE_TCP, TCP_GOAL_TASKS, MetaWorldExpert, success_margins


def converged_margins(task: str, aim: str, episodes: int = 10) -> list[float]:
    return [margin for _, margin in success_margins(task, aim, episodes)]


def test_the_hand_sits_above_the_tcp_by_the_offset_the_tcp_aim_uses():
    env = make_metaworld_env(MetaWorldEnvConfig(task="reach-v3", max_steps=50))
    obs, _ = env.reset(options={"position_seed": 0, "episode_index": 3, "dropout": DropoutConfig("iid", 1.0),
                                "mask_seed": 0})
    rng = np.random.default_rng(0)
    for _ in range(30):
        assert np.abs(obs[:3] - env.unwrapped.tcp_center - HAND_ABOVE_TCP).max() < 0.004
        obs, *_ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))


@pytest.mark.parametrize("task", TCP_GOAL_TASKS)
def test_stock_reach_experts_finish_on_the_edge_of_success_and_tcp_aimed_ones_well_inside(task):
    hand, tcp = converged_margins(task, "hand"), converged_margins(task, "tcp")
    assert min(hand) > 0 and np.mean(hand) < 0.01  # inside, by millimetres
    assert min(tcp) > 0.02  # inside by more than 2 cm in every episode


def test_tcp_aim_changes_only_reach_tasks_and_leaves_a_dropped_frame_alone():
    rng = np.random.default_rng(1)
    obs = rng.uniform(-0.3, 0.9, (5, 39))
    for task in ("push-v3", "drawer-close-v3"):
        np.testing.assert_array_equal(MetaWorldExpert(task, "tcp").act(obs), MetaWorldExpert(task, "hand").act(obs))
    zero = np.zeros((1, 39))
    np.testing.assert_array_equal(MetaWorldExpert("reach-v3", "tcp").act(zero),
                                  MetaWorldExpert("reach-v3", "hand").act(zero))
    assert not np.array_equal(MetaWorldExpert("reach-v3", "tcp").act(obs), MetaWorldExpert("reach-v3", "hand").act(obs))


def test_a_bad_aim_names_the_choices():
    with pytest.raises(ValueError, match=r"expert aim 'wrist' must be one of \('hand', 'tcp'\)"):
        MetaWorldExpert("reach-v3", "wrist")
    with pytest.raises(ValueError, match="expert aim 'wrist'"):
        CollectMetaWorldConfig(tasks=["reach-v3"], expert_aim="wrist")


def test_datasets_record_the_aim_and_a_sweep_refuses_demos_of_the_other_one(tmp_path):
    root = collect_metaworld(CollectMetaWorldConfig(tasks=["reach-v3"], episodes=1, repo_id="local/aim_tcp",
                                                    root=str(tmp_path / "tcp"), workers=0, progress=False,
                                                    expert_aim="tcp"))
    assert json.loads((root / MEMBOT_META).read_text())["expert_aim"] == "tcp"
    assert CollectMetaWorldConfig(tasks=["reach-v3"], expert_aim="tcp").repo_id == "local/metaworld_standard_tcp"
    common = dict(preset="small", tasks=["reach-v3"], dataset_repo_id="local/aim_tcp", dataset_root=str(root),
                  work_dir=str(tmp_path / "work"), progress=False)
    assert ensure_dataset(EvalDropoutConfig(**common, expert_aim="tcp")) == root
    with pytest.raises(ValueError, match=r"demos of experts aiming the tcp, but this run asks for expert_aim='hand'"):
        ensure_dataset(EvalDropoutConfig(**common))
