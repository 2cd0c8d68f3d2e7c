"""``make eval-dropout`` / ``membot eval-dropout``: success and return against observation probability p.

From nothing to tables in one command: collect the demos if the dataset is missing, pretrain every method whose
checkpoint is missing (through ``membot train``, with step progress), evaluate the cells (method x task x mode x p x
seed) that are not finished, then write the per-episode records, a summary JSON, Markdown tables and plots.

Presets set the scale (fields left unset take the preset's value):

* ``demo`` (``make demo``, about 2 minutes on 2 cores) shows the point: MEMBOT holding its success at p = 0.5 on
  two tasks where a memoryless policy with the same encoder collapses;
* ``small``: a minute or two, for quick checks;
* ``cpu``: the largest matrix this project has run on a 2-core machine;
* ``full``: ``docs/protocol.md``'s scale (100 episodes per seed, the paper's 10,000 training steps).

Every output names the scale it ran at.

Resumable: each finished cell is appended to ``cells.jsonl`` in the run folder; a rerun skips those cells
(and finished checkpoints). Deterministic: masks and goal positions depend only on (seed, episode), and
policies act with their mean action.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
from tqdm.auto import tqdm

from membot.evaluation.methods import BOUNDED_LIKELIHOOD, EXPERT, get_method
from membot.parallel import DEFAULT_WORKERS, JobRunner, backend_session, check_backend, job_runner, run_on_worker
from membot.paths import default_repo_id, last_model
from membot.protocols import (
    METAWORLD_TASKS,
    OBS_PROB_GRID,
    PAPER_TASKS,
    SPLITS,
    TRAIN_SEED,
    check_aim,
    get_protocol,
)

log = logging.getLogger(__name__)
BURST_GRID = (0.5, 0.7, 0.9, 1.0)
# membot.dropout.MASK_MODES, spelled here because that module imports torch, which a Ray driver never does
# (tests/test_light_driver.py checks they agree)
EVAL_MODES = ("iid", "burst")


# the nine rows of the committed standard sweep (make results-standard); later methods are named with --methods
CPU_METHODS = ("membot_ssm", "membot_lstm_full", "membot_lstm_partial10", "membot_lstm_norecon", "memoryless_encoder",
               "memoryless", "membot_gru", "membot_diag_ssm", "framestack4")


@dataclass(frozen=True)
class Preset:
    tasks: tuple[str, ...]
    methods: tuple[str, ...]
    iid_probs: tuple[float, ...]
    burst_probs: tuple[float, ...]
    seeds: tuple[int, ...]
    episodes: int  # per seed
    demo_episodes: int  # per task
    train_steps: int
    batch_size: int
    full_history_batch_size: int  # full-history windows cost ~8x a K=10 window on a CPU
    lr: float  # Adam learning rate (paper: 1e-4 over 10,000 steps)


PRESETS: dict[str, Preset] = {
    # plate-slide and drawer-close: the memoryless baseline reaches 100% at p = 1.0 and falls apart at p = 0.5
    "demo": Preset(("plate-slide-v3", "drawer-close-v3"), ("membot_lstm_partial10", "memoryless_encoder"),
                   (0.5, 0.75, 1.0), (), (0,), 20, 30, 2500, 64, 32, 3e-4),
    "small": Preset(("reach-v3", "handle-press-v3"), ("membot_lstm_partial10", "memoryless"), (0.5, 0.75, 1.0), (),
                    (0,), 6, 10, 300, 64, 32, 1e-3),
    # 5,000 steps of 64 windows at lr 3e-4 instead of the paper's 10,000 x 256 at 1e-4
    "cpu": Preset(METAWORLD_TASKS, CPU_METHODS, OBS_PROB_GRID, BURST_GRID, (0, 1, 2), 10, 60, 5000, 64, 64, 3e-4),
    "full": Preset(METAWORLD_TASKS, CPU_METHODS, OBS_PROB_GRID, BURST_GRID, (0, 1, 2), 100, 60, 10_000, 256, 256,
                   1e-4),
}


@dataclass
class EvalDropoutConfig:
    preset: str = "small"
    protocol: str = "standard"  # standard | paper (docs/protocol.md)
    # test: the positions and masks results report (MT1 seed 1000 + s); validation: the ones that choose
    # hyperparameters (2000 + s). A run on one never reuses the other's cells.
    split: str = "test"
    methods: list[str] | None = None  # names from membot.evaluation.methods.METHODS, or 'expert'
    tasks: list[str] | None = None
    modes: list[str] | None = None  # iid, burst
    obs_probs: list[float] | None = None  # iid grid
    burst_obs_probs: list[float] | None = None
    burst_mean_outage: float = 5.0  # L, frames
    seeds: list[int] | None = None  # evaluation seeds s: positions MT1(task, seed=1000 + s)
    episodes: int | None = None  # per seed
    train_steps: int | None = None
    batch_size: int | None = None
    lr: float | None = None
    # the seed every method here trains with (weights' init, windows and masks drawn); runs of other seeds live in
    # checkpoints/train_seed_<k>/, so several seeds of one setting share a work folder
    train_seed: int = TRAIN_SEED
    demo_episodes: int | None = None
    dataset_repo_id: str | None = None  # default local/metaworld_<protocol> (demo, small: local/membot_<preset>_...)
    dataset_root: str | None = None  # default $HF_LEROBOT_HOME/<dataset_repo_id>
    # MetaWorld demos (and the expert row): what reach experts steer onto the goal, hand (MetaWorld's policies as
    # shipped) | tcp (the tool centre point success measures; its datasets are named ..._tcp)
    expert_aim: str = "hand"
    # robosuite tasks: env name -> a dataset converted by `membot convert robomimic`. Each is trained on its own
    # dataset (one checkpoint per method and task) and evaluated in the env rebuilt from its env_args; with no
    # --tasks, only these tasks run
    robomimic: dict[str, str] = field(default_factory=dict)
    robosuite_horizon: int | None = None  # episode length in robosuite; None: robomimic's rollout horizon per task
    # what an outage hides in robosuite: all (the frame) | object (the object state; proprioception stays) | cameras
    # (datasets with camera images: each camera on its own mask, the state stays). Methods train with the same group
    # masked (policy.mask_dims; per-sensor masks for camera datasets), so the group's availability bit is theirs.
    # A dataset with camera images is evaluated in a pixel env rendering its cameras at its size
    robosuite_dropout: str = "all"
    # pixels (MetaWorld tasks): these cameras are rendered into the demos and the eval envs at image_size, the state
    # keeps `state` (full | proprio: hand and gripper only, objects seen by the cameras), and every method trains
    # with a mask per sensor (policy.sensor_masks). camera_dropout says what an outage hides: all (every sensor
    # together) | cameras (each camera on its own; proprioception always stays)
    cameras: list[str] = field(default_factory=list)
    image_size: int = 84
    state: str = "full"
    camera_dropout: str = "all"
    # method -> pretrained_model folder (or Hub repo id), used instead of training on every task of the run (a
    # multi-source checkpoint acts on MetaWorld and robosuite tasks alike); method@task names one for a robosuite
    # task alone (each is trained on its own dataset), and wins over the method's
    checkpoints: dict[str, str] = field(default_factory=dict)
    # MembotConfig fields set for every trained method (e.g. {p_mask_max: 0.7}); a method's own settings win, so
    # memoryless_clean stays on clean frames
    policy_overrides: dict[str, Any] = field(default_factory=dict)
    # what chose the training settings, stated in every output (membot tune-dropout names its validation run). The
    # command line reads values as YAML: write it without ': ' (which would make it a mapping)
    selection_note: str = "the presets' hyperparameters were not chosen on a validation split"
    output_dir: str | None = None  # default results/eval_dropout/<protocol> (demo, small: outputs/eval_dropout/...)
    work_dir: str | None = None  # checkpoints and cell log; default outputs/eval_dropout/<protocol>/<preset>
    # where methods train and act: None picks CUDA when present (LeRobot's detection), else the CPU; or name one
    device: str | None = None
    workers: int = DEFAULT_WORKERS  # processes for training and evaluation (CPUs of the local Ray instance)
    # where jobs run: process (a pool on this machine) | ray (Ray tasks; pip install -e ".[ray]"). Same results
    backend: str = "process"
    # a running Ray cluster ("auto", "ray://head:10001"); None: RAY_ADDRESS's where set, else a private local one
    ray_address: str | None = None
    num_envs: int = 10  # envs stepped together per worker (one batched policy call per step)
    progress: bool = True

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(f"preset={self.preset!r} is unknown; choose one of {sorted(PRESETS)}")
        get_protocol(self.protocol)
        if self.split not in SPLITS:
            raise ValueError(f"split={self.split!r} must be one of {SPLITS}")
        preset = PRESETS[self.preset]
        if self.tasks is None and self.robomimic:
            self.tasks = list(self.robomimic)
        if self.tasks is None:
            self.tasks = list(PAPER_TASKS if self.protocol == "paper" and self.preset in ("cpu", "full")
                              else preset.tasks)
        self.methods = list(self.methods if self.methods is not None else preset.methods)
        self.modes = list(self.modes if self.modes is not None else (EVAL_MODES if preset.burst_probs else ("iid",)))
        self.obs_probs = [float(p) for p in (self.obs_probs if self.obs_probs is not None else preset.iid_probs)]
        self.burst_obs_probs = [float(p) for p in (self.burst_obs_probs if self.burst_obs_probs is not None
                                                    else preset.burst_probs or preset.iid_probs)]
        self.seeds = list(self.seeds if self.seeds is not None else preset.seeds)
        for name in ("episodes", "train_steps", "batch_size", "demo_episodes", "lr"):
            if getattr(self, name) is None:
                setattr(self, name, getattr(preset, name))
        for m in self.methods:
            if m != EXPERT:
                get_method(m)
        for m in self.modes:
            if m not in EVAL_MODES:
                raise ValueError(f"dropout mode {m!r} must be one of {EVAL_MODES}")
        cameras_only = self.camera_dropout == "cameras" or self.robosuite_dropout == "cameras"
        for p in self.obs_probs + self.burst_obs_probs:
            # with only the cameras dropping, p = 0 (never seen; proprioception stays) measures what they are used for
            if not (0.0 < p <= 1.0 or (p == 0.0 and cameras_only)):
                raise ValueError(f"observation probability p={p} is outside (0, 1] (p = 0 only with "
                                 "--camera_dropout=cameras or --robosuite_dropout=cameras)")
        for grid, mode in ((self.obs_probs, "iid"), (self.burst_obs_probs, "burst")):
            if mode in self.modes and 1.0 not in grid:
                raise ValueError(f"the {mode} grid {grid} needs p=1.0: degradation and retention are relative to it")
        if self.robosuite_horizon is not None and self.robosuite_horizon < 1:
            raise ValueError(f"robosuite_horizon={self.robosuite_horizon} must be >= 1")
        for name in ("episodes", "train_steps", "batch_size", "demo_episodes", "workers", "num_envs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)} must be >= 1")
        check_backend(self.backend, self.workers)
        if self.ray_address and self.backend != "ray":
            raise ValueError(f"ray_address={self.ray_address!r} needs backend=ray (backend={self.backend!r})")
        if not self.seeds:
            raise ValueError("seeds is empty")
        if self.lr <= 0:
            raise ValueError(f"lr={self.lr} must be > 0")
        for m in self.checkpoints:
            method, _, task = m.partition("@")
            get_method(method)
            if task and task not in self.robomimic:
                raise ValueError(f"checkpoints key {m!r} names {task!r}, which is not a robomimic task of this run "
                                 f"({sorted(self.robomimic)}): method@task keys are for robosuite tasks")
        check_aim(self.expert_aim)
        small = self.preset in ("demo", "small")
        self.dataset_repo_id = self.dataset_repo_id or default_repo_id(self.protocol, self.preset if small else None,
                                                                       self.expert_aim)
        suffix = "" if self.split == "test" else f"_{self.split}"  # validation runs never land in results/
        benchmark = "robomimic" if not self.metaworld_tasks else "pixels" if self.cameras else self.protocol
        setting = f"_{self.camera_dropout}" if self.camera_dropout != "all" else ""  # pixel runs: one folder each
        self.output_dir = self.output_dir or str(
            Path("outputs" if small or suffix else "results") / "eval_dropout" / f"{benchmark}{setting}{suffix}")
        self.work_dir = self.work_dir or str(Path("outputs") / "eval_dropout" / benchmark / self.preset)
        if self.backend != "ray":  # under Ray the first worker call checks (checked), so the driver stays light
            self.check()

    def check(self) -> None:
        """The checks that read datasets and checkpoints or need torch, LeRobot or MetaWorld: task names, the
        policy overrides, the device, the robosuite datasets and the given checkpoints (Hub ids are downloaded and
        replaced by their local folders). A Ray driver imports none of those (its workers do), so under Ray they run
        on a worker before anything else (``checked``); otherwise at construction."""
        from membot.dropout import DropoutConfig
        from membot.envs.metaworld import validate_task

        self._check_robomimic()
        self._check_pixels()
        for task in self.metaworld_tasks:
            validate_task(task)
        resolve_device(self.device)  # a device this machine lacks is an error now, not in a worker
        if self.policy_overrides:
            from lerobot_policy_membot import MembotConfig

            unknown = sorted(set(self.policy_overrides) - {f.name for f in dataclasses.fields(MembotConfig)})
            if unknown:
                raise ValueError(f"policy_overrides names {unknown}, which are not MembotConfig fields")
            MembotConfig(**self.policy_overrides)  # its own range checks name the field at fault
        for m, path in self.checkpoints.items():
            from membot.checkpoints import resolve_checkpoint

            try:  # a local folder, or a Hub repo id (downloaded once here)
                self.checkpoints[m] = str(resolve_checkpoint(path))
            except FileNotFoundError as e:
                raise FileNotFoundError(f"checkpoint for {m!r} not found: {e}") from e
        for m in self.methods:  # a LeRobot policy's row acts a checkpoint lerobot-train wrote; the sweep trains none
            kind = None if m == EXPERT else get_method(m).lerobot_type
            if kind is None:
                continue
            if m not in self.checkpoints:
                raise ValueError(f"method {m!r} is LeRobot's {kind} policy, which eval-dropout does not train: train "
                                 f"it with lerobot-train --policy.type={kind} and pass --checkpoints='{{{m}: "
                                 "<output_dir>/checkpoints/last/pretrained_model}'")
            saved = json.loads((Path(self.checkpoints[m]) / "config.json").read_text()).get("type")
            if saved != kind:
                raise ValueError(f"checkpoints[{m!r}] = {self.checkpoints[m]} is a {saved!r} policy, not {kind!r}")
        DropoutConfig(mode="burst", p=min(self.burst_obs_probs), mean_outage=self.burst_mean_outage)
        self._checked = True

    @property
    def metaworld_tasks(self) -> list[str]:
        return [t for t in self.tasks if t not in self.robomimic]

    def _check_robomimic(self) -> None:
        """Every robosuite task names a converted dataset whose env_args robosuite 1.5 knows."""
        from membot.envs.robosuite import DROPOUT_GROUPS, dataset_cameras, dataset_env_name, read_robomimic_meta

        if self.robosuite_dropout not in DROPOUT_GROUPS:
            raise ValueError(f"robosuite_dropout={self.robosuite_dropout!r} must be one of {DROPOUT_GROUPS}")
        for task, root in self.robomimic.items():
            env_name = dataset_env_name(read_robomimic_meta(root), root)
            if env_name != task:
                raise ValueError(f"robomimic.{task} points at {root}, a dataset of {env_name!r}")
            cameras = dataset_cameras(root)[0]
            if self.robosuite_dropout == "cameras" and not cameras:
                raise ValueError(f"robosuite_dropout='cameras': robomimic.{task} ({root}) has no camera images")
            if self.robosuite_dropout == "object" and cameras:
                raise ValueError(f"robosuite_dropout='object' drops part of the state; robomimic.{task} ({root}) "
                                 f"has cameras {cameras}: choose all or cameras")
            if EXPERT in self.methods and cameras:
                raise ValueError(f"method {EXPERT!r} reads poses from the state: run it on a state dataset, not on "
                                 f"robomimic.{task} ({root}, cameras {cameras})")
            if EXPERT in self.methods:
                from membot.experts.robosuite import EXPERTS

                if task not in EXPERTS:
                    raise ValueError(f"method {EXPERT!r}: robosuite task {task} has no scripted expert "
                                     f"(there are {sorted(EXPERTS)})")
        for task in self.tasks:
            if task not in self.robomimic and task[:1].isupper():
                raise ValueError(f"task {task!r} looks like a robosuite env: name its dataset with "
                                 f"--robomimic='{{{task}: ROOT}}' (a `membot convert robomimic` output)")

    def _check_pixels(self) -> None:
        from membot.dropout import SENSOR_GROUPS
        from membot.envs.metaworld import STATE_DIMS

        if self.state not in STATE_DIMS:
            raise ValueError(f"state={self.state!r} must be one of {sorted(STATE_DIMS)}")
        if self.camera_dropout not in SENSOR_GROUPS:
            raise ValueError(f"camera_dropout={self.camera_dropout!r} must be one of {SENSOR_GROUPS}")
        if not self.cameras and (self.state != "full" or self.camera_dropout != "all"):
            raise ValueError(f"state={self.state!r} and camera_dropout={self.camera_dropout!r} need --cameras")
        if self.cameras and self.robomimic:
            raise ValueError("cameras are rendered for MetaWorld tasks only: the robosuite sweep takes states")
        if self.cameras and self.image_size < 8:
            raise ValueError(f"image_size={self.image_size} must be >= 8 pixels")

    @property
    def pixel_env(self) -> dict[str, Any]:
        """The MetaWorldEnvConfig fields of this run's eval envs (none for a state run)."""
        if not self.cameras:
            return {}
        return {"cameras": list(self.cameras), "image_size": self.image_size, "state": self.state,
                "dropout_group": self.camera_dropout}

    def cells(self) -> list[tuple[str, str, str, float, int]]:
        """(method, task, mode, p, seed) of every reported cell, in run order (grouped so workers reuse policies
        and envs)."""
        out = []
        for method in self.methods:
            for task in self.tasks:
                for mode in self.modes:
                    for p in (self.obs_probs if mode == "iid" else self.burst_obs_probs):
                        out += [(method, task, mode, p, s) for s in self.seeds]
        return out

    def source_cell(self, cell: tuple) -> tuple:
        """The cell whose episodes ``cell`` reports: at p = 1.0 no frame drops in either mode, so the burst cell
        is the iid one (same positions, same actions) whenever the iid grid has p = 1.0."""
        method, task, mode, p, seed = cell
        if mode != "iid" and p == 1.0 and "iid" in self.modes and 1.0 in self.obs_probs:
            return (method, task, "iid", p, seed)
        return cell

    def run_cells(self) -> list[tuple[str, str, str, float, int]]:
        """The cells that are evaluated: ``cells()`` without the ones another cell reports."""
        return [c for c in self.cells() if self.source_cell(c) == c]

    def scale(self) -> dict[str, Any]:
        keys = ("preset", "protocol", "split", "methods", "tasks", "modes", "obs_probs", "burst_obs_probs",
                "burst_mean_outage", "seeds", "episodes", "train_steps", "train_seed", "batch_size", "lr",
                "demo_episodes", "dataset_repo_id", "expert_aim", "checkpoints", "policy_overrides", "robomimic",
                "robosuite_horizon", "robosuite_dropout", "cameras", "image_size", "state", "camera_dropout")
        out = {k: getattr(self, k) for k in keys}
        out["full_history_batch_size"] = self._full_history_batch_size()
        return out

    def _full_history_batch_size(self) -> int:
        preset = PRESETS[self.preset]
        return min(self.batch_size, preset.full_history_batch_size)


