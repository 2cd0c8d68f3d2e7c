"""What one ``membot eval-dropout`` run is: the presets that set its scale, and ``EvalDropoutConfig`` with its
checks. It imports none of torch, LeRobot or MetaWorld at load time, so a Ray driver can build and log configs;
the checks that need them live in ``EvalDropoutConfig.check`` and run where the jobs do (``checked``)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from membot.evaluation.methods import EXPERT, OBSERVER_PREFIX, get_method
from membot.parallel import DEFAULT_WORKERS, check_backend
from membot.paths import default_repo_id
from membot.protocols import (
    METAWORLD_TASKS,
    OBS_PROB_GRID,
    PAPER_TASKS,
    SPLITS,
    TRAIN_SEED,
    check_aim,
    get_protocol,
)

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
    # names from membot.evaluation.methods.METHODS, 'expert', membot_observer_<observer> or lerobot_<type> (get_method)
    methods: list[str] | None = None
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
    # demos per task: collected when the dataset is missing (default: the preset's); an existing dataset (any LeRobot
    # one, counted from its metadata) must hold as many of each task, or, left unset, gives its own count to the run
    demo_episodes: int | None = None
    # default local/metaworld_<protocol> (demo, small: local/membot_<preset>_...); MetaWorld tasks beyond the
    # preset's add their names (tasks_key) to it, to output_dir (then under outputs/) and to work_dir
    dataset_repo_id: str | None = None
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
        default_tasks = PAPER_TASKS if self.protocol == "paper" and self.preset in ("cpu", "full") else preset.tasks
        if self.tasks is None:
            self.tasks = list(default_tasks)
        self.methods = list(self.methods if self.methods is not None else preset.methods)
        self.modes = list(self.modes if self.modes is not None else (EVAL_MODES if preset.burst_probs else ("iid",)))
        self.obs_probs = [float(p) for p in (self.obs_probs if self.obs_probs is not None else preset.iid_probs)]
        self.burst_obs_probs = [float(p) for p in (self.burst_obs_probs if self.burst_obs_probs is not None
                                                    else preset.burst_probs or preset.iid_probs)]
        self.seeds = list(self.seeds if self.seeds is not None else preset.seeds)
        # unset, an existing dataset's own demos per task are what the run records (ensure_dataset)
        self._demo_episodes_given = self.demo_episodes is not None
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
        # MetaWorld tasks beyond the preset's get folders of their own (named by the tasks): the preset's dataset
        # lacks their demos, its checkpoints never saw them, and results/ holds committed runs only
        own = tasks_key(self.metaworld_tasks) if not set(self.metaworld_tasks) <= set(default_tasks) else ""
        self.dataset_repo_id = self.dataset_repo_id or default_repo_id(self.protocol, self.preset if small else None,
                                                                       self.expert_aim) + own
        suffix = "" if self.split == "test" else f"_{self.split}"  # validation runs never land in results/
        benchmark = "robomimic" if not self.metaworld_tasks else "pixels" if self.cameras else self.protocol
        setting = f"_{self.camera_dropout}" if self.camera_dropout != "all" else ""  # pixel runs: one folder each
        self.output_dir = self.output_dir or str(
            Path("outputs" if small or suffix or own else "results") / "eval_dropout"
            / f"{benchmark}{setting}{suffix}{own}")
        self.work_dir = self.work_dir or str(Path("outputs") / "eval_dropout" / benchmark / f"{self.preset}{own}")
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
        for m in self.methods:
            observer = get_method(m).policy["observer"] if m.startswith(OBSERVER_PREFIX) else None
            if observer is not None:
                from lerobot_policy_membot.observers import known_observers

                if observer not in known_observers():
                    raise ValueError(f"method {m!r}: no observer {observer!r} is registered; registered: "
                                     f"{sorted(known_observers())} (another package adds its own under the "
                                     "'membot.observers' entry points)")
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


def tasks_key(tasks: list[str]) -> str:
    """What the default dataset and folders of a run on its own MetaWorld tasks end with: the sorted names without
    their version, or a digest of them where the names would make a long folder name."""
    names = "_".join(sorted(t.removesuffix("-v3") for t in tasks))
    return f"_{names}" if len(names) <= 48 else f"_tasks-{hashlib.sha1(names.encode()).hexdigest()[:10]}"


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
