"""The view of a membot MetaWorld env that ``lerobot-eval`` expects."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from membot.dropout import INFO_KEY

FRAME = 96  # schematic frame size, pixels


class LeRobotEnvView(gym.Wrapper):
    """Dict observation ``{'agent_pos': state}`` (a pixel env's ``{'agent_pos', 'pixels'}`` as it is),
    ``info['is_success']``, ``task``/``task_description``.

    ``render()`` draws a schematic top-down frame from the true state (hand blue, object green, goal red;
    grey border while the observation is dropped): MuJoCo's offscreen renderer needs an OpenGL context
    (EGL or OSMesa), which headless CPU machines often lack, and lerobot-eval renders every run.
    ``render_backend='mujoco'`` uses the simulator's camera instead.
    """

    def __init__(self, env: gym.Env, task: str, fps: int, render_backend: str = "schematic"):
        super().__init__(env)
        self.task = task
        self.task_description = task
        self.render_backend = render_backend
        self.pixels = isinstance(env.observation_space, gym.spaces.Dict)
        self.observation_space = env.observation_space if self.pixels else gym.spaces.Dict(
            {"agent_pos": env.observation_space})
        self.metadata = {**env.metadata, "render_fps": fps}
        self._true_state: np.ndarray | None = None
        self._available = True

    def _view(self, obs: np.ndarray, info: dict) -> tuple[dict, dict]:
        self._available = bool(info.get(INFO_KEY, True))
        sim = self.env.unwrapped  # the true scene, also during an outage (read-only accessors)
        self._true_state = np.concatenate([sim._get_curr_obs_combined_no_goal(), np.zeros(18), sim._get_pos_goal()])
        info = {**info, "is_success": bool(info.get("success", 0.0) >= 1.0)}
        return (obs if self.pixels else {"agent_pos": obs}), info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        return self._view(obs, info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        obs, info = self._view(obs, info)
        return obs, reward, terminated, truncated, info

    def render(self) -> np.ndarray:
        if self.render_backend == "mujoco":
            inner = self.env.unwrapped
            inner.render_mode = "rgb_array"
            return inner.render()
        return schematic_frame(self._true_state, self._available)


def schematic_frame(state: np.ndarray | None, available: bool = True) -> np.ndarray:
    """A (FRAME, FRAME, 3) uint8 top-down sketch of hand (obs[0:3]), object (obs[4:7]) and goal (obs[36:39])."""
    img = np.full((FRAME, FRAME, 3), 255, dtype=np.uint8)
    if not available:
        img[:3], img[-3:], img[:, :3], img[:, -3:] = 160, 160, 160, 160
    if state is None:
        return img

    def to_px(xy: np.ndarray) -> tuple[int, int]:
        # MetaWorld's table spans roughly x in [-0.5, 0.5], y in [0.3, 1.0] metres
        col = int(np.clip((xy[0] + 0.5) / 1.0 * (FRAME - 1), 0, FRAME - 1))
        row = int(np.clip((1.0 - xy[1]) / 0.7 * (FRAME - 1), 0, FRAME - 1))
        return row, col

    for xyz, color in ((state[36:39], (220, 40, 40)), (state[4:7], (40, 160, 40)), (state[0:3], (40, 80, 220))):
        r, c = to_px(xyz)
        img[max(0, r - 2) : r + 3, max(0, c - 2) : c + 3] = color
    return img