def checked(cfg: EvalDropoutConfig) -> EvalDropoutConfig:
    """``cfg`` once its ``check`` has run (here, the first time it is asked for)."""
    if not getattr(cfg, "_checked", False):
        cfg.check()
    return cfg


def resolve_device(device: str | None) -> str:
    """The torch device a run uses: ``device`` (checked), or CUDA when present and the CPU otherwise."""
    import torch
    from lerobot.utils.device_utils import get_safe_torch_device

    if device:
        return str(get_safe_torch_device(device))
    return "cuda" if torch.cuda.is_available() else "cpu"


# ------------------------------------------------------------------------------------------ data + training
def ensure_dataset(cfg: EvalDropoutConfig) -> Path:
    from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld
    from membot.data.writing import default_root

    root = Path(cfg.dataset_root) if cfg.dataset_root else default_root(cfg.dataset_repo_id)
    if (root / "meta" / "info.json").is_file():
        missing = sorted(set(cfg.metaworld_tasks) - set(_dataset_tasks(cfg.dataset_repo_id, root)))
        if missing:
            raise ValueError(f"dataset {cfg.dataset_repo_id} at {root} has no demos of {missing}: name another "
                             "--dataset_repo_id (missing datasets are collected) or collect these tasks into it")
        _check_dataset_sensors(cfg, root)
        _check_dataset_expert(cfg, root)
        return root
    log.info("dataset %s is missing: collecting it", cfg.dataset_repo_id)
    return collect_metaworld(CollectMetaWorldConfig(
        protocol=cfg.protocol, tasks=list(cfg.metaworld_tasks), episodes=cfg.demo_episodes, repo_id=cfg.dataset_repo_id,
        root=str(root), progress=cfg.progress, cameras=list(cfg.cameras), image_size=cfg.image_size,
        state=cfg.state, expert_aim=cfg.expert_aim))


