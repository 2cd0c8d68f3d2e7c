"""Saving and loading trained policies the way ``--policy.path`` expects them, with their saved processors."""

from __future__ import annotations

import contextlib
import functools
import io
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import draccus.utils
import numpy as np
import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.factory import get_policy_class, make_pre_post_processors
from lerobot.utils.constants import OBS_STATE
from lerobot.utils.import_utils import register_third_party_plugins

from membot.paths import MODEL_DIR


def save_checkpoint(out: Path, policy: Any, pre: Any, post: Any, state: dict, state_file: str) -> None:
    """``out/pretrained_model`` (weights, config, processors) and ``out/<state_file>`` (what resuming needs),
    built in a temporary folder beside them and moved into place only when both are complete."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".ckpt-", dir=out))
    try:
        for saver in (policy, pre, post):
            saver.save_pretrained(tmp / MODEL_DIR)
        torch.save(state, tmp / state_file)
        for name in (MODEL_DIR, state_file):
            if (out / name).is_dir():
                shutil.rmtree(out / name)
            os.replace(tmp / name, out / name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def resolve_checkpoint(path: str | Path) -> Path:
    """A local ``pretrained_model`` folder for a local path or a Hub repo id (``user/name``).

    A repo id is fetched with ``snapshot_download`` (with ``HF_HUB_OFFLINE=1``: from the cache only).
    """
    local = Path(path).expanduser()
    if (local / "config.json").is_file():
        return local
    text = str(path)
    if local.exists() or text.startswith((".", "/", "~")) or text.count("/") != 1:
        raise FileNotFoundError(f"checkpoint {text} not found: no config.json there")
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import HfHubHTTPError, LocalEntryNotFoundError, RepositoryNotFoundError

    try:
        return Path(snapshot_download(text, allow_patterns=["*.json", "*.safetensors", "*.md", "*.yaml"]))
    except RepositoryNotFoundError as e:
        raise FileNotFoundError(f"checkpoint {text}: not a local folder, and no such model repo on the Hub "
                                "(or no access to it)") from e
    except LocalEntryNotFoundError as e:
        raise FileNotFoundError(f"checkpoint {text}: not a local folder and not in the Hub cache "
                                "(offline, or the Hub is unreachable)") from e
    except HfHubHTTPError as e:
        raise FileNotFoundError(f"checkpoint {text}: the Hub answered HTTP "
                                f"{e.response.status_code if e.response is not None else '?'}") from e


def require_membot(path: str | Path) -> Path:
    """The resolved checkpoint folder, or a clear error when it holds another policy type."""
    import json

    folder = resolve_checkpoint(path)
    kind = json.loads((folder / "config.json").read_text()).get("type")
    if kind != "membot":
        raise ValueError(f"checkpoint {path} is a {kind!r} policy; this command needs a 'membot' checkpoint")
    return folder


@functools.cache
def register_plugins() -> None:
    """What lerobot-train / lerobot-eval do to make 'membot' a known type, once per process (a fork inherits it):
    LeRobot's discovery scans every installed distribution (0.1 s) and logs each plugin, and a sweep's worker loads
    a policy for every method and task it meets."""
    register_third_party_plugins()


def load_pretrained(path: str | Path, device: str = "cpu", new_tasks: list[str] | None = None) -> tuple[Any, Any, Any]:
    """(policy, preprocessor, postprocessor) from a ``pretrained_model`` folder (or a Hub repo id); ``new_tasks``
    adds a head (and an unfitted input map) for each, as ``--policy.new_tasks`` does."""
    path = str(resolve_checkpoint(path))
    register_plugins()
    try:
        cfg = PreTrainedConfig.from_pretrained(path)
    except draccus.utils.ParsingError as e:  # the config's own check says what is wrong; draccus wraps it
        if isinstance(e.__cause__, ValueError):
            raise ValueError(f"checkpoint {path}: {e.__cause__}") from e
        raise
    cfg.pretrained_path = Path(path)
    cfg.device = device
    if new_tasks:
        cfg.new_tasks = list(new_tasks)
    with contextlib.redirect_stdout(io.StringIO()):  # lerobot prints "Loading weights from local directory"
        policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg)
    # the saved device step says where it was trained; this run's device wins (a GPU checkpoint loads on a CPU)
    pre, post = make_pre_post_processors(cfg, pretrained_path=path,
                                         preprocessor_overrides={"device_processor": {"device": device}})
    return policy.eval(), pre, post


@torch.inference_mode()
def act(policy: Any, pre: Any, post: Any, obs: np.ndarray | dict, task: str | list[str]) -> np.ndarray:
    """One batched, stateful policy step on raw env observations -> actions (N, A): states (N, D), or an env's dict
    ``{'agent_pos': (N, D)}`` with a pixel env's ``'pixels': {camera: (N, H, W, 3) uint8}`` and/or an
    ``'environment_state': (N, E)`` (converted as LeRobot converts env frames)."""
    if isinstance(obs, dict):
        from lerobot.envs.utils import preprocess_observation

        frame = preprocess_observation(obs)
    else:
        frame = {OBS_STATE: torch.as_tensor(np.atleast_2d(obs), dtype=torch.float32)}
    n = len(frame[OBS_STATE])
    tasks = [task] * n if isinstance(task, str) else list(task)
    batch = pre({**frame, "task": tasks})
    return post(policy.select_action(batch)).cpu().numpy()
