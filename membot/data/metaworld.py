"""Scripted MetaWorld experts -> one multi-task LeRobot v3.0 dataset.

With ``--cameras`` each frame also carries camera images (``observation.images.<camera>``, LeRobot image
features), rendered once here from the state the expert acted on.

Expert episodes are simulated in worker processes while the main process writes the previous ones,
so on two cores writing overlaps simulation. ``imap`` keeps episode order fixed, so the same config
gives byte-identical arrays whatever the worker count.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import signal
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from lerobot.datasets import LeRobotDataset
from tqdm.auto import tqdm

from membot import __version__
from membot.data.writing import (
    MEMBOT_META,
    default_root,
    episode_writes,
    interrupt_between_episodes,
    staged_root,
    write_json_atomic,
)
from membot.envs.metaworld import (
    ACTION_DIM,
    OBS_DIM,
    STATE_DIMS,
    MetaWorldEnvConfig,
    control_fps,
    make_metaworld_env,
    validate_task,
)
from membot.experts.metaworld import MetaWorldExpert, check_aim
from membot.paths import default_repo_id
from membot.protocols import METAWORLD_TASKS, Protocol, get_protocol

log = logging.getLogger(__name__)

FEATURES: dict[str, dict] = {
    "observation.state": {"dtype": "float32", "shape": (OBS_DIM,), "names": None},
    "action": {"dtype": "float32", "shape": (ACTION_DIM,), "names": None},
    "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
    "next.success": {"dtype": "bool", "shape": (1,), "names": None},
    "next.done": {"dtype": "bool", "shape": (1,), "names": None},
}
IMAGE_KEY = "observation.images.{}"
ENV_STATE_KEY = "observation.environment_state"  # LeRobot's key for the simulator's own state


def dataset_features(cameras: list[str], image_size: int, state: str = "full") -> dict[str, dict]:
    """The dataset's features: the state ones (``state``: which entries of the frame, ``STATE_DIMS``), and one image
    feature per camera."""
    images = {IMAGE_KEY.format(c): {"dtype": "image", "shape": (image_size, image_size, 3),
                                    "names": ["height", "width", "channels"]} for c in cameras}
    states = {"observation.state": {**FEATURES["observation.state"], "shape": (len(STATE_DIMS[state]),)}}
    if state != "full":  # the whole frame stays in the data as a training-only target (--policy.recon_target)
        states[ENV_STATE_KEY] = {"dtype": "float32", "shape": (OBS_DIM,), "names": None}
    return {**FEATURES, **states, **images}


@dataclass
class CollectMetaWorldConfig:
    """``membot collect metaworld``: scripted-expert demos of MT1 tasks into one LeRobot dataset."""

    tasks: list[str] = field(default_factory=lambda: list(METAWORLD_TASKS))
    protocol: str = "standard"  # standard | paper (docs/protocol.md)
    episodes: int | None = None  # per task; None = the protocol's (60)
    repo_id: str | None = None  # None = local/metaworld_<protocol>
    root: str | None = None  # None = $HF_LEROBOT_HOME/<repo_id>
    overwrite: bool = False
    workers: int = 1  # expert processes beside the writer; 0 simulates in the writing process
    # how the expert processes start: fork | spawn; None: fork for states, spawn with cameras (a forked child cannot
    # use an OpenGL context its parent opened). A sweep on Ray spawns them: a Ray worker's threads make forking unsafe
    start_method: str | None = None
    progress: bool = True
    push: bool = False  # push to the Hub as repo_id (user/name) once complete (LeRobotDataset.push_to_hub)
    private: bool = False  # with push: a private Hub repo
    # MetaWorld cameras to render into each frame (e.g. [corner2, gripperPOV]); empty: states only
    cameras: list[str] = field(default_factory=list)
    image_size: int = 84  # square images, pixels a side
    # with cameras, the state a frame keeps: full (39 entries) | proprio (hand and gripper, now and one frame before:
    # objects and goals are then seen only by the cameras; the whole frame is kept as observation.environment_state,
    # which a policy never takes as input but can reconstruct, --policy.recon_target=environment_state)
    state: str = "full"
    # what reach experts steer onto the goal: hand (MetaWorld's policies as shipped; they converge a few mm inside
    # the success radius) | tcp (the tool centre point that success measures; membot.experts.metaworld)
    expert_aim: str = "hand"

    def __post_init__(self) -> None:
        if not self.tasks:
            raise ValueError("tasks is empty: name at least one MetaWorld MT1 task")
        for task in self.tasks:
            validate_task(task)
        if len(set(self.tasks)) != len(self.tasks):
            raise ValueError(f"tasks lists a task twice: {self.tasks}")
        get_protocol(self.protocol)
        if self.episodes is not None and self.episodes < 1:
            raise ValueError(f"episodes={self.episodes} must be >= 1")
        if self.workers < 0:
            raise ValueError(f"workers={self.workers} must be >= 0")
        if self.start_method not in (None, "fork", "spawn"):
            raise ValueError(f"start_method={self.start_method!r} must be fork, spawn or unset")
        if self.start_method == "fork" and self.cameras:
            raise ValueError("start_method='fork' with cameras: a forked child cannot use its parent's OpenGL "
                             "context; leave it unset (renderers are spawned)")
        if self.cameras and self.image_size < 8:
            raise ValueError(f"image_size={self.image_size} must be >= 8 pixels")
        if self.state not in STATE_DIMS:
            raise ValueError(f"state={self.state!r} must be one of {sorted(STATE_DIMS)}")
        if self.state != "full" and not self.cameras:
            raise ValueError(f"state={self.state!r} keeps part of the frame for a pixel dataset: name --cameras")
        check_aim(self.expert_aim)
        if self.repo_id is None:
            self.repo_id = default_repo_id(self.protocol, expert_aim=self.expert_aim)

    @property
    def episodes_per_task(self) -> int:
        return self.episodes if self.episodes is not None else get_protocol(self.protocol).demo_episodes

    @property
    def resolved_root(self) -> Path:
        return Path(self.root).expanduser() if self.root else default_root(self.repo_id)


@dataclass
class ExpertEpisode:
    task: str
    episode_index: int  # within its task
    position_index: int  # which MT1 position set it ran on
    observations: np.ndarray  # (T, 39) float32: what the expert saw before acting
    actions: np.ndarray  # (T, 4) float32
    rewards: np.ndarray  # (T,) float32: reward after each action
    successes: np.ndarray  # (T,) bool: info['success'] after each action
    fps: int  # the env's control rate, 1 / (timestep * frame_skip)
    images: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> (T, H, W, 3) uint8, with observations

    @property
    def success(self) -> bool:
        return bool(self.successes.any())

    def __len__(self) -> int:
        return len(self.actions)


def demo_env_config(task: str, protocol: Protocol) -> MetaWorldEnvConfig:
    return MetaWorldEnvConfig(
        task=task,
        position_seed=protocol.demo_position_seed,
        max_steps=protocol.demo_max_steps,
        terminate_on_success=protocol.demo_stop_on_success,
    )


_WORKER_CACHE: dict[tuple, tuple] = {}


def run_expert_episode(task: str, protocol_name: str, episode_index: int, cameras: tuple[str, ...] = (),
                       image_size: int = 84, expert_aim: str = "hand") -> ExpertEpisode:
    """Roll out the scripted expert for one demo episode; envs (and camera renderers) are cached per process."""
    key = (task, protocol_name, tuple(cameras), image_size, expert_aim)
    if key not in _WORKER_CACHE:
        protocol = get_protocol(protocol_name)
        env = make_metaworld_env(demo_env_config(task, protocol))
        renderer = None
        if cameras:
            from membot.envs.cameras import CameraRenderer

            renderer = CameraRenderer(env.unwrapped.model, list(cameras), image_size, where=f"MetaWorld {task}")
        _WORKER_CACHE[key] = (env, MetaWorldExpert(task, expert_aim), renderer)
    env, expert, renderer = _WORKER_CACHE[key]
    obs, info = env.reset(options={"episode_index": episode_index})
    position_index = info["position_index"]
    observations, actions, rewards, successes = [], [], [], []
    images: dict[str, list] = {c: [] for c in cameras}
    done = False
    while not done:
        action = expert.act(obs)
        if renderer is not None:
            for camera, image in renderer.render(env.unwrapped.data).items():
                images[camera].append(image)
        observations.append(obs)
        actions.append(action)
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        successes.append(info["success"] == 1.0)
        done = terminated or truncated
    return ExpertEpisode(
        task=task,
        episode_index=episode_index,
        position_index=position_index,
        observations=np.asarray(observations, dtype=np.float32),
        actions=np.asarray(actions, dtype=np.float32),
        rewards=np.asarray(rewards, dtype=np.float32),
        successes=np.asarray(successes, dtype=bool),
        fps=control_fps(env.unwrapped),
        images={c: np.stack(v) for c, v in images.items()},
    )


def _job(args: tuple) -> ExpertEpisode:
    return run_expert_episode(*args)


def _ignore_sigint() -> None:
    # Ctrl-C is handled once, in the writer, which tears the pool down and removes the staging root.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def add_episode(dataset: LeRobotDataset, ep: ExpertEpisode, state: str = "full") -> None:
    last = len(ep) - 1
    dims = list(STATE_DIMS[state])
    for t in range(len(ep)):
        dataset.add_frame(
            {
                "observation.state": ep.observations[t][dims],
                **({ENV_STATE_KEY: ep.observations[t]} if state != "full" else {}),
                "action": ep.actions[t],
                "next.reward": ep.rewards[t : t + 1],
                "next.success": ep.successes[t : t + 1],
                "next.done": np.array([t == last]),
                "task": ep.task,
                **{IMAGE_KEY.format(c): frames[t] for c, frames in ep.images.items()},
            }
        )
    dataset.save_episode()


def collect_metaworld(cfg: CollectMetaWorldConfig, on_episode: Callable[[int], None] | None = None) -> Path:
    """Collect the demos of every task into ``cfg.resolved_root``; returns the root. ``on_episode`` gets the number
    of episodes written so far after each one (a progress bar elsewhere: a sweep's driver while a Ray task
    collects)."""
    protocol = get_protocol(cfg.protocol)
    jobs = [(task, protocol.name, e, tuple(cfg.cameras), cfg.image_size, cfg.expert_aim) for task in cfg.tasks
            for e in range(cfg.episodes_per_task)]
    root = cfg.resolved_root
    features = dataset_features(cfg.cameras, cfg.image_size, cfg.state)
    if cfg.cameras:  # a camera the scene lacks is an error before anything is simulated or written
        from membot.envs.cameras import check_cameras

        for task in cfg.tasks:
            check_cameras(make_metaworld_env(MetaWorldEnvConfig(task=task)).unwrapped.model, cfg.cameras,
                          f"MetaWorld {task}")

    per_task: dict[str, dict[str, list]] = {t: {"success": [], "length": []} for t in cfg.tasks}
    with staged_root(root, overwrite=cfg.overwrite) as build_root, episode_writes(features), \
            interrupt_between_episodes() as interrupted:
        dataset = None  # created on the first episode, whose env tells the control rate
        # a forked child cannot use an OpenGL context its parent opened (it hangs): renderers start in fresh processes
        context = mp.get_context(cfg.start_method or ("spawn" if cfg.cameras else "fork"))
        pool = context.Pool(cfg.workers, initializer=_ignore_sigint) if cfg.workers else None
        try:
            episodes = pool.imap(_job, jobs, chunksize=1) if pool else map(_job, jobs)
            bar = tqdm(episodes, total=len(jobs), desc="collect metaworld", unit="ep", disable=not cfg.progress)
            for written, ep in enumerate(bar, start=1):
                if dataset is None:
                    dataset = LeRobotDataset.create(
                        repo_id=cfg.repo_id, root=build_root, fps=ep.fps, features=features,
                        robot_type="sawyer", use_videos=False, video_backend="pyav",
                    )
                elif ep.fps != dataset.fps:
                    raise ValueError(f"{ep.task} runs at {ep.fps} fps but the dataset at {dataset.fps}: "
                                     "tasks with different control rates cannot share a dataset")
                add_episode(dataset, ep, cfg.state)
                if interrupted.is_set():
                    raise KeyboardInterrupt("collection interrupted")
                per_task[ep.task]["success"].append(ep.success)
                per_task[ep.task]["length"].append(len(ep))
                bar.set_postfix(task=ep.task, success=f"{np.mean(per_task[ep.task]['success']):.2f}")
                if on_episode is not None:  # counted by the loop: a disabled bar counts nothing
                    on_episode(written)
        finally:
            if pool:
                pool.terminate()
                pool.join()
            # close the writer now, even on failure: left to __del__, it would write parquet footers into
            # the staging root after staged_root has removed it
            if dataset is not None:
                dataset.finalize()
        meta = {
            "generator": "membot collect metaworld",
            "membot_version": __version__,
            "protocol": asdict(protocol),
            "tasks": list(cfg.tasks),
            "episodes_per_task": cfg.episodes_per_task,
            "position_seed": protocol.demo_position_seed,
            "fps": dataset.fps,
            "total_episodes": len(jobs),
            "total_frames": int(sum(sum(v["length"]) for v in per_task.values())),
            "expert_success_rate": {t: float(np.mean(v["success"])) for t, v in per_task.items()},
            "mean_episode_length": {t: float(np.mean(v["length"])) for t, v in per_task.items()},
            "cameras": list(cfg.cameras),
            "image_size": cfg.image_size if cfg.cameras else None,
            "state": cfg.state,
            "state_dims": list(STATE_DIMS[cfg.state]),
            "expert_aim": cfg.expert_aim,
        }
        write_json_atomic(build_root / MEMBOT_META, meta)
        (build_root / "README.md").write_text(dataset_card(cfg.repo_id, meta))
    return root.resolve()


def dataset_card(repo_id: str, meta: dict) -> str:
    """A Hub-style dataset card: what was collected, how, and how well the expert did."""
    rows = "\n".join(
        f"| {t} | {meta['episodes_per_task']} | {meta['mean_episode_length'][t]:.1f} | "
        f"{meta['expert_success_rate'][t]:.2f} |"
        for t in meta["tasks"]
    )
    p = meta["protocol"]
    cameras = (f"\n- Cameras: {', '.join(meta['cameras'])}, {meta['image_size']}x{meta['image_size']} RGB "
               "(`observation.images.<camera>`), rendered from the state each action was chosen on."
               + (f" `observation.state` keeps entries {meta['state_dims']} of the 39-dim frame ({meta['state']})."
                  if meta.get("state", "full") != "full" else "")
               if meta.get("cameras") else "")
    return f"""---
license: mit
task_categories: [robotics]
tags: [LeRobot, metaworld, membot, observation-dropout]
configs:
- config_name: default
  data_files: data/*/*.parquet
---

# {repo_id}

Scripted-expert demonstrations of MetaWorld v3 MT1 tasks, written by `membot collect metaworld`
(membot {meta['membot_version']}) in LeRobot dataset format v3.0.

- Protocol: `{p['name']}`: {meta['episodes_per_task']} episodes per task, at most {p['demo_max_steps']} steps,
  {'ending at the first success' if p['demo_stop_on_success'] else 'fixed length, no success filter'}.
- Positions: the 50 position sets of `metaworld.MT1(task, seed={meta['position_seed']})`, episode k on set k mod 50.
- Control rate: {meta['fps']} fps. Observation: `observation.state` (39,) float32; action (4,) float32 in [-1, 1].
- Frames: {meta['total_frames']} in {meta['total_episodes']} episodes.{cameras}

| task | episodes | mean length | expert success |
|---|---|---|---|
{rows}
"""