def _check_dataset_expert(cfg: EvalDropoutConfig, root: Path) -> None:
    """An existing dataset of ours must come from the run's expert aim (datasets made before the option: hand)."""
    from membot.data.writing import MEMBOT_META

    meta_file = root / MEMBOT_META
    if not meta_file.is_file():  # a LeRobot dataset made elsewhere: its expert is its own
        return
    aim = json.loads(meta_file.read_text()).get("expert_aim", "hand")
    if aim != cfg.expert_aim:
        raise ValueError(f"dataset {cfg.dataset_repo_id} at {root} holds demos of experts aiming the {aim}, but this "
                         f"run asks for expert_aim={cfg.expert_aim!r}: name another --dataset_repo_id (missing "
                         "datasets are collected)")


def _check_dataset_sensors(cfg: EvalDropoutConfig, root: Path) -> None:
    """An existing dataset must have the run's cameras at its image size and its state entries."""
    from membot.data.metaworld import dataset_features

    features = json.loads((root / "meta" / "info.json").read_text())["features"]
    want = {k: v["shape"] for k, v in dataset_features(cfg.cameras, cfg.image_size, cfg.state).items()
            if k == "observation.state" or k.startswith("observation.images.")}
    got = {k: tuple(v["shape"]) for k, v in features.items() if k in want}
    if got != {k: tuple(v) for k, v in want.items()}:
        raise ValueError(f"dataset {cfg.dataset_repo_id} at {root} has {got}, but this run (cameras={cfg.cameras}, "
                         f"image_size={cfg.image_size}, state={cfg.state}) needs {want}: name another "
                         "--dataset_repo_id (missing datasets are collected)")


