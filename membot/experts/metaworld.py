"""MetaWorld's scripted experts (``metaworld.policies``) behind a batch-friendly interface."""

from __future__ import annotations

import warnings

import numpy as np
from metaworld.policies import ENV_POLICY_MAP

from membot.envs.metaworld import validate_task


class MetaWorldExpert:
    """The hand-written policy of one task; actions clipped to the env's [-1, 1] box as float32."""

    def __init__(self, task: str):
        validate_task(task)
        if task not in ENV_POLICY_MAP:
            raise ValueError(f"metaworld ships no scripted expert for {task!r}")
        self.task = task
        self._policy = ENV_POLICY_MAP[task]()

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Action for one (39,) observation or a (N, 39) batch."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.ndim == 2:
            return np.stack([self.act(o) for o in obs])
        with warnings.catch_warnings():
            # the experts' gains saturate on purpose; metaworld warns about it on every call
            warnings.filterwarnings("ignore", message="Constant\\(s\\) may be too high")
            action = self._policy.get_action(obs)
        return np.clip(action, -1.0, 1.0).astype(np.float32)
