"""robosuite 1.5 environments rebuilt from robomimic ``env_args``, with the converter's observation layout.

``env_args`` (``data`` attrs of a robomimic file, copied into the converted dataset's ``meta/robomimic.json``)
name the env and its kwargs. Files written with robosuite 1.4 carry flat controller configs
(``{"type": "OSC_POSE", ...}``); robosuite 1.5 wants composite ones, so they are converted with robosuite's
own ``refactor_composite_controller_config``. The observation is the concatenation of the dataset's
low-dim keys in the dataset's order (robomimic's ``object`` is robosuite's ``object-state``), so a policy
trained on converted data sees in simulation exactly the vector it was trained on. A dataset with camera images
gives a pixel env: robosuite renders the same cameras at the same size, upright as the recorder stores them, into
LeRobot's camera layout ``{'agent_pos': state, 'pixels': {camera: image}}``.
"""

from __future__ import annotations

import copy
import functools
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from membot.dropout import DropoutConfig, ObservationDropout
from membot.rotations import check_rotations, replace_quaternions

ROBOSUITE_KEY = {"object": "object-state"}  # robomimic obs key -> robosuite obs key
CONTROL_FPS = 20
# robomimic's rollout horizons (its paper configs: 400 steps for Lift, Can and Square, 700 for Transport and Tool Hang)
HORIZONS = {"Lift": 400, "PickPlaceCan": 400, "NutAssemblySquare": 400, "TwoArmTransport": 700, "ToolHang": 700}


def known_env(env_name: str, source: str | Path = "env_args") -> None:
    """Refuse an env robosuite 1.5 does not register, naming where the name came from."""
    import robosuite

    if env_name not in robosuite.ALL_ENVIRONMENTS:
        raise ValueError(f"{source}: robosuite has no env {env_name!r}; it has {sorted(robosuite.ALL_ENVIRONMENTS)}")


def dataset_env_name(meta: dict, source: str | Path) -> str:
    """The robosuite env a converted dataset's ``meta/robomimic.json`` names, refused when missing or unknown."""
    env_name = meta.get("env_args", {}).get("env_name")
    if env_name is None:
        raise ValueError(f"{source}: meta/robomimic.json has no env_args.env_name; convert the file again")
    known_env(env_name, source)
    return env_name


def robosuite_kwargs(env_args: dict, seed: int = 0) -> dict:
    """robosuite.make kwargs from robomimic env_args: v1.4 controller configs converted, no rendering, and a seed
    for what the model draws when it is built (Lift's cube size comes from the env's generator at load time)."""
    from robosuite.controllers.composite.composite_controller_factory import refactor_composite_controller_config

    kwargs = copy.deepcopy(env_args.get("env_kwargs", {}))
    robots = kwargs.get("robots", ["Panda"])
    robots = [robots] if isinstance(robots, str) else list(robots)
    controller = kwargs.get("controller_configs")
    if isinstance(controller, dict) and "body_parts" not in controller and "type" in controller:
        arms = ["right", "left"] if kwargs.get("env_configuration") == "bimanual" else ["right"]
        kwargs["controller_configs"] = refactor_composite_controller_config(controller, robots[0], arms)
    kwargs.update(has_renderer=False, has_offscreen_renderer=False, use_camera_obs=False, ignore_done=True,
                  hard_reset=False)
    for key in ("camera_names", "camera_heights", "camera_widths", "camera_depths", "render_camera"):
        kwargs.pop(key, None)
    kwargs["robots"] = robots
    kwargs["seed"] = seed
    return kwargs


@functools.lru_cache(maxsize=1)
def _opengl_images() -> bool:
    import robosuite.macros as macros

    return macros.IMAGE_CONVENTION == "opengl"


def upright(image: np.ndarray) -> np.ndarray:
    """A robosuite camera image with its first row at the top (robosuite renders bottom-up, OpenGL's convention,
    unless its macros say otherwise), as uint8."""
    return np.ascontiguousarray(np.asarray(image)[::-1] if _opengl_images() else image, dtype=np.uint8)