def _dataset_tasks(repo_id: str, root: Path) -> list[str]:
    """The task names a dataset holds, from LeRobot's own metadata (any LeRobot dataset, not only ours)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    return list(LeRobotDatasetMetadata(repo_id, root=root).tasks.index)


def _run_dir(cfg: EvalDropoutConfig, method: str, task: str | None = None) -> Path:
    """Where a method is trained: one multi-task run on the MetaWorld dataset, one run per robosuite dataset (the
    default training seed's directly under ``checkpoints/``, another seed's under ``checkpoints/train_seed_<k>/``)."""
    root = Path(cfg.work_dir) / "checkpoints"
    if cfg.train_seed != TRAIN_SEED:
        root = root / f"train_seed_{cfg.train_seed}"
    if task in cfg.robomimic:
        return root / "robomimic" / task / method
    return root / method


def checkpoint_dir(cfg: EvalDropoutConfig, method: str, task: str | None = None) -> Path:
    """The ``pretrained_model`` a method acts with on ``task`` (the MetaWorld checkpoint when ``task`` is None)."""
    for key in ((run_name(method, task),) if task in cfg.robomimic else ()) + (method,):
        if key in cfg.checkpoints:
            return Path(cfg.checkpoints[key])
    return last_model(_run_dir(cfg, method, task))


def train_jobs(cfg: EvalDropoutConfig) -> list[tuple[str, str | None]]:
    """(method, robosuite task or None for the MetaWorld run) of every checkpoint this config trains."""
    jobs = []
    for m in cfg.methods:
        if m == EXPERT:
            continue
        if m in cfg.checkpoints:
            continue
        if cfg.metaworld_tasks:
            jobs.append((m, None))
        jobs += [(m, t) for t in cfg.robomimic if t in cfg.tasks and run_name(m, t) not in cfg.checkpoints]
    return jobs


def _pretrain_config(cfg: EvalDropoutConfig, method: str, task: str | None) -> Any:
    """The ``PretrainConfig`` that trains ``method`` (on the robosuite ``task``, or on the MetaWorld dataset)."""
    from lerobot_policy_membot import MembotConfig

    from membot.training.pretrain import PretrainConfig

    robomimic = task in cfg.robomimic
    # robomimic grippers sit exactly at +-1: its datasets train with the likelihood that stays bounded there
    bounds = BOUNDED_LIKELIHOOD if robomimic else {}
    policy = MembotConfig(**{**bounds, **get_method(method).policy_settings(cfg.policy_overrides),
                             "optimizer_lr": cfg.lr, "device": resolve_device(cfg.device)})
    if cfg.cameras:  # the state and each camera drop on their own masks
        policy.sensor_masks = True
    if robomimic and policy.history == "full":
        policy.full_history_steps = _robomimic_window(cfg.robomimic[task])
    if robomimic:
        from membot.envs.robosuite import dataset_cameras, group_dims, read_robomimic_meta

        if dataset_cameras(cfg.robomimic[task])[0]:  # a pixel dataset: the state and each camera drop on their own
            policy.sensor_masks = True
        dims = group_dims(read_robomimic_meta(cfg.robomimic[task]), cfg.robosuite_dropout)
        if dims is not None:
            policy.mask_dims = dims
    full = policy.history == "full" and policy.observer != "none"
    steps = cfg.train_steps
    repo_id, root = ((f"local/{Path(cfg.robomimic[task]).name}", cfg.robomimic[task]) if robomimic
                     else (cfg.dataset_repo_id, cfg.dataset_root))
    return PretrainConfig(
        repo_id=repo_id, root=root, output_dir=str(_run_dir(cfg, method, task)),
        policy=policy, steps=steps, seed=cfg.train_seed,
        batch_size=cfg._full_history_batch_size() if full else cfg.batch_size,
        save_freq=max(1, steps // 4), log_freq=max(1, steps // 20), progress=False)


def _train_one(args: tuple[EvalDropoutConfig, tuple[str, str | None], int, Any]) -> str:
    import functools

    import torch

    from membot.training.pretrain import pretrain

    cfg, (method, task), slot, steps_seen = args
    torch.set_num_threads(1)
    train = _pretrain_config(cfg, method, task)
    on_step = None if steps_seen is None else functools.partial(steps_seen.set, slot)
    return str(pretrain(train, resume=True, on_step=on_step))


def _robomimic_window(root: str) -> int:
    """Full-history windows of a robomimic dataset: its longest demo."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(f"local/{Path(root).name}", root=root)
    return int(max(meta.episodes["length"]))


def ensure_checkpoints(cfg: EvalDropoutConfig) -> None:
    """Train every checkpoint of this config that its work folder lacks (resuming cut runs)."""
    train_runs([(cfg, job) for job in train_jobs(cfg)], cfg.backend, cfg.workers, cfg.ray_address, cfg.progress)


