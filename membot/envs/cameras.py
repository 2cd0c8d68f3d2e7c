"""Offscreen camera frames of a MuJoCo simulation, for pixel datasets and pixel evaluation.

Rendering is the cost of a pixel pipeline on a CPU: a MetaWorld frame with the scene's shadows and multisampling costs
about four times one without them, so the renderer turns both off (they change the picture, not the state). MuJoCo
needs an offscreen OpenGL context: ``MUJOCO_GL=egl`` on a headless machine, set before MuJoCo is first imported
(``membot`` commands set it when no display is present).
"""

from __future__ import annotations

import atexit
import weakref

import numpy as np

# MetaWorld's cameras come out rotated by 180 degrees from mujoco.Renderer; LeRobot's own MetaWorld env flips both axes
METAWORLD_FLIP = (0, 1)


def camera_names(model) -> list[str]:
    import mujoco

    return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]


def check_cameras(model, cameras: list[str], where: str) -> None:
    """A camera the simulation does not have is a clear error naming the ones it has."""
    known = camera_names(model)
    unknown = [c for c in cameras if c not in known]
    if unknown:
        raise ValueError(f"{where} has no camera(s) {unknown}; its cameras are {known}")
    if len(set(cameras)) != len(cameras):
        raise ValueError(f"cameras={cameras} names a camera twice")


class CameraRenderer:
    """RGB frames (size x size x 3, uint8) of named cameras, from a MuJoCo model and its data.

    The same state gives the same image (tested), so frames rendered at collection are the ones an evaluation env
    renders at the same state.
    """

    def __init__(self, model, cameras: list[str], size: int, flip: tuple[int, ...] = METAWORLD_FLIP,
                 where: str = "the simulation"):
        import mujoco

        if size < 8:
            raise ValueError(f"image_size={size} must be >= 8 pixels")
        check_cameras(model, cameras, where)
        model.vis.quality.shadowsize = 0
        model.vis.quality.offsamples = 0
        if model.vis.global_.offwidth < size or model.vis.global_.offheight < size:
            model.vis.global_.offwidth = max(model.vis.global_.offwidth, size)
            model.vis.global_.offheight = max(model.vis.global_.offheight, size)
        try:
            self.renderer = mujoco.Renderer(model, size, size)
        except Exception as e:  # no OpenGL context: the usual cause is a headless machine without MUJOCO_GL=egl
            raise RuntimeError(f"MuJoCo could not open an offscreen context ({e}); on a machine without a display "
                               "set MUJOCO_GL=egl before starting Python") from e
        self.cameras, self.size, self.flip = list(cameras), size, flip
        # closed before interpreter teardown, while freeing its GL context still works (no EGL traceback at exit)
        atexit.register(self.close)
        _OPEN.add(self)

    def render(self, data) -> dict[str, np.ndarray]:
        frames = {}
        for camera in self.cameras:
            self.renderer.update_scene(data, camera=camera)
            image = self.renderer.render()
            frames[camera] = np.ascontiguousarray(np.flip(image, self.flip) if self.flip else image)
        return frames

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
            atexit.unregister(self.close)
            _OPEN.discard(self)


_OPEN: weakref.WeakSet[CameraRenderer] = weakref.WeakSet()  # renderers not yet closed


def close_first_at_exit() -> None:
    """Move every open renderer's exit hook behind those registered since, so that it runs first. robosuite's
    offscreen context terminates the EGL display it shares with MuJoCo's renderers in an exit hook of its own, and
    a renderer freed after that fails (EGL_NOT_INITIALIZED): call this once a robosuite env with cameras is built."""
    for renderer in list(_OPEN):
        atexit.unregister(renderer.close)
        atexit.register(renderer.close)