def reseed(sim_env: Any, seed: int) -> None:
    """Seed what a robosuite reset draws: placements and robot joint noise come from ``sim_env.rng`` (a Generator
    made at construction and shared with the placement sampler, so it is reseeded in place), the rest from numpy's
    global generator."""
    sim_env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
    np.random.seed(seed)


def flat_observation(obs: dict[str, np.ndarray], keys: list[str]) -> np.ndarray:
    parts = []
    for key in keys:
        name = ROBOSUITE_KEY.get(key, key)
        if name not in obs:
            raise KeyError(f"robosuite observation has no {name!r} (for dataset key {key!r}); it has {sorted(obs)}")
        parts.append(np.asarray(obs[name], dtype=np.float32).reshape(-1))
    return np.concatenate(parts)


def quaternion_starts(env_args: dict, obs_keys: list[str], dims: dict[str, int]) -> list[int]:
    """Where each x y z w quaternion begins in the flat state of ``obs_keys`` (``dims``: each key's size): a key
    named ``*quat`` of 4 entries, and inside robomimic's ``object`` each object sensor named ``*quat``, located from
    the env that ``env_args`` builds (robosuite concatenates its object sensors in order)."""
    starts, offset = [], 0
    for key in obs_keys:
        if key == "object":
            import robosuite

            sim_env = robosuite.make(env_args["env_name"], **robosuite_kwargs(env_args))
            try:
                obs = sim_env.reset()
                parts = [(name, int(np.size(obs[name]))) for name, o in sim_env._observables.items()
                         if o.modality == "object" and o.is_enabled() and o.is_active() and name in obs]
                flat = np.concatenate([np.ravel(obs[name]) for name, _ in parts]) if parts else np.zeros(0)
            finally:
                sim_env.close()
            if flat.shape != (dims[key],) or not np.allclose(flat, obs["object-state"]):
                raise ValueError(f"{env_args['env_name']}: its object sensors {[n for n, _ in parts]} do not make up "
                                 f"the file's object key of {dims[key]} entries, so its quaternions cannot be found")
            inner = offset
            for name, size in parts:
                if name.endswith("quat") and size == 4:
                    starts.append(inner)
                inner += size
        elif key.endswith("quat") and dims[key] == 4:
            starts.append(offset)
        offset += dims[key]
    return starts


def make_with_cameras(env_name: str, kwargs: dict, env_args: dict) -> Any:
    """``robosuite.make``; a camera the model lacks is a clear error naming the model's cameras (robosuite's own
    message names an invalid sensor)."""
    import robosuite

    cameras = list(kwargs.get("camera_names") or []) if kwargs.get("use_camera_obs") else []
    try:
        env = robosuite.make(env_name, **kwargs)
    except Exception as e:
        if cameras:
            from membot.envs.cameras import camera_names

            plain = robosuite.make(env_name, **robosuite_kwargs(env_args))
            known = camera_names(plain.sim.model._model)
            plain.close()
            if set(cameras) - set(known):
                raise ValueError(f"robosuite {env_name} has no camera(s) {sorted(set(cameras) - set(known))} of "
                                 f"cameras {cameras}; its cameras are {known}") from e
        raise
    if kwargs.get("has_offscreen_renderer"):
        from membot.envs.cameras import close_first_at_exit

        close_first_at_exit()  # this env's EGL context may have just registered the display's termination
    return env


