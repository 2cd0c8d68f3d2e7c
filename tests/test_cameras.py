"""Camera frames: the same state renders the same image, and collected images come back through LeRobotDataset."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld
from membot.envs.cameras import CameraRenderer
from membot.envs.metaworld import MetaWorldEnvConfig, make_metaworld_env

SIZE = 24


def frames_of(episode: int, steps: int, cameras=("corner2",)) -> list[dict[str, np.ndarray]]:
    """Images of a fresh env's episode, before each of ``steps`` fixed actions."""
    env = make_metaworld_env(MetaWorldEnvConfig(task="reach-v3"))
    renderer = CameraRenderer(env.unwrapped.model, list(cameras), SIZE)
    env.reset(options={"episode_index": episode})
    out = []
    for t in range(steps):
        out.append(renderer.render(env.unwrapped.data))
        env.step(np.array([0.5, -0.3, 0.2, 1.0 if t % 2 else -1.0], np.float32))
    renderer.close()
    return out


def test_the_same_state_renders_the_same_image():
    a, b = frames_of(0, 3), frames_of(0, 3)
    for x, y in zip(a, b, strict=True):
        assert x["corner2"].shape == (SIZE, SIZE, 3) and x["corner2"].dtype == np.uint8
        np.testing.assert_array_equal(x["corner2"], y["corner2"])
    assert not np.array_equal(a[0]["corner2"], a[2]["corner2"])  # the arm moved
    assert not np.array_equal(a[0]["corner2"], frames_of(1, 1)[0]["corner2"])  # another goal position


def test_collected_images_round_trip_through_lerobot_dataset(tmp_path):
    root = collect_metaworld(CollectMetaWorldConfig(tasks=["reach-v3"], episodes=1, cameras=["corner2", "gripperPOV"],
                                                    image_size=SIZE, repo_id="local/pix", root=str(tmp_path / "pix"),
                                                    progress=False))
    ds = LeRobotDataset("local/pix", root=root)
    assert ds.features["observation.images.corner2"]["shape"] == (SIZE, SIZE, 3)
    first = ds[0]
    # LeRobot gives (C, H, W) floats in [0, 1]; the first frame is the reset state of episode 0
    want = frames_of(0, 1, ("corner2", "gripperPOV"))[0]
    for camera in ("corner2", "gripperPOV"):
        got = (first[f"observation.images.{camera}"] * 255).round().to(torch.uint8).permute(1, 2, 0).numpy()
        np.testing.assert_array_equal(got, want[camera])
    last = ds[ds.num_frames - 1]["observation.images.corner2"]
    assert not torch.equal(first["observation.images.corner2"], last)  # each frame its own image


def test_a_camera_the_scene_lacks_is_a_clear_error_and_writes_nothing(tmp_path):
    with pytest.raises(ValueError, match=r"no camera\(s\) \['front'\]; its cameras are .*corner2"):
        collect_metaworld(CollectMetaWorldConfig(tasks=["reach-v3"], episodes=1, cameras=["front"],
                                                 root=str(tmp_path / "bad"), progress=False))
    assert not (tmp_path / "bad").exists()
    with pytest.raises(ValueError, match="image_size=4 must be >= 8"):
        CollectMetaWorldConfig(tasks=["reach-v3"], cameras=["corner2"], image_size=4)


def test_robosuite_cameras_record_upright_images_without_changing_the_demo(tmp_path):
    import h5py

    from membot.data.robomimic import ConvertRobomimicConfig, RecordRobomimicConfig, convert_robomimic, record_robomimic

    files = {}
    for name, cameras in (("plain", []), ("cams", ["agentview", "robot0_eye_in_hand"])):
        files[name] = tmp_path / f"{name}.hdf5"
        record_robomimic(RecordRobomimicConfig(env_name="Lift", episodes=1, output=str(files[name]), progress=False,
                                               valid_fraction=0.0, cameras=cameras, image_size=16))
    with h5py.File(files["plain"]) as plain, h5py.File(files["cams"]) as cams:
        a, b = plain["data/demo_0"], cams["data/demo_0"]
        np.testing.assert_array_equal(a["actions"][()], b["actions"][()])  # rendering does not touch the simulation
        np.testing.assert_array_equal(a["states"][()], b["states"][()])
        image = b["obs/agentview_image"][()]
        assert image.shape == (len(b["actions"]), 16, 16, 3) and image.dtype == np.uint8
        assert "agentview_image" not in a["obs"]
    root = convert_robomimic(ConvertRobomimicConfig(file=str(files["cams"]), root=str(tmp_path / "ds"), progress=False))
    ds = LeRobotDataset("local/lift_cams", root=root)
    assert ds.features["observation.images.robot0_eye_in_hand"]["shape"] == (16, 16, 3)
    got = (ds[0]["observation.images.agentview"] * 255).round().to(torch.uint8).permute(1, 2, 0).numpy()
    np.testing.assert_array_equal(got, image[0])
    # upright: the table (bright) fills the lower half of the front view, the scene above it is darker
    assert image[0, 8:].mean() > image[0, :4].mean()


def test_a_proprioceptive_pixel_dataset_keeps_the_hand_and_gripper_entries(tmp_path):
    from membot.envs.metaworld import STATE_DIMS

    with pytest.raises(ValueError, match="state='proprio' keeps part of the frame for a pixel dataset"):
        CollectMetaWorldConfig(tasks=["reach-v3"], state="proprio")
    common = {"tasks": ["reach-v3"], "episodes": 1, "progress": False}
    proprio = collect_metaworld(CollectMetaWorldConfig(**common, cameras=["corner2"], image_size=SIZE, state="proprio",
                                                       repo_id="local/pp", root=str(tmp_path / "pp")))
    full = collect_metaworld(CollectMetaWorldConfig(**common, repo_id="local/full", root=str(tmp_path / "full")))
    states = {name: np.stack([np.asarray(x) for x in LeRobotDataset(f"local/{name}", root=root).hf_dataset
                              .with_format("numpy")["observation.state"]]) for name, root in
              (("pp", proprio), ("full", full))}
    assert states["pp"].shape[1] == len(STATE_DIMS["proprio"]) == 8
    np.testing.assert_array_equal(states["pp"], states["full"][:, list(STATE_DIMS["proprio"])])


EXIT_SCRIPT = """
from membot.data.robomimic import RecordRobomimicConfig, record_robomimic
from membot.envs.metaworld import MetaWorldEnvConfig, make_metaworld_env

env = make_metaworld_env(MetaWorldEnvConfig(task="reach-v3", cameras=["corner2"], image_size=16, state="proprio"))
env.reset()  # a MetaWorld camera left open at exit, then a robosuite env with cameras in the same process
record_robomimic(RecordRobomimicConfig(env_name="Lift", episodes=1, max_steps=20, keep_failures=True,
                                       valid_fraction=0.0, cameras=["agentview"], image_size=16,
                                       output={output!r}, progress=False))
print("recorded")
"""


def test_metaworld_and_robosuite_cameras_in_one_process_exit_without_an_egl_traceback(tmp_path):
    """robosuite's offscreen context terminates the EGL display MuJoCo's renderers share, in an exit hook registered
    after theirs: an open MetaWorld renderer must still be freed first, not fail at exit with EGL_NOT_INITIALIZED."""
    script = EXIT_SCRIPT.format(output=str(tmp_path / "lift.hdf5"))
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "MUJOCO_GL": "egl"})
    assert proc.returncode == 0 and "recorded" in proc.stdout, proc.stderr[-3000:]
    assert "Exception ignored" not in proc.stderr, proc.stderr[-3000:]
