"""Robomimic HDF5 demonstrations <-> LeRobot v3.0 datasets.

* ``convert_robomimic``: a robomimic file (``data/demo_N/{actions, rewards, dones, states, obs/*}``) into a
  LeRobot dataset: ``observation.state`` = the chosen low-dim keys concatenated in order, one
  ``observation.images.<camera>`` per image key, ``action``, ``next.reward``, ``next.done``, ``next.success``
  (reward >= 1: robomimic's sparse task reward), task = env name, 20 fps. ``env_args``, the key layout, each
  episode's demo name and ``model_file``, and the recorder's ``action_noise`` (None for files from elsewhere) go
  into ``meta/robomimic.json``, so the env can be rebuilt from the dataset alone
  (``membot.envs.robosuite.env_from_dataset``) and a noisy recording is known as one.
* ``record_robomimic``: scripted-expert demos written in robomimic's exact schema (states, actions,
  rewards, dones, obs, next_obs, env_args, model_file, mask/train and mask/valid).
* ``download_robomimic``: the real files from the Hub dataset ``amandlek/robomimic`` (v1.5 paths).

Every input problem is a ``RobomimicFormatError`` naming the file, demo and key; nothing is left at the
output root after a failure (``staged_root``).
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from membot.data.writing import (
    default_root,
    episode_writes,
    interrupt_between_episodes,
    staged_root,
    write_json_atomic,
)
from membot.envs.robosuite import (
    ROBOMIMIC_META,
    make_with_cameras,
    quaternion_starts,
    reseed,
    robosuite_kwargs,
    upright,
)
from membot.rotations import check_rotations, moved_index, replace_quaternions

FPS = 20
DEFAULT_LOW_DIM_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")
TWO_ARM_KEYS = ("robot1_eef_pos", "robot1_eef_quat", "robot1_gripper_qpos")
HUB_REPO = "amandlek/robomimic"
HUB_TASKS = ("lift", "can", "square", "transport", "tool_hang")


class RobomimicFormatError(ValueError):
    """A robomimic file that cannot be converted; the message names the file, demo and key."""


def default_obs_keys(demo_obs_keys: set[str]) -> list[str]:
    """robomimic's default low-dim keys, plus the second arm's for two-arm tasks (Transport)."""
    keys = list(DEFAULT_LOW_DIM_KEYS)
    if any(k.startswith("robot1_") for k in demo_obs_keys):
        keys = keys[:3] + list(TWO_ARM_KEYS) + keys[3:]
    return keys


def _demo_sort_key(name: str) -> tuple[int, str]:
    tail = name.rsplit("_", 1)[-1]
    return (int(tail), name) if tail.isdigit() else (1 << 30, name)


@dataclass
class ConvertRobomimicConfig:
    """``membot convert robomimic``: one robomimic HDF5 file -> one LeRobot dataset."""

    file: str = ""
    repo_id: str | None = None  # None: local/robomimic_<env name>
    root: str | None = None  # None: $HF_LEROBOT_HOME/<repo_id>
    obs_keys: list[str] | None = None  # low-dim keys for observation.state, in order; None: robomimic's default
    image_keys: list[str] | None = None  # None: every uint8 HxWx3 obs key present
    filter_key: str | None = None  # mask/<filter_key> selects demos (e.g. train, valid, 20_percent)
    # orientations in observation.state: quat (robomimic's x y z w, as the file has them) | matrix (each quaternion
    # as its rotation matrix's first two columns, the same for q and -q; membot.rotations). The env rebuilt from
    # the dataset writes them the same way
    rotations: str = "quat"
    overwrite: bool = False
    progress: bool = True
    push: bool = False  # push to the Hub as repo_id once complete
    private: bool = False


# ------------------------------------------------------------------------------------------ validation
def _open(path: Path):
    import h5py

    if not path.is_file():
        raise FileNotFoundError(f"robomimic file {path} does not exist")
    try:
        return h5py.File(path, "r")
    except OSError as e:
        raise RobomimicFormatError(f"{path} is not an HDF5 file ({e})") from e


def _check_demo(path: Path, name: str, demo, obs_keys: list[str], image_keys: list[str]) -> int:
    where = f"{path}: data/{name}"
    for key in ("actions", "rewards", "dones"):
        if key not in demo:
            raise RobomimicFormatError(f"{where} has no '{key}'")
    if "obs" not in demo:
        raise RobomimicFormatError(f"{where} has no 'obs' group")
    n = demo["actions"].shape[0]
    if n == 0:
        raise RobomimicFormatError(f"{where} is empty (0 steps)")
    actions = demo["actions"][()]
    if actions.ndim != 2:
        raise RobomimicFormatError(f"{where}/actions has shape {actions.shape}, expected (T, action_dim)")
    if not np.issubdtype(actions.dtype, np.floating):
        raise RobomimicFormatError(f"{where}/actions has dtype {actions.dtype}, expected a float type")
    if not np.isfinite(actions).all():
        raise RobomimicFormatError(f"{where}/actions holds NaN or inf")
    if np.abs(actions).max() > 1.0 + 1e-6:
        raise RobomimicFormatError(f"{where}/actions leave [-1, 1] (max |a| = {np.abs(actions).max():.3f})")
    for key in ("rewards", "dones"):
        if demo[key].shape[0] != n:
            raise RobomimicFormatError(f"{where}/{key} has {demo[key].shape[0]} steps, actions have {n}")
    if not np.isfinite(demo["rewards"][()]).all():
        raise RobomimicFormatError(f"{where}/rewards holds NaN or inf")
    for key in obs_keys + image_keys:
        if key not in demo["obs"]:
            raise RobomimicFormatError(f"{where}/obs has no key {key!r}; it has {sorted(demo['obs'])}")
        arr = demo["obs"][key]
        if arr.shape[0] != n:
            raise RobomimicFormatError(f"{where}/obs/{key} has {arr.shape[0]} steps, actions have {n}")
    for key in obs_keys:
        arr = demo["obs"][key][()]
        if not np.issubdtype(arr.dtype, np.number) or arr.dtype == np.uint8:
            raise RobomimicFormatError(f"{where}/obs/{key} has dtype {arr.dtype}, expected a float type")
        if not np.isfinite(arr).all():
            raise RobomimicFormatError(f"{where}/obs/{key} holds NaN or inf")
    for key in image_keys:
        arr = demo["obs"][key]
        if arr.dtype != np.uint8 or arr.ndim != 4 or arr.shape[-1] != 3:
            raise RobomimicFormatError(f"{where}/obs/{key} is {arr.dtype}{arr.shape}, expected uint8 (T, H, W, 3)")
    return n


def inspect_file(path: Path, filter_key: str | None, obs_keys: list[str] | None,
                 image_keys: list[str] | None) -> dict[str, Any]:
    """Validate a file; returns env_args, demo names, key layout and dims. Raises RobomimicFormatError."""
    with _open(path) as f:
        if "data" not in f:
            raise RobomimicFormatError(f"{path} has no 'data' group: not a robomimic file")
        data = f["data"]
        try:
            env_args = json.loads(data.attrs["env_args"])
        except KeyError as e:
            raise RobomimicFormatError(f"{path}: data has no 'env_args' attribute") from e
        demos = sorted((k for k in data if k.startswith("demo")), key=_demo_sort_key)
        if filter_key is not None:
            if "mask" not in f or filter_key not in f["mask"]:
                have = sorted(f["mask"]) if "mask" in f else []
                raise RobomimicFormatError(f"{path} has no filter key mask/{filter_key}; it has {have}")
            chosen = {x.decode() if isinstance(x, bytes) else str(x) for x in f["mask"][filter_key][()]}
            missing = sorted(chosen - set(demos))
            if missing:
                raise RobomimicFormatError(f"{path}: mask/{filter_key} names demos not in data: {missing[:5]}")
            demos = [d for d in demos if d in chosen]
        if not demos:
            raise RobomimicFormatError(f"{path}: no demos to convert (filter key {filter_key!r})")
        first = data[demos[0]]
        if "obs" not in first:
            raise RobomimicFormatError(f"{path}: data/{demos[0]} has no 'obs' group")
        present = set(first["obs"])
        keys = list(obs_keys) if obs_keys else default_obs_keys(present)
        images = list(image_keys) if image_keys is not None else sorted(
            k for k in present if first["obs"][k].dtype == np.uint8 and first["obs"][k].ndim == 4)
        lengths = [_check_demo(path, d, data[d], keys, images) for d in demos]
        dims = {k: int(np.prod(first["obs"][k].shape[1:])) for k in keys}
        action_dim = int(first["actions"].shape[1])
        for d in demos[1:]:
            for k in keys:
                if int(np.prod(data[d]["obs"][k].shape[1:])) != dims[k]:
                    raise RobomimicFormatError(f"{path}: data/{d}/obs/{k} has shape {data[d]['obs'][k].shape[1:]}, "
                                               f"data/{demos[0]} has {first['obs'][k].shape[1:]}")
            if data[d]["actions"].shape[1] != action_dim:
                raise RobomimicFormatError(f"{path}: data/{d}/actions has dim {data[d]['actions'].shape[1]}, "
                                           f"expected {action_dim}")
        image_shapes = {k: tuple(int(x) for x in first["obs"][k].shape[1:]) for k in images}
        # the recorder's DART-style noise (membot record robosuite --action_noise); files from elsewhere have none
        action_noise = float(data.attrs["action_noise"]) if "action_noise" in data.attrs else None
    layout, start = [], 0
    for k in keys:
        layout.append({"key": k, "start": start, "end": start + dims[k]})
        start += dims[k]
    return {"env_args": env_args, "demos": demos, "lengths": lengths, "obs_keys": keys, "layout": layout,
            "state_dim": start, "action_dim": action_dim, "image_keys": images, "image_shapes": image_shapes,
            "action_noise": action_noise}


# ------------------------------------------------------------------------------------------ conversion
def features(info: dict[str, Any]) -> dict[str, dict]:
    names = [f"{x['key']}_{i}" for x in info["layout"] for i in range(x["end"] - x["start"])]
    feats = {
        "observation.state": {"dtype": "float32", "shape": (info["state_dim"],), "names": names},
        "action": {"dtype": "float32", "shape": (info["action_dim"],), "names": None},
        "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
        "next.done": {"dtype": "bool", "shape": (1,), "names": None},
    }
    for k, shape in info["image_shapes"].items():
        feats[f"observation.images.{k.removesuffix('_image')}"] = {
            "dtype": "image", "shape": shape, "names": ["height", "width", "channels"]}
    return feats


def convert_robomimic(cfg: ConvertRobomimicConfig) -> Path:
    """Convert ``cfg.file``; returns the dataset root."""
    import h5py
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm.auto import tqdm

    path = Path(cfg.file).expanduser()
    check_rotations(cfg.rotations)
    info = inspect_file(path, cfg.filter_key, cfg.obs_keys, cfg.image_keys)
    quaternions = matrix_rotations(info) if cfg.rotations == "matrix" else []
    env_name = info["env_args"].get("env_name", "robomimic")
    repo_id = cfg.repo_id or f"local/robomimic_{env_name.lower()}"
    root = Path(cfg.root).expanduser() if cfg.root else default_root(repo_id)
    feats = features(info)
    model_files = {}
    with staged_root(root, overwrite=cfg.overwrite) as build, episode_writes(feats), h5py.File(path, "r") as f, \
            interrupt_between_episodes() as interrupted:
        ds = LeRobotDataset.create(repo_id=repo_id, root=build, fps=FPS, features=feats, use_videos=False,
                                   robot_type=str(info["env_args"].get("env_kwargs", {}).get("robots", "robosuite")))
        try:
            for e, name in enumerate(tqdm(info["demos"], desc=f"convert {path.name}", disable=not cfg.progress)):
                demo = f["data"][name]
                state = np.concatenate([demo["obs"][k][()].reshape(len(demo["actions"]), -1)
                                        for k in info["obs_keys"]], axis=1).astype(np.float32)
                if quaternions:
                    state = replace_quaternions(state, quaternions)
                actions = demo["actions"][()].astype(np.float32)
                rewards = demo["rewards"][()].astype(np.float32)
                dones = demo["dones"][()].astype(bool)
                images = {k: demo["obs"][k][()] for k in info["image_keys"]}
                for t in range(len(actions)):
                    frame = {"observation.state": state[t], "action": actions[t], "next.reward": rewards[t:t + 1],
                             "next.success": rewards[t:t + 1] >= 1.0, "next.done": dones[t:t + 1], "task": env_name}
                    for k, arr in images.items():
                        frame[f"observation.images.{k.removesuffix('_image')}"] = arr[t]
                    ds.add_frame(frame)
                ds.save_episode()
                if "model_file" in demo.attrs:
                    model_files[str(e)] = demo.attrs["model_file"]
                if interrupted.is_set():
                    raise KeyboardInterrupt("conversion interrupted")
        finally:
            ds.finalize()
        write_json_atomic(build / ROBOMIMIC_META, {
            "source_file": path.name, "filter_key": cfg.filter_key, "env_args": info["env_args"],
            "obs_keys": info["obs_keys"], "layout": info["layout"], "image_keys": info["image_keys"],
            "demos": info["demos"], "model_files": model_files, "fps": FPS,
            "action_noise": info["action_noise"], "rotations": cfg.rotations, "quaternion_starts": quaternions})
    return root


def matrix_rotations(info: dict[str, Any]) -> list[int]:
    """For ``rotations=matrix``: the quaternions' starts in the file's flat state (located from its env), with
    ``info``'s layout and state size moved to the matrix state in place."""
    dims = {x["key"]: x["end"] - x["start"] for x in info["layout"]}
    starts = quaternion_starts(info["env_args"], info["obs_keys"], dims)
    if not starts:
        raise RobomimicFormatError(f"rotations=matrix: the keys {info['obs_keys']} hold no quaternions")
    info["layout"] = [{"key": x["key"], "start": moved_index(x["start"], starts),
                       "end": moved_index(x["end"], starts)} for x in info["layout"]]
    info["state_dim"] = moved_index(info["state_dim"], starts)
    return starts