def train_runs(runs: list[tuple[EvalDropoutConfig, tuple[str, str | None]]], backend: str, workers: int,
               ray_address: str | None = None, progress: bool = True) -> list[str]:
    """Train the unfinished ones of ``runs`` ((config, (method, robosuite task or None))) together on one pool, so
    runs of different configs (settings, training seeds) share the workers. A run that would train the same weights
    as another (settings differing only in how the policy acts, e.g. ``action_selection``) is not trained again: the
    other's checkpoints are copied to it (``copy_run``). Returns the run folders made by copying. The plan and the
    copies run where the jobs do (``run_on_worker``)."""
    todo, copies = run_on_worker(backend, workers, ray_address, _plan_training, runs)
    if todo:
        _train_on_pool(todo, backend, workers, ray_address, progress)
    if copies:
        run_on_worker(backend, workers, ray_address, _copy_runs, copies)
    return [str(_run_dir(c, *job)) for c, job, _ in copies]


Run = tuple[EvalDropoutConfig, tuple[str, str | None]]  # a config and one of its training jobs (method, task)
Copy = tuple[EvalDropoutConfig, tuple[str, str | None], Path]  # a run made from another's checkpoints, and its folder


def _copy_runs(copies: list[Copy]) -> None:
    from membot.training.pretrain import copy_run

    for c, job, source in copies:
        copy_run(source, _pretrain_config(c, *job))


def _plan_training(runs: list[Run]) -> tuple[list[Run], list[Copy]]:
    """The unfinished ones of ``runs``, split into those to train, in the order to start them, and those to copy
    from a run with the same training key, or from a longer run of the same settings that saves a checkpoint at
    their steps (``copy_run``): (config, job, the folder it copies). It builds every run's ``PretrainConfig`` and
    reads the work folders, so under Ray it runs on a worker (``run_on_worker``)."""
    from membot.training.pretrain import saved_steps, training_key

    unique = {_run_dir(checked(c), *job): (c, job) for c, job in runs}
    keyed = []
    for folder, (c, job) in unique.items():
        train = _pretrain_config(c, *job)
        keyed.append((folder, c, job, train, training_key(train), training_key(train, length=False),
                      _training_finished(c, *job)))
    # training key -> the folder of a finished run with those weights, or of the run that will train them here;
    # key less the length -> (the steps it saves a checkpoint at, its folder) of each such run
    sources = {key: folder for folder, _, _, _, key, _, finished in keyed if finished}
    longer: dict[str, list[tuple[set[int], Path]]] = {}
    for folder, _, _, _, _, prefix, finished in keyed:
        if finished:
            longer.setdefault(prefix, []).append((set(saved_steps(folder)), folder))
    train_here, copies = set(), []
    # the longest first: a shorter run of the same settings then finds the one whose checkpoint it is
    for folder, _, _, train, key, prefix, finished in sorted(keyed, key=lambda k: -k[3].steps):
        if finished:
            continue
        saves = [f for steps, f in longer.get(prefix, []) if train.steps in steps]
        if key in sources:
            copies.append((*unique[folder], sources[key]))
        elif saves:
            copies.append((*unique[folder], saves[0]))
        else:
            sources[key] = folder
            longer.setdefault(prefix, []).append((_saves_at(train), folder))
            train_here.add(folder)
    todo = [(c, job) for folder, c, job, *_ in keyed if folder in train_here]
    # recurrent full-history methods cost the most: start them first so the pool ends together
    todo.sort(key=lambda run: get_method(run[1][0]).policy.get("history") != "full"
              or get_method(run[1][0]).policy["observer"] in ("none", "framestack"))
    return todo, copies


def _saves_at(train: Any) -> set[int]:
    """The steps a ``PretrainConfig``'s run will save a checkpoint at, by LeRobot's rule as ``membot train`` uses it."""
    from lerobot.common.train_utils import should_save_checkpoint

    return {step for step in range(1, train.steps + 1) if should_save_checkpoint(step, train.save_freq, train.steps)}


@contextmanager
def _pretrain_bar(runner: JobRunner, todo: list[Run], progress: bool) -> Iterator[Any]:
    """The training steps of ``todo``'s jobs as one bar, read from the runner's counts twice a second; yields the
    counts the jobs report into (None without a bar: under Ray they would take an actor, a process of its own)."""
    bar = tqdm(total=sum(c.train_steps for c, _ in todo), desc=f"pretrain {len(todo)} runs", unit="step",
               disable=not progress)
    done = threading.Event()

    def show_steps() -> None:
        while not done.wait(0.5):
            bar.update(runner.steps.total() - bar.n)

    watcher = threading.Thread(target=show_steps, daemon=True)
    watcher.start()
    finished = False
    try:
        yield runner.steps if progress else None
        finished = True
    finally:
        done.set()
        watcher.join()
        # every job done: the whole bar (Ray's counts arrive throttled, so the last steps may be unsent)
        bar.update((bar.total if finished else max(runner.steps.total(), bar.n)) - bar.n)
        bar.close()


def _log_pretraining(todo: list[Run], backend: str) -> None:
    log.info("pretraining %s (%s backend)",
             [f"{m} ({c.train_steps} steps, seed {c.train_seed})" for c, (m, _) in todo], backend)


def _train_on_pool(todo: list[Run], backend: str, workers: int, ray_address: str | None, progress: bool) -> None:
    _log_pretraining(todo, backend)
    with (job_runner(backend, workers, ray_address, slots=len(todo) if progress else 0) as runner,
          _pretrain_bar(runner, todo, progress) as counts):
        for _ in runner.map(_train_one, [(c, job, i, counts) for i, (c, job) in enumerate(todo)]):
            pass


def finished_training(cfg: EvalDropoutConfig) -> list[str]:
    """The runs of this config that the work folder already holds at ``train_steps`` (``method``, or
    ``method@task`` for a robosuite task): what a resumed invocation's wall time does not cover."""
    checked(cfg)
    return [run_name(m, t) for m, t in train_jobs(cfg) if _training_finished(cfg, m, t)]


def run_name(method: str, task: str | None = None) -> str:
    """A training run's name: ``method`` for the MetaWorld run, ``method@task`` for a robosuite task's (the
    ``checkpoints`` key that names it)."""
    return method if task is None else f"{method}@{task}"


def _training_finished(cfg: EvalDropoutConfig, method: str, task: str | None = None) -> bool:
    """Whether the work folder holds this method's run at ``train_steps``; a run there with other settings, or
    trained further, is an error rather than a result to reuse."""
    from membot.training.pretrain import check_same_run
    from membot.training.train import last_step

    reached = last_step(_run_dir(cfg, method, task))
    if reached:
        check_same_run(_pretrain_config(cfg, method, task))
    return reached >= cfg.train_steps


# ------------------------------------------------------------------------------------------ evaluation
_WORKER: dict[str, Any] = {}


def _eval_cell(args: tuple[EvalDropoutConfig, tuple]) -> dict:
    return eval_cell(*args)


