"""Loading trained policies the way ``--policy.path`` does, with their saved processors."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.factory import get_policy_class, make_pre_post_processors
from lerobot.utils.constants import OBS_STATE
from lerobot.utils.import_utils import register_third_party_plugins


def load_pretrained(path: str | Path, device: str = "cpu") -> tuple[Any, Any, Any]:
    """(policy, preprocessor, postprocessor) from a ``pretrained_model`` folder (or a Hub repo id)."""
    path = str(path)
    register_third_party_plugins()  # what lerobot-train / lerobot-eval do: makes 'membot' a known type
    cfg = PreTrainedConfig.from_pretrained(path)
    cfg.pretrained_path = Path(path)
    cfg.device = device
    policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg)
    pre, post = make_pre_post_processors(cfg, pretrained_path=path)
    return policy.eval(), pre, post


@torch.inference_mode()
def act(policy: Any, pre: Any, post: Any, obs: np.ndarray, task: str | list[str]) -> np.ndarray:
    """One batched, stateful policy step on raw env observations (N, D) -> actions (N, A)."""
    obs = np.atleast_2d(obs)
    tasks = [task] * len(obs) if isinstance(task, str) else list(task)
    batch = pre({OBS_STATE: torch.as_tensor(obs, dtype=torch.float32), "task": tasks})
    return post(policy.select_action(batch)).cpu().numpy()
