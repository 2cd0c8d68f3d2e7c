"""Camera rendering throughput, against the state-only expert loop, measured in one run.

    python bench/bench_render.py [--episodes N] [--sizes 64 84]      (make bench-render)

render: ``CameraRenderer`` frames per second for each MetaWorld camera and size, on states of real expert episodes
(shadows and multisampling off, as the collector renders). collect: ``collect_metaworld`` end to end with one
camera (its expert worker renders, the writer stores PNG image features) against the same collection without
cameras. Needs an offscreen context: MUJOCO_GL=egl on a headless machine (the Makefile sets it).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from membot.data import metaworld as mw  # noqa: E402
from membot.data.writing import read_membot_meta  # noqa: E402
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


def collect_fps(episodes: int, cameras: list[str], size: int) -> tuple[float, int]:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = mw.CollectMetaWorldConfig(tasks=[TASK], episodes=episodes, root=f"{tmp}/ds", cameras=cameras,
                                        image_size=size, progress=False)
        start = time.perf_counter()
        mw.collect_metaworld(cfg)
        elapsed = time.perf_counter() - start
        frames = read_membot_meta(cfg.resolved_root)["total_frames"]
    return frames / elapsed, frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=6, help="collected episodes (reach-v3)")
    parser.add_argument("--frames", type=int, default=100, help="rendered frames per camera and size")
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 84])
    args = parser.parse_args()
    rows = [{"camera": c, "size": s, "fps": round(render_fps(c, s, args.frames), 1)} for c in CAMERAS
            for s in args.sizes]
    size = max(args.sizes)
    state_fps, frames = collect_fps(args.episodes, [], size)
    camera_fps, camera_frames = collect_fps(args.episodes, ["corner2"], size)
    assert frames == camera_frames
    payload = {
        "benchmark": "render",
        "command": f"python bench/bench_render.py --episodes {args.episodes} --frames {args.frames} --sizes "
                   + " ".join(map(str, args.sizes)),
        "task": TASK, "render": rows, "collect_frames": frames, "collect_state_fps": round(state_fps, 1),
        "collect_corner2_fps": round(camera_fps, 1), "collect_image_size": size,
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

Collection of {args.episodes} expert episodes ({frames} frames), one expert worker + writer:

| collection | frames/s | vs state only |
|---|---|---|
| states only | {state_fps:.0f} | 1.00 |
| + corner2 at {size}x{size} (PNG image features) | {camera_fps:.0f} | {camera_fps / state_fps:.2f} |
"""
    write_result("bench_render", payload, md)


if __name__ == "__main__":
    main()