def eval_cell(cfg: EvalDropoutConfig, cell: tuple, trace: list[dict] | None = None) -> dict:
    """One cell's episodes (its row of the cell log); with ``trace``, every step of them is appended there
    (``run_episodes``). Envs and the policy are kept per worker, keyed by what they hold."""
    import torch

    from membot.dropout import DropoutConfig
    from membot.evaluation.rollout import (
        CheckpointPolicy,
        EnvCache,
        ExpertPolicy,
        RobosuiteEnvCache,
        RobosuiteExpertPolicy,
        check_observation_size,
        eval_options,
        run_episodes,
    )

    method, task, mode, p, seed = cell
    torch.set_num_threads(1)
    protocol = get_protocol(cfg.protocol)
    robosuite = task in cfg.robomimic
    # a worker (or the main process, with one worker) may serve several configs: caches are keyed by what they hold
    cache = (_WORKER.setdefault(("robosuite", cfg.robomimic[task], cfg.robosuite_horizon, cfg.robosuite_dropout),
                                RobosuiteEnvCache({task: cfg.robomimic[task]}, cfg.robosuite_horizon,
                                                  cfg.robosuite_dropout)) if robosuite
             else _WORKER.setdefault(("metaworld", protocol.eval_max_steps, json.dumps(cfg.pixel_env)),
                                     EnvCache(protocol.eval_max_steps, **cfg.pixel_env)))
    envs = cache.get(task, min(cfg.num_envs, cfg.episodes))
    policies = _WORKER.setdefault("policies", {})
    path = None if method == EXPERT else str(checkpoint_dir(cfg, method, task if robosuite else None))
    key = (method, task, path, len(envs))
    if key not in policies:
        policies.clear()  # cells arrive grouped by method and task: keep one policy per worker
        if method == EXPERT:
            policies[key] = RobosuiteExpertPolicy(task, envs) if robosuite else ExpertPolicy(task, cfg.expert_aim)
        else:
            policies[key] = CheckpointPolicy.load(path, task, resolve_device(cfg.device))
            check_observation_size(policies[key].policy, envs[0], path, task)
    dropout = DropoutConfig(mode=mode, p=p, mean_outage=cfg.burst_mean_outage)
    # a policy that samples its actions draws them from the cell's own stream, as its masks are: same cell, same run
    torch.manual_seed(protocol.eval_position_seed(seed, cfg.split))
    records = run_episodes(policies[key], envs, list(range(cfg.episodes)),
                           eval_options(protocol, seed, dropout, robosuite=robosuite, split=cfg.split), trace)
    return {**_cell_dict((method, task, mode, p, seed), cfg), "checkpoint": checkpoint_id(path),
            "episodes": [dataclasses.asdict(r) for r in records]}


_CHECKPOINT_IDS: dict[tuple, str | None] = {}


def checkpoint_id(path: str | Path | None) -> str | None:
    """The first 16 hex digits of the sha256 of a checkpoint's weights (None for the expert or a missing one): a
    logged cell counts as finished only for the weights it was evaluated with."""
    if path is None:
        return None
    weights = Path(path) / "model.safetensors"
    if not weights.is_file():
        return None
    stat = weights.stat()
    key = (str(weights.resolve()), stat.st_size, stat.st_mtime_ns)
    if key not in _CHECKPOINT_IDS:
        with open(weights, "rb") as f:
            _CHECKPOINT_IDS[key] = hashlib.file_digest(f, "sha256").hexdigest()[:16]
    return _CHECKPOINT_IDS[key]


def _cell_checkpoint(cfg: EvalDropoutConfig, method: str, task: str) -> str | None:
    if method == EXPERT:
        return None
    return checkpoint_id(checkpoint_dir(cfg, method, task if task in cfg.robomimic else None))


def _cell_key(row: dict) -> tuple:
    # cells logged before splits existed were all on the test split; a pixel run's two camera_dropout settings share
    # one work_dir (its checkpoints), so a cell names its setting, and a robosuite cell its dropout group, except at
    # p = 1.0, where nothing drops in any setting and one cell serves all
    p = round(float(row["p"]), 4)
    return (row["method"], row["task"], row["mode"], p, int(row["seed"]), row.get("split", "test"),
            row.get("camera_dropout", "all") if p < 1.0 else "all",
            row.get("robosuite_dropout", "all") if p < 1.0 else "all")


def _cell_dict(cell: tuple, cfg: EvalDropoutConfig) -> dict:
    return {**dict(zip(("method", "task", "mode", "p", "seed"), cell, strict=True)), "split": cfg.split,
            **({"camera_dropout": cfg.camera_dropout} if cfg.cameras else {}),
            **({"robosuite_dropout": cfg.robosuite_dropout} if cell[1] in cfg.robomimic else {})}


def read_cells(path: Path) -> list[dict]:
    """Finished cells of the log; a line cut short by a crash is ignored (its cell runs again)."""
    rows = []
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return rows


def _finished_cells(cfg: EvalDropoutConfig, rows: list[dict]) -> dict[tuple, dict]:
    """The logged cells that count as finished for this config, by cell key: its episode count, and evaluated with
    the weights its method's checkpoint holds now (a cell logged before a checkpoint was retrained runs again)."""
    return {_cell_key(r): r for r in rows if len(r["episodes"]) == cfg.episodes
            and r.get("checkpoint") == _cell_checkpoint(cfg, r["method"], r["task"])}


def reused_cells(cfg: EvalDropoutConfig) -> int:
    """How many of this config's cells its work folder's log already holds (what an invocation does not run)."""
    finished = _finished_cells(cfg, read_cells(Path(cfg.work_dir) / "cells.jsonl"))
    return sum(_cell_key(_cell_dict(c, cfg)) in finished for c in cfg.run_cells())


def _cell_log(work_dir: Path) -> tuple[Path, list[dict]]:
    """The cell log of a work folder and its rows, the line a crash cut short dropped first (so that appending
    after it is safe)."""
    log_path = work_dir / "cells.jsonl"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    finished = read_cells(log_path)
    if log_path.is_file() and len(finished) != len(log_path.read_text().splitlines()):
        tmp = log_path.with_suffix(".partial")
        tmp.write_text("".join(json.dumps(r) + "\n" for r in finished))
        os.replace(tmp, log_path)
    return log_path, finished


def _sweep_job(job: tuple[str, tuple, int]) -> tuple[str, Any, int]:
    """A pretraining run (``"train"``: its index among the runs), then the runs that copy it (``copy_run``), or a
    cell (``"cell"``: its log row), for the one pool that runs both (``train_and_evaluate_all``); the tag (the run's
    index, or the cell's config's) comes back."""
    kind, args, tag = job
    if kind == "train":
        *run, copies = args
        _train_one(tuple(run))
        _copy_runs(copies)
        return kind, None, tag
    return kind, _eval_cell(args), tag


@dataclass
class SweepPlan:
    """The training that configs need, planned where the jobs run (``_plan_sweep``): the runs to train, in the order
    to start them; the runs that copy one of those once it is written; the run folders made by copying (now or
    then); and each config's ``checkpoints`` as its ``check`` resolved them."""

    todo: list[Run]
    copy_after: dict[Path, list[Copy]]
    copied: list[str]
    checkpoints: list[dict[str, str]]