# ------------------------------------------------------------------------------------------ recording
@dataclass
class RecordRobomimicConfig:
    """``membot record robosuite``: scripted-expert demos into a robomimic-format HDF5 file."""

    env_name: str = "Lift"  # Lift | PickPlaceCan | NutAssemblySquare
    episodes: int = 50
    output: str = "outputs/robomimic/lift_scripted.hdf5"
    seed: int = 0
    max_steps: int = 400
    valid_fraction: float = 0.1  # mask/valid gets this share of the successful demos, mask/train the rest
    keep_failures: bool = False  # robomimic PH data holds successes only
    progress: bool = True
    extra_obs_keys: list[str] = field(default_factory=list)
    # robosuite cameras to render into each step (e.g. [agentview, robot0_eye_in_hand]) as robomimic's
    # obs/<camera>_image keys (upright, uint8); empty: low-dim only
    cameras: list[str] = field(default_factory=list)
    image_size: int = 84  # square images, pixels a side
    workers: int = 1  # processes recording episodes side by side; the file does not depend on it
    # DART-style demos: the env executes the expert's command plus Gaussian noise of this std on the dims the expert
    # steers (position and yaw; not tilt, which it never corrects, nor the gripper), the file keeps the clean command
    # as the action, so the demos show the expert recovering from the drift a learned policy makes; 0: none
    action_noise: float = 0.0


