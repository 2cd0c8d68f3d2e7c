"""Camera rendering throughput, against the state-only expert loop, measured in one run.

    python bench/bench_render.py [--episodes N] [--sizes 64 84]      (make bench-render)

render: ``CameraRenderer`` frames per second for each MetaWorld camera and size, along an episode whose arm sweeps
(shadows and multisampling off, as the collector renders). expert loop: the collector's per-episode loop (expert,
env.step, and rendering one camera) against the same loop without cameras, the raw rate. Needs an offscreen
context: MUJOCO_GL=egl on a headless machine (the Makefile sets it).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from membot.data import metaworld as mw  # noqa: E402
from membot.envs.cameras import CameraRenderer  # noqa: E402
from membot.envs.metaworld import MetaWorldEnvConfig, make_metaworld_env  # noqa: E402
from membot.results import machine, write_result  # noqa: E402

TASK = "reach-v3"
CAMERAS = ("corner2", "gripperPOV", "topview")


def render_fps(camera: str, size: int, frames: int) -> float:
    env = make_metaworld_env(MetaWorldEnvConfig(task=TASK))
    renderer = CameraRenderer(env.unwrapped.model, [camera], size)
    env.reset(options={"episode_index": 0})
    renderer.render(env.unwrapped.data)  # the first frame builds the scene's GPU buffers: not timed
    start = time.perf_counter()
    for t in range(frames):
        env.step(np.full(4, 0.3 if t % 40 < 20 else -0.3, np.float32))  # the arm sweeps back and forth
        renderer.render(env.unwrapped.data)
    elapsed = time.perf_counter() - start
    renderer.close()
    return frames / elapsed


def expert_fps(episodes: int, cameras: tuple[str, ...], size: int) -> tuple[float, int]:
    """The collector's expert loop (``run_expert_episode``: expert, env.step and, with cameras, rendering), one
    process, writing nothing."""
    mw.run_expert_episode(TASK, "standard", 0, cameras, size)  # builds the env and renderer outside the timing
    start, frames = time.perf_counter(), 0
    for e in range(episodes):
        frames += len(mw.run_expert_episode(TASK, "standard", e, cameras, size))
    return frames / (time.perf_counter() - start), frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=6, help="collected episodes (reach-v3)")
    parser.add_argument("--frames", type=int, default=100, help="rendered frames per camera and size")
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 84])
    args = parser.parse_args()
    rows = [{"camera": c, "size": s, "fps": round(render_fps(c, s, args.frames), 1)} for c in CAMERAS
            for s in args.sizes]
    size = max(args.sizes)
    state_fps, frames = expert_fps(args.episodes, (), size)
    camera_fps, camera_frames = expert_fps(args.episodes, ("corner2",), size)
    assert frames == camera_frames
    payload = {
        "benchmark": "render",
        "command": f"python bench/bench_render.py --episodes {args.episodes} --frames {args.frames} --sizes "
                   + " ".join(map(str, args.sizes)),
        "task": TASK, "render": rows, "expert_frames": frames, "expert_state_fps": round(state_fps, 1),
        "expert_corner2_fps": round(camera_fps, 1), "expert_image_size": size,
        "mujoco_gl": os.environ.get("MUJOCO_GL"), "machine": machine(),
    }
    table = "\n".join(f"| {r['camera']} | {r['size']}x{r['size']} | {r['fps']:.0f} | {1000 / r['fps']:.1f} |"
                      for r in rows)
    md = f"""# Camera rendering throughput (`make bench-render`)

Command: `{payload['command']}`. MetaWorld {TASK}, `mujoco.Renderer` through
MUJOCO_GL={payload['mujoco_gl']}, shadows and multisampling off. Machine: {payload['machine']['cpu']},
{payload['machine']['cores']} cores.

| camera | size | frames/s | ms/frame |
|---|---|---|---|
{table}

The collector's expert loop over {args.episodes} episodes ({frames} frames), one process, writing nothing:

| loop | frames/s | vs state only |
|---|---|---|
| expert + env.step (states only, the raw rate) | {state_fps:.0f} | 1.00 |
| + rendering corner2 at {size}x{size} | {camera_fps:.0f} | {camera_fps / state_fps:.2f} |
"""
    write_result("bench_render", payload, md)


if __name__ == "__main__":
    main()