def _plan_sweep(cfgs: list[EvalDropoutConfig]) -> SweepPlan:
    """``train_and_evaluate_all``'s training plan (``_plan_training``), with the copies whose source is finished
    made now. Under Ray it runs on a worker."""
    todo, copies = _plan_training([(checked(c), job) for c in cfgs for job in train_jobs(c)])
    training = {_run_dir(c, *job) for c, job in todo}
    copy_after: dict[Path, list[Copy]] = {}
    for copy in copies:
        if copy[2] in training:
            copy_after.setdefault(copy[2], []).append(copy)
    _copy_runs([copy for copy in copies if copy[2] not in training])
    return SweepPlan(todo, copy_after, [str(_run_dir(c, *job)) for c, job, _ in copies], [c.checkpoints for c in cfgs])


def train_and_evaluate(cfg: EvalDropoutConfig) -> pd.DataFrame:
    """Train every checkpoint the work folder lacks and run every unfinished cell, on one pool; returns all
    per-episode records of this config's cells (``train_and_evaluate_all`` for one config)."""
    return train_and_evaluate_all([cfg])[0][0]


def train_and_evaluate_all(cfgs: list[EvalDropoutConfig]) -> tuple[list[pd.DataFrame], list[str]]:
    """Train every checkpoint the configs' work folders lack and run every unfinished cell of every config, all on
    one pool; returns each config's per-episode records and the run folders made by copying a twin (``train_runs``).
    A checkpoint's cells start as soon as it is written, so a worker that finishes a short training evaluates while
    a longer one still trains: the same cells, logs and records as training first and evaluating after, config by
    config. With every checkpoint there (or given), it only evaluates. The configs share one backend and workers.
    Under Ray this process only submits jobs and logs cells: the planning runs on a worker (``_plan_sweep``)."""
    pools = {(c.backend, c.workers, c.ray_address) for c in cfgs}
    if len(pools) != 1:
        raise ValueError(f"configs run on one pool, so they must share backend, workers and ray_address: {pools}")
    backend, workers, address = pools.pop()
    plan = run_on_worker(backend, workers, address, _plan_sweep, cfgs)
    for c, resolved in zip(cfgs, plan.checkpoints, strict=True):
        c.checkpoints, c._checked = resolved, True
    todo, copy_after = plan.todo, plan.copy_after
    folders_of = [{job: _run_dir(c, *job) for job in train_jobs(c)} for c in cfgs]
    # run folders whose checkpoints are not written yet: the runs to train and the runs that copy them
    waiting = {_run_dir(c, *job) for c, job in todo} | {_run_dir(c, *job) for copies in copy_after.values()
                                                        for c, job, _ in copies}
    # cells by the run folder they wait for (None: their checkpoint is there now, or given, or the expert acts)
    cells_of: dict[Path | None, list[tuple[int, tuple]]] = {}
    for k, (cfg, folder_of) in enumerate(zip(cfgs, folders_of, strict=True)):
        for c in cfg.run_cells():
            folder = folder_of.get((c[0], c[1] if c[1] in cfg.robomimic else None))
            cells_of.setdefault(folder if folder in waiting else None, []).append((k, c))
    # each work folder's cell log and its rows, read once (configs may share a work folder, so its log)
    logs = dict(_cell_log(work) for work in dict.fromkeys(Path(c.work_dir) for c in cfgs))
    log_of = [Path(c.work_dir) / "cells.jsonl" for c in cfgs]
    done: list[dict[tuple, dict]] = [{} for _ in cfgs]

    def unfinished(cells: list[tuple[int, tuple]]) -> list[tuple[str, tuple, int]]:
        """Cells whose checkpoint is written that their log lacks (a logged cell counts for the weights it used)."""
        jobs = []
        for k in sorted({k for k, _ in cells}):
            keys = {_cell_key(_cell_dict(c, cfgs[k])): c for j, c in cells if j == k}
            done[k].update(_finished_cells(cfgs[k], [r for r in logs[log_of[k]] if _cell_key(r) in keys]))
            jobs += [("cell", (cfgs[k], c), k) for key, c in keys.items() if key not in done[k]]
        return jobs

    copied = plan.copied
    first = unfinished(cells_of.pop(None, []))
    if not todo and not first:
        return [_records(c, d) for c, d in zip(cfgs, done, strict=True)], copied
    progress = cfgs[0].progress
    if todo:
        _log_pretraining(todo, backend)
    slots = len(todo) if progress else 0
    with (job_runner(backend, workers, address, slots=slots) as runner,
          _pretrain_bar(runner, todo, progress) if todo else nullcontext() as counts,
          ExitStack() as files):
        handles = {path: files.enter_context(open(path, "a")) for path in logs}
        cells_bar = tqdm(total=len(first), desc="eval-dropout cells", disable=not progress)

        def then(result: tuple[str, Any, int]) -> list[tuple[str, tuple, int]]:
            kind, _, index = result
            if kind != "train":
                return []
            c, job = todo[index]
            folder = _run_dir(c, *job)
            ready = [folder] + [_run_dir(copy, *copy_job) for copy, copy_job, _ in copy_after.get(folder, [])]
            waiting.difference_update(ready)
            more = unfinished([cell for f in ready for cell in cells_of.pop(f, [])])
            cells_bar.total += len(more)
            cells_bar.refresh()
            return more

        trains = [("train", (c, job, i, counts, copy_after.get(_run_dir(c, *job), [])), i)
                  for i, (c, job) in enumerate(todo)]
        for kind, value, k in runner.map_then(_sweep_job, trains + first, then):
            if kind == "cell":
                handle = handles[log_of[k]]
                handle.write(json.dumps(value) + "\n")
                handle.flush()
                done[k][_cell_key(value)] = value
                cells_bar.update()
        cells_bar.close()
    return [_records(c, d) for c, d in zip(cfgs, done, strict=True)], copied


def _records(cfg: EvalDropoutConfig, done: dict[tuple, dict]) -> pd.DataFrame:
    """Every per-episode record of the config's cells, from the finished cells by key."""
    rows = []
    for c in cfg.cells():
        cell = done[_cell_key(_cell_dict(cfg.source_cell(c), cfg))]
        rows += [{"method": cell["method"], "task": cell["task"], "mode": c[2], "p": cell["p"],
                  "seed": cell["seed"], **e} for e in cell["episodes"]]
    return pd.DataFrame(rows)