def record_robomimic(cfg: RecordRobomimicConfig) -> dict[str, Any]:
    """Run the scripted expert, write the file atomically; returns success statistics. Episodes run in
    ``cfg.workers`` processes, each with its own env; they are written in episode order, so the file is the same for
    any number of workers."""
    import h5py
    from tqdm.auto import tqdm

    from membot.experts.robosuite import EXPERTS
    from membot.parallel import in_index_order, job_runner

    if cfg.env_name not in EXPERTS:
        raise ValueError(f"no scripted expert for {cfg.env_name!r}; there are {sorted(EXPERTS)}")
    if cfg.cameras and cfg.image_size < 8:
        raise ValueError(f"image_size={cfg.image_size} must be >= 8 pixels")
    if cfg.workers < 1:
        raise ValueError(f"workers={cfg.workers} must be >= 1")
    if not 0.0 <= cfg.action_noise <= 1.0:
        raise ValueError(f"action_noise={cfg.action_noise} must be in [0, 1] (the controller's input box)")
    env_args = recording_env_args(cfg)
    out = Path(cfg.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    kept, successes, lengths = [], 0, []
    try:
        with h5py.File(tmp, "w") as f, job_runner("process", min(cfg.workers, cfg.episodes)) as runner:
            data = f.create_group("data")
            total = 0
            jobs = runner.map(_record_episode, [(cfg, ep) for ep in range(cfg.episodes)])
            finished = ((ep, (rec, success, length)) for ep, rec, success, length in
                        tqdm(jobs, total=cfg.episodes, desc=f"record {cfg.env_name}", disable=not cfg.progress))
            for _, (rec, success, length) in in_index_order(finished):
                successes += success
                lengths.append(length)
                if rec is None:
                    continue
                name = f"demo_{len(kept)}"
                _write_demo(data.create_group(name), rec)
                kept.append(name)
                total += length
            data.attrs["total"] = total
            data.attrs["env_args"] = json.dumps(env_args)
            data.attrs["action_noise"] = cfg.action_noise
            n_valid = int(round(cfg.valid_fraction * len(kept)))
            mask = f.create_group("mask")
            mask.create_dataset("valid", data=np.array(kept[len(kept) - n_valid:], dtype="S"))
            mask.create_dataset("train", data=np.array(kept[: len(kept) - n_valid], dtype="S"))
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
        close_recording_envs()
    return {"env_name": cfg.env_name, "episodes": cfg.episodes, "successes": successes,
            "success_rate": successes / cfg.episodes, "mean_length": float(np.mean(lengths)),
            "demos_written": len(kept), "file": str(out)}


def recording_env_args(cfg: RecordRobomimicConfig) -> dict[str, Any]:
    """The ``env_args`` a recording writes (robomimic's layout): what an evaluation rebuilds the env from."""
    import robosuite

    controller = robosuite.load_composite_controller_config(robot="Panda")
    env_args = {"env_name": cfg.env_name, "env_version": robosuite.__version__, "type": 1,
                "env_kwargs": {"robots": ["Panda"], "controller_configs": controller, "control_freq": FPS,
                               "reward_shaping": False, "use_object_obs": True, "horizon": cfg.max_steps}}
    if cfg.cameras:
        env_args["env_kwargs"].update(camera_names=list(cfg.cameras), camera_heights=cfg.image_size,
                                      camera_widths=cfg.image_size)
    return env_args


NOISY_DIMS = [0, 1, 2, 5]  # OSC_POSE inputs the scripted experts steer: x, y, z and the turn about the vertical
_RECORDING_ENVS: dict[tuple, Any] = {}  # one env per process and recording setting, built on its first episode


def _recording_env(cfg: RecordRobomimicConfig) -> Any:
    key = (cfg.env_name, cfg.seed, cfg.max_steps, tuple(cfg.cameras), cfg.image_size)
    if key not in _RECORDING_ENVS:
        env_args = recording_env_args(cfg)
        kwargs = robosuite_kwargs(env_args, seed=cfg.seed)  # the state env an evaluation rebuilds: no rendering
        if cfg.cameras:
            kwargs.update(has_offscreen_renderer=True, use_camera_obs=True, camera_names=list(cfg.cameras),
                          camera_heights=cfg.image_size, camera_widths=cfg.image_size)
        _RECORDING_ENVS[key] = make_with_cameras(cfg.env_name, kwargs, env_args)
    return _RECORDING_ENVS[key]


def close_recording_envs() -> None:
    """Close the envs this process built for recording (pool workers' envs go with their processes)."""
    while _RECORDING_ENVS:
        _RECORDING_ENVS.popitem()[1].close()


def _record_episode(job: tuple[RecordRobomimicConfig, int]) -> tuple[int, dict[str, Any] | None, bool, int]:
    """One expert episode, seeded by its index: (index, its record or None for a failure not kept, success, steps)."""
    from membot.experts.robosuite import EXPERTS

    cfg, ep = job
    env = _recording_env(cfg)
    reseed(env, cfg.seed * 100_003 + ep)
    obs = env.reset()
    expert = EXPERTS[cfg.env_name](env)
    noise = np.random.default_rng([cfg.seed, ep])
    rec: dict[str, Any] = {"states": [], "actions": [], "rewards": [], "dones": [], "obs": [], "next_obs": [],
                           "model_file": env.sim.model.get_xml()}
    success = False
    for _ in range(cfg.max_steps):
        rec["states"].append(env.sim.get_state().flatten())
        rec["obs"].append(_robomimic_obs(obs))
        action = expert.act()
        executed = action.copy()
        if cfg.action_noise > 0:
            executed[NOISY_DIMS] = np.clip(executed[NOISY_DIMS] + noise.normal(0.0, cfg.action_noise, len(NOISY_DIMS)),
                                           -1.0, 1.0)
        obs, _, _, _ = env.step(executed)
        success = bool(env._check_success())
        rec["actions"].append(action)
        rec["rewards"].append(float(success))
        rec["dones"].append(int(success))
        rec["next_obs"].append(_robomimic_obs(obs))
        if success:
            break
    length = len(rec["actions"])
    return ep, (rec if success or cfg.keep_failures else None), success, length


def _write_demo(g: Any, rec: dict[str, Any]) -> None:
    """One episode's record as a robomimic ``data/demo_<i>`` group."""
    g.attrs["num_samples"] = len(rec["actions"])
    g.attrs["model_file"] = rec["model_file"]
    g.create_dataset("states", data=np.asarray(rec["states"]))
    g.create_dataset("actions", data=np.asarray(rec["actions"], dtype=np.float64))
    g.create_dataset("rewards", data=np.asarray(rec["rewards"], dtype=np.float64))
    g.create_dataset("dones", data=np.asarray(rec["dones"], dtype=np.int64))
    for group in ("obs", "next_obs"):
        og = g.create_group(group)
        for key in rec[group][0]:
            og.create_dataset(key, data=np.stack([o[key] for o in rec[group]]))


def _robomimic_obs(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """robosuite's observation dict under robomimic's key names (object-state -> object), camera images upright
    (robosuite renders them bottom-up, OpenGL's convention)."""
    out = {k: np.asarray(v) for k, v in obs.items() if k.startswith("robot") and not k.endswith(("proprio-state",
                                                                                                   "_image"))}
    out["object"] = np.asarray(obs["object-state"])
    for key, image in obs.items():
        if key.endswith("_image"):
            out[key] = upright(image)
    return out


# ------------------------------------------------------------------------------------------ download
@dataclass
class DownloadRobomimicConfig:
    """``membot download robomimic``: a robomimic v1.5 file from the Hub dataset amandlek/robomimic."""

    task: str = "lift"  # lift | can | square | transport | tool_hang
    dataset_type: str = "ph"  # ph | mh | mg
    hdf5_type: str = "low_dim"  # low_dim | image
    output_dir: str = "outputs/robomimic"


def hub_path(task: str, dataset_type: str, hdf5_type: str) -> str:
    if task not in HUB_TASKS:
        raise ValueError(f"task={task!r} must be one of {HUB_TASKS}")
    return f"v1.5/{task}/{dataset_type}/{hdf5_type}_v15.hdf5"


def download_robomimic(cfg: DownloadRobomimicConfig) -> Path:
    from huggingface_hub import hf_hub_download
    from huggingface_hub.errors import EntryNotFoundError, LocalEntryNotFoundError, OfflineModeIsEnabled

    filename = hub_path(cfg.task, cfg.dataset_type, cfg.hdf5_type)
    try:
        return Path(hf_hub_download(HUB_REPO, filename, repo_type="dataset", local_dir=cfg.output_dir))
    except (LocalEntryNotFoundError, OfflineModeIsEnabled) as e:
        raise FileNotFoundError(f"cannot download {HUB_REPO}/{filename}: the Hub is unreachable or offline mode is "
                                "on, and the file is not cached; download it where the Hub is reachable and pass "
                                "its path to `membot convert robomimic`") from e
    except EntryNotFoundError as e:
        raise FileNotFoundError(f"{HUB_REPO} has no file {filename}") from e
