"""MetaWorld's scripted experts (``metaworld.policies``) behind a batch-friendly interface.

MetaWorld's reach experts steer the hand body (the observation's first three entries) onto the goal, while success
is judged on the tool centre point (TCP) between the finger pads, 4.5 cm below the hand. They therefore converge a
few millimetres inside the 5 cm success radius (results/expert_margins.md), and a policy that imitates them has to
be as precise to succeed. ``aim="tcp"`` steers the TCP onto the goal instead; nothing else changes.
"""

from __future__ import annotations

import warnings

import numpy as np
from metaworld.policies import ENV_POLICY_MAP

from membot.envs.metaworld import validate_task
from membot.protocols import EXPERT_AIMS, check_aim  # noqa: F401  (here too: where the experts are)

# tasks whose expert moves the hand to the goal and whose success is the TCP's distance to it
TCP_GOAL_TASKS = ("reach-v3", "reach-wall-v3")
# the hand body minus the TCP in the observation's frame (MetaWorld's gripper keeps its orientation); measured in the
# simulator by tests/test_experts_metaworld.py
HAND_ABOVE_TCP = np.array([0.0, 0.0, 0.045])
GOAL = slice(36, 39)
SUCCESS_RADIUS = 0.05  # metaworld's reach tasks: success when the TCP is within 5 cm of the goal


class MetaWorldExpert:
    """The hand-written policy of one task; actions clipped to the env's [-1, 1] box as float32. With
    ``aim="tcp"`` a reach task's expert sees its goal raised by the hand's height above the TCP, so it brings the
    TCP, not the hand, onto the goal (other tasks are unchanged)."""

    def __init__(self, task: str, aim: str = "hand"):
        validate_task(task)
        if task not in ENV_POLICY_MAP:
            raise ValueError(f"metaworld ships no scripted expert for {task!r}")
        check_aim(aim)
        self.task, self.aim = task, aim
        self._policy = ENV_POLICY_MAP[task]()
        self._goal_shift = HAND_ABOVE_TCP if aim == "tcp" and task in TCP_GOAL_TASKS else None

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Action for one (39,) observation or a (N, 39) batch."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.ndim == 2:
            return np.stack([self.act(o) for o in obs])
        if self._goal_shift is not None and obs[GOAL].any():  # an outage's zero frame stays zero
            obs = obs.copy()
            obs[GOAL] += self._goal_shift
        with warnings.catch_warnings():
            # the experts' gains saturate on purpose; metaworld warns about it on every call
            warnings.filterwarnings("ignore", message="Constant\\(s\\) may be too high")
            action = self._policy.get_action(obs)
        return np.clip(action, -1.0, 1.0).astype(np.float32)


def success_margins(task: str, aim: str, episodes: int, steps: int = 150,
                    position_seed: int = 0) -> list[tuple[int | None, float]]:
    """Per episode on MT1(task, seed=position_seed) with every frame seen: the step of first success (None if never)
    and the margin at step ``steps``, the success radius minus the TCP's distance to the goal (m; negative outside).
    By then the expert has converged, so the margin is how far off an imitating policy may end and still succeed."""
    from membot.dropout import DropoutConfig
    from membot.envs.metaworld import MetaWorldEnvConfig, make_metaworld_env

    env = make_metaworld_env(MetaWorldEnvConfig(task=task, position_seed=position_seed, max_steps=steps))
    expert, sim = MetaWorldExpert(task, aim), env.unwrapped
    out = []
    for k in range(episodes):
        obs, _ = env.reset(options={"episode_index": k, "dropout": DropoutConfig("iid", 1.0)})
        first = None
        for t in range(steps):
            obs, _, _, _, info = env.step(expert.act(obs))
            if first is None and info["success"] >= 1.0:
                first = t + 1
        out.append((first, SUCCESS_RADIUS - float(np.linalg.norm(sim.tcp_center - sim._target_pos))))
    env.close()
    return out