# ------------------------------------------------------------------------------------------ outputs
def write_outputs(cfg: EvalDropoutConfig, records: pd.DataFrame, machine: dict, command: str,
                  timing: dict | None = None) -> Path:
    """Everything lands in a staging folder first and replaces ``output_dir`` only when complete."""
    import shutil

    from membot.data.writing import staging_dir, write_text_atomic
    from membot.evaluation.report import (
        intervals_markdown,
        method_table,
        paper_comparison,
        plot_success,
        plot_sweep,
        summarize,
        tables_markdown,
    )

    out = Path(cfg.output_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = staging_dir(out)
    try:
        summary = summarize(records)
        records.to_csv(stage / "episodes.csv", index=False)
        summary.to_csv(stage / "summary.csv", index=False)
        meta = {"command": command, "scale": cfg.scale(), "machine": machine, **(timing or {}),
                "selection": cfg.selection_note,
                "metrics": "success (%) and return per seed, then mean/std over seeds; degradation and retention "
                           "per seed against p=1.0 (docs/protocol.md)",
                "summary": json.loads(summary.to_json(orient="records"))}
        (stage / "summary.json").write_text(json.dumps(meta, indent=1) + "\n")
        base = get_protocol(cfg.protocol).eval_position_seed(0, cfg.split)
        header = (f"# eval-dropout, {cfg.protocol} protocol, preset `{cfg.preset}`, {cfg.split} split\n\n"
                  f"Split: {cfg.split} (positions and masks of MT1(task, seed={base} + s)); "
                  f"{cfg.selection_note}.\n\n"
                  f"Command: `{command}`. Scale: {len(cfg.seeds)} seeds x {cfg.episodes} episodes per cell, "
                  + (f"{cfg.train_steps} pretraining steps (batch {cfg.batch_size}, full-history batch "
                     f"{cfg._full_history_batch_size()}, lr {cfg.lr:g}"
                     + "".join(f", {k} = {v}" for k, v in cfg.policy_overrides.items()) + "), "
                     if train_jobs(cfg) else "no pretraining here (every method acts a given checkpoint), ")
                  + f"burst L = {cfg.burst_mean_outage}. "
                  + (f"Given checkpoints (trained elsewhere, not by these settings): {sorted(cfg.checkpoints)}. "
                     if cfg.checkpoints else "")
                  + (f"Pixels: cameras {cfg.cameras} at {cfg.image_size}x{cfg.image_size}, state `{cfg.state}`, "
                     f"outages hide {'each camera on its own (the state stays)' if cfg.camera_dropout == 'cameras'
                                     else 'every sensor together'}; methods train with a mask per sensor. "
                     if cfg.cameras else "")
                  + _robosuite_pixels_note(cfg)
                  + f"Machine: {machine.get('cpu')}, {machine.get('cores')} cores."
                  + (f" Wall time: {timing['wall_time_s'] / 60:.1f} min" if timing else "")
                  + (f" ({timing['wall_time_covers']})" if timing and "wall_time_covers" in timing else "")
                  + ("." if timing else "") + "\n")
        for name, text in tables_markdown(summary, header).items():
            (stage / name).write_text(text)
        (stage / "table_intervals.md").write_text(f"{header}\n{intervals_markdown(records)}")
        # the paper's rows are state policies: a pixel run is another protocol and gets no comparison
        comparison = None if cfg.cameras else paper_comparison(summary, header)
        if comparison:
            (stage / "comparison_paper.md").write_text(comparison)
        plot_sweep(summary, stage, f"{cfg.protocol} protocol ({cfg.preset})")
        plot_success(records, stage, f"{cfg.protocol} protocol ({cfg.preset})")
        for method, task in train_jobs(cfg):  # checkpoints trained here carry their table (model cards show it)
            ckpt = checkpoint_dir(cfg, method, task)
            if ckpt.is_dir():
                write_text_atomic(ckpt / "eval_dropout.md", method_table(summary, method, header))
        if out.exists():
            shutil.rmtree(out)
        os.replace(stage, out)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return out


def _robosuite_pixels_note(cfg: EvalDropoutConfig) -> str:
    """What a robosuite run's pixel envs render, for the result files' header ('' for state datasets)."""
    if not cfg.robomimic:
        return ""
    from membot.envs.robosuite import dataset_cameras

    parts = []
    for task, root in cfg.robomimic.items():
        cameras, size = dataset_cameras(root)
        if cameras:
            parts.append(f"{task} cameras {cameras} at {size}x{size}")
    if not parts:
        return ""
    hides = {"cameras": "each camera on its own (the state stays)"}.get(cfg.robosuite_dropout, "every sensor together")
    return (f"Pixels (robosuite): {'; '.join(parts)}, rendered by robosuite as recorded; outages hide {hides}; "
            "methods train with a mask per sensor. ")


def prepare(cfgs: list[EvalDropoutConfig]) -> list[tuple[EvalDropoutConfig, bool, list[str]]]:
    """A pipeline's first step, where the jobs run (``run_on_worker``): for each config, itself checked, whether
    its MetaWorld dataset is still to collect (an existing one is checked against the run, once for configs that
    ask the same of it), and the runs its work folder holds finished (``finished_training``)."""
    seen: set[tuple] = set()
    return [_prepare(c, seen) for c in cfgs]


def _prepare(cfg: EvalDropoutConfig, seen: set[tuple]) -> tuple[EvalDropoutConfig, bool, list[str]]:
    checked(cfg)
    missing = False
    if any(t is None for _, t in train_jobs(cfg)):
        from membot.data.writing import default_root

        root = Path(cfg.dataset_root) if cfg.dataset_root else default_root(cfg.dataset_repo_id)
        missing = not (root / "meta" / "info.json").is_file()
        asks = (cfg.dataset_repo_id, str(root), tuple(cfg.metaworld_tasks), tuple(cfg.cameras), cfg.image_size,
                cfg.state, cfg.expert_aim)  # what ensure_dataset checks an existing dataset against
        if not missing and asks not in seen:
            ensure_dataset(cfg)
            seen.add(asks)
    return cfg, missing, finished_training(cfg)


def jobs_machine(cfg: EvalDropoutConfig) -> tuple[dict, str]:
    """The machine and the device the jobs ran on (``membot.machine.machine``, ``resolve_device``), read where
    they run (``run_on_worker``)."""
    from membot.machine import machine

    return machine(), resolve_device(cfg.device)


def run_eval_dropout(cfg: EvalDropoutConfig, command: str | None = None) -> Path:
    """The whole pipeline; ``command`` is the command line recorded in the outputs. Under Ray this process reads
    and writes the work folder's logs and the outputs; whatever needs torch, LeRobot or MetaWorld runs on workers."""
    command = command or f"membot eval-dropout --preset={cfg.preset} --protocol={cfg.protocol}"
    start = time.perf_counter()
    pool = (cfg.backend, cfg.workers, cfg.ray_address)
    with backend_session(*pool):  # one Ray start for the whole run
        [(cfg, missing, reused)] = run_on_worker(*pool, prepare, [cfg])
        if missing:  # collection forks a pool of its own: here, not in a Ray worker
            ensure_dataset(cfg)
        cells_before = reused_cells(cfg)
        records = train_and_evaluate(cfg)
        machine, device = run_on_worker(*pool, jobs_machine, cfg)
    # wall time of this invocation; a run that reused checkpoints or cells says so, since its time covers less
    timing = {"wall_time_s": round(time.perf_counter() - start, 1), "reused_checkpoints": reused,
              "reused_cells": cells_before, "backend": cfg.backend, "workers": cfg.workers, "device": device}
    return write_outputs(cfg, records, machine, command, timing)
