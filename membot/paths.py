"""Where things live on disk: checkpoint folders, resume files and the default dataset names.

One module so that ``pretrained_model``, the resume files and ``local/metaworld_<protocol>`` are spelled once.
"""

from __future__ import annotations

from pathlib import Path

MODEL_DIR = "pretrained_model"  # what --policy.path points at: weights, config, processors
# LeRobot's run layout (lerobot.utils.constants, whose package imports torch), spelled here so that a Ray driver
# finds checkpoints without importing what only its workers need; tests/test_light_driver.py checks they agree
CHECKPOINTS_DIR = "checkpoints"
LAST_CHECKPOINT_LINK = "last"
FINETUNE_STATE = "finetune_state.pt"  # finetuning: critics, optimizers, replay, RNG states, env counters


def model_dir(output_dir: str | Path) -> Path:
    """The ``pretrained_model`` folder of a finetuning run (training runs use LeRobot's layout:
    ``last_model``)."""
    return Path(output_dir) / MODEL_DIR


def last_model(output_dir: str | Path) -> Path:
    """The ``pretrained_model`` folder of a training run's newest checkpoint (what ``--policy.path`` takes)."""
    return Path(output_dir) / CHECKPOINTS_DIR / LAST_CHECKPOINT_LINK / MODEL_DIR


def default_repo_id(protocol: str = "standard", preset: str | None = None, expert_aim: str = "hand") -> str:
    """The local dataset a protocol's commands read by default (the 60-demo one), or the smaller one a sweep preset
    (``demo``, ``small``) collects for itself; demos of TCP-aimed reach experts get their own (``_tcp``)."""
    name = f"local/membot_{preset}_{protocol}" if preset else f"local/metaworld_{protocol}"
    return name + aim_suffix(expert_aim)


def aim_suffix(expert_aim: str) -> str:
    """What names of TCP-aimed reach demos, and of the folders made from them, end with ('' for MetaWorld's own)."""
    return "_tcp" if expert_aim == "tcp" else ""
