"""Push datasets and checkpoints to the Hugging Face Hub with LeRobot's own push paths; clear auth errors.

Loading back needs nothing here: ``LeRobotDataset("user/name")`` and ``--policy.path=user/name`` fetch from
the Hub (``HF_ENDPOINT``), and with ``HF_HUB_OFFLINE=1`` they read what is cached. The token comes from
``HF_TOKEN`` or the stored login (``hf auth login``) and is never printed or written by this module.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import httpx
from huggingface_hub import HfApi, constants
from huggingface_hub.errors import HfHubHTTPError, LocalTokenNotFoundError
from lerobot_policy_membot.hub_card import card_validation_at_endpoint


class HubError(RuntimeError):
    """A push or load that cannot work, with the reason in words (never the token)."""


def check_push_ready(repo_id: str) -> str:
    """The user name the token belongs to; raises HubError for offline mode, no token or a bad token."""
    if constants.HF_HUB_OFFLINE:
        raise HubError(f"cannot push {repo_id}: offline mode is on (HF_HUB_OFFLINE=1); unset it to push")
    if "/" not in repo_id or repo_id.startswith("local/"):
        raise HubError(f"--repo_id={repo_id!r} is not a Hub repo id: use user/name (or org/name)")
    try:
        user = HfApi().whoami()["name"]
    except LocalTokenNotFoundError as e:
        raise HubError("no Hugging Face token: set HF_TOKEN or run `hf auth login`") from e
    except HfHubHTTPError as e:
        status = e.response.status_code if e.response is not None else "?"
        raise HubError(f"the Hub at {constants.ENDPOINT} rejected the token (HTTP {status}); "
                       "check HF_TOKEN or run `hf auth login` again") from e
    except (OSError, httpx.TransportError) as e:  # huggingface_hub 1.x talks through httpx, whose errors are its own
        raise HubError(f"cannot reach the Hub at {constants.ENDPOINT}: {type(e).__name__}") from e
    return user


def _http_error(action: str, repo_id: str, e: HfHubHTTPError) -> HubError:
    status = e.response.status_code if e.response is not None else "?"
    reason = {401: "not authorized", 403: "no write access", 404: "repository not found"}.get(status, "HTTP error")
    return HubError(f"{action} {repo_id} failed: {reason} (HTTP {status})")


def push_dataset(root: str | Path, repo_id: str, private: bool = False) -> str:
    """Push a local LeRobot dataset with ``LeRobotDataset.push_to_hub``; its membot card becomes the card text."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from membot.data.writing import require_dataset

    check_push_ready(repo_id)
    root = require_dataset(root)
    readme = root / "README.md"
    description = readme.read_text() if readme.is_file() else None
    if description and description.startswith("---"):  # LeRobot's card writes its own YAML header
        description = description.split("---", 2)[2].lstrip()
    dataset = LeRobotDataset(repo_id, root=root, video_backend="pyav")
    try:
        with card_validation_at_endpoint():
            dataset.push_to_hub(private=private, tags=["membot", "observation-dropout"],
                                dataset_description=description)
    except HfHubHTTPError as e:
        raise _http_error("pushing dataset", repo_id, e) from e
    return repo_id


def push_policy(path: str | Path, repo_id: str, private: bool = False, dataset_repo_id: str | None = None) -> str:
    """Push a ``pretrained_model`` folder (weights, config, processors) with a membot model card."""
    from membot.checkpoints import load_pretrained

    check_push_ready(repo_id)
    path = Path(path)
    if not (path / "config.json").is_file():
        raise FileNotFoundError(f"{path} is not a checkpoint folder: no config.json")
    policy, _, _ = load_pretrained(path)
    policy.config.repo_id, policy.config.private = repo_id, private
    api = HfApi()
    try:
        api.create_repo(repo_id=repo_id, private=private, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp:
            staged = Path(tmp) / "model"
            shutil.copytree(path, staged)
            card = policy.generate_model_card(dataset_repo_id or "", policy.config.type, policy.config.license,
                                              policy.config.tags)
            card.save(str(staged / "README.md"))
            api.upload_folder(repo_id=repo_id, folder_path=staged, repo_type="model",
                              commit_message="Upload membot policy: weights, config, processors, card",
                              allow_patterns=["*.safetensors", "*.json", "*.yaml", "*.md"])
    except HfHubHTTPError as e:
        raise _http_error("pushing policy", repo_id, e) from e
    return repo_id


def open_dataset(repo_id: str, root: str | Path | None = None, **kwargs):
    """``LeRobotDataset(repo_id, root)``, which also opens a Hub download offline from the cache.

    lerobot 0.6.1 stores Hub downloads in ``$HF_LEROBOT_HOME/hub`` and, even when they are cached, asks the
    Hub for the dataset's version tags before opening one by repo id; with ``HF_HUB_OFFLINE=1`` that
    fails. Offline, this finds the cached snapshot of the codebase-version tag and opens it as a root. A dataset
    that is not on disk and that the Hub cannot be asked for (offline, no network) is an error naming the folder
    that holds none, not LeRobot's connection traceback.
    """
    from lerobot.datasets.dataset_metadata import CODEBASE_VERSION
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.utils.constants import HF_LEROBOT_HUB_CACHE

    from membot.data.writing import default_root, holds_dataset

    kwargs.setdefault("video_backend", "pyav")
    if root is None and constants.HF_HUB_OFFLINE and not holds_dataset(default_root(repo_id)):
        from huggingface_hub import snapshot_download
        from huggingface_hub.errors import LocalEntryNotFoundError

        try:
            root = snapshot_download(repo_id, repo_type="dataset", revision=CODEBASE_VERSION,
                                     cache_dir=HF_LEROBOT_HUB_CACHE)
        except LocalEntryNotFoundError as e:
            raise FileNotFoundError(f"dataset {repo_id} is not in the cache ({HF_LEROBOT_HUB_CACHE}) and offline "
                                    "mode is on (HF_HUB_OFFLINE=1)") from e
    try:
        return LeRobotDataset(repo_id, root=root, **kwargs)
    except (OSError, httpx.TransportError) as e:
        where = Path(root) if root is not None else default_root(repo_id)
        if holds_dataset(where):
            raise  # a dataset is there: its own error
        raise FileNotFoundError(f"dataset {repo_id}: no LeRobot dataset at {where} (no meta/info.json), and the Hub "
                                f"could not be asked for it ({type(e).__name__}): check the dataset's repo id and "
                                "root") from e