class RobosuiteLowDim(gym.Env):
    """A robosuite env as a Gymnasium env: flat float32 low-dim observations, success in ``info``. With ``cameras``
    it renders them at ``image_size`` and observes ``{'agent_pos': state, 'pixels': {camera: (H, W, 3) uint8}}``."""

    metadata = {"render_modes": [], "render_fps": CONTROL_FPS}

    def __init__(self, env_args: dict, obs_keys: list[str], horizon: int | None = None,
                 terminate_on_success: bool = True, seed_base: int | None = None, offset: int = 0, stride: int = 1,
                 cameras: list[str] | None = None, image_size: int = 84, quaternions: list[int] | None = None):
        self.env_args, self.obs_keys = env_args, list(obs_keys)
        # a dataset converted with rotations=matrix: these quaternions of the state become matrix columns
        self.quaternions = list(quaternions or [])
        self.env_name = env_args["env_name"]
        self.cameras = list(cameras or [])
        kwargs = robosuite_kwargs(env_args)
        if self.cameras:
            if image_size < 8:
                raise ValueError(f"image_size={image_size} must be >= 8 pixels")
            kwargs.update(has_offscreen_renderer=True, use_camera_obs=True, camera_names=self.cameras,
                          camera_heights=image_size, camera_widths=image_size)
        self.sim_env = make_with_cameras(self.env_name, kwargs, env_args)
        self.horizon = horizon or HORIZONS.get(self.env_name, 400)
        self.terminate_on_success = terminate_on_success
        self.seed_base = seed_base  # with it, episode k's placement is drawn from numpy seed seed_base + k
        # a reset that names no episode runs the next of offset, offset + stride, ... (sub-env offset of stride in a
        # vector env, so N envs together run episodes 0, 1, 2, ... as the sweep does)
        self.offset, self.stride, self._started = offset, stride, 0
        low, high = self.sim_env.action_spec
        self.action_space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        dim = self._state(self.sim_env._get_observations(force_update=True)).shape[0]
        state = gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        image = gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
        self.observation_space = (gym.spaces.Dict({"agent_pos": state, "pixels": gym.spaces.Dict(
            {c: image for c in self.cameras})}) if self.cameras else state)
        self._t = 0

    def _state(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        state = flat_observation(obs, self.obs_keys)
        return replace_quaternions(state, self.quaternions) if self.quaternions else state

    def _observation(self, obs: dict[str, np.ndarray]) -> np.ndarray | dict:
        state = self._state(obs)
        if not self.cameras:
            return state
        return {"agent_pos": state, "pixels": {c: upright(obs[f"{c}_image"]) for c in self.cameras}}

    def observe(self) -> np.ndarray | dict:
        return self._observation(self.sim_env._get_observations(force_update=True))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Episode k (``options['episode_index']``, else the next of this env's schedule) places the objects from seed
        ``seed_base + k``; ``options`` may set this episode's ``placement_seed_base`` instead of the one the env was
        built with."""
        super().reset(seed=seed)
        options = options or {}
        episode = int(options.get("episode_index", self.offset + self._started * self.stride))
        self._started += 1
        seed_base = options.get("placement_seed_base", self.seed_base)
        if seed is None and seed_base is not None:
            seed = seed_base + episode
        if seed is not None:
            reseed(self.sim_env, seed)
        self.sim_env.reset()
        self._t = 0
        return self.observe(), {"episode_index": episode}

    def reset_to(self, state: np.ndarray, model_file: str | None = None) -> np.ndarray | dict:
        """Reset to a recorded simulator state (and its model XML), as robomimic's playback does."""
        if model_file is not None:
            self.sim_env.reset_from_xml_string(model_file)
            self.sim_env.sim.reset()
        self.sim_env.sim.set_state_from_flattened(np.asarray(state))
        self.sim_env.sim.forward()
        self._t = 0
        return self.observe()

    def step(self, action):
        obs, reward, _, info = self.sim_env.step(np.asarray(action, dtype=np.float64))
        self._t += 1
        success = bool(self.sim_env._check_success())
        terminated = success and self.terminate_on_success
        truncated = self._t >= self.horizon
        return self._observation(obs), float(reward), terminated, truncated, {**info, "success": success}

    def close(self) -> None:
        self.sim_env.close()


# what an outage hides: the whole frame, the object state only, or (pixel envs) each camera on its own mask while
# the state stays
DROPOUT_GROUPS = ("all", "object", "cameras")


def group_dims(meta: dict, group: str) -> list[int] | None:
    """The state entries an outage of ``group`` hides, from a converted dataset's layout (None: the whole frame).
    ``object`` is robomimic's object key: the object state drops while proprioception (robot*) stays."""
    if group not in DROPOUT_GROUPS:
        raise ValueError(f"dropout group {group!r} must be one of {DROPOUT_GROUPS}")
    if group in ("all", "cameras"):
        return None
    dims = [i for part in meta["layout"] if part["key"] == "object" for i in range(part["start"], part["end"])]
    if not dims:
        raise ValueError(f"dropout group 'object': the dataset's layout {[x['key'] for x in meta['layout']]} has no "
                         "object key")
    return dims


def make_robosuite_env(env_args: dict, obs_keys: list[str], dropout: DropoutConfig | None = None,
                       mask_seed: int = 0, horizon: int | None = None, seed_base: int | None = None,
                       terminate_on_success: bool = True, dropout_dims: list[int] | None = None, offset: int = 0,
                       stride: int = 1, cameras: list[str] | None = None, image_size: int = 84,
                       sensor_group: str = "all", quaternions: list[int] | None = None) -> gym.Env:
    """The env with observation dropout: of the whole frame, of ``dropout_dims`` only (a state env), or with
    ``sensor_group='cameras'`` of each camera on its own mask (a pixel env)."""
    if cameras and dropout_dims is not None:
        raise ValueError("dropout of part of the state (the object group) is for state envs; a pixel env drops "
                         "whole frames (all) or each camera (cameras)")
    env = RobosuiteLowDim(env_args, obs_keys, horizon, terminate_on_success=terminate_on_success, seed_base=seed_base,
                          offset=offset, stride=stride, cameras=cameras, image_size=image_size, quaternions=quaternions)
    return ObservationDropout(env, dropout or DropoutConfig(), seed=mask_seed, dims=dropout_dims, group=sensor_group)


ROBOMIMIC_META = "meta/robomimic.json"  # written by `membot convert robomimic` beside LeRobot's own meta files


def read_robomimic_meta(root: str | Path) -> dict:
    """``env_args``, key layout and demo names of a converted robomimic dataset."""
    path = Path(root) / ROBOMIMIC_META
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: {root} was not converted by `membot convert robomimic`")
    return json.loads(path.read_text())


def dataset_cameras(root: str | Path) -> tuple[list[str], int | None]:
    """The cameras of a converted dataset (``observation.images.<camera>`` features) and their square size."""
    features = json.loads((Path(root) / "meta" / "info.json").read_text())["features"]
    shapes = {k.removeprefix("observation.images."): tuple(v["shape"]) for k, v in features.items()
              if k.startswith("observation.images.")}
    sizes = {s[0] for s in shapes.values()} | {s[1] for s in shapes.values()}
    if len(sizes) > 1:
        raise ValueError(f"{root}: camera images of several sizes {shapes}; a pixel env renders one square size")
    return sorted(shapes), (sizes.pop() if sizes else None)


def env_from_dataset(root: str | Path, task: str | None = None, dropout_group: str = "all", **kwargs: Any) -> gym.Env:
    """The env of a converted robomimic dataset, from its ``meta/robomimic.json`` alone; ``task``, when given, must
    be the dataset's env name; ``dropout_group`` what an outage hides. A dataset with camera images gives a pixel env
    rendering them at their size. ``kwargs`` go to ``make_robosuite_env``."""
    meta = read_robomimic_meta(root)
    env_name = dataset_env_name(meta, root)
    if task is not None and env_name != task:
        raise ValueError(f"--env.task={task!r} but {root} holds {env_name!r}")
    cameras, size = dataset_cameras(root)
    if dropout_group == "cameras" and not cameras:
        raise ValueError(f"dropout group 'cameras': {root} has no camera images (convert a file recorded with "
                         "cameras, e.g. `membot record robosuite --cameras=[agentview]`)")
    pixels = {"cameras": cameras, "image_size": size} if cameras else {}
    return make_robosuite_env(meta["env_args"], meta["obs_keys"], dropout_dims=group_dims(meta, dropout_group),
                              sensor_group="cameras" if dropout_group == "cameras" else "all", **pixels,
                              quaternions=dataset_quaternions(meta, root), **kwargs)


def dataset_quaternions(meta: dict, root: str | Path) -> list[int]:
    """The quaternions that a dataset converted with ``rotations=matrix`` wrote as matrix columns (raw state
    indices), so its env writes them alike; none for ``quat`` (and datasets converted before the option)."""
    rotations = meta.get("rotations", "quat")
    check_rotations(rotations)
    if rotations == "quat":
        return []
    if "quaternion_starts" not in meta:
        raise ValueError(f"{root}/{ROBOMIMIC_META}: rotations=matrix but no quaternion_starts")
    return list(meta["quaternion_starts"])
