"""Scripted experts for robosuite Lift and PickPlaceCan (Panda, OSC_POSE), as small state machines.

They read the simulator's true object poses (not the policy's observation) and command end-effector
position deltas in the controller's [-1, 1] input box (1 = the controller's 5 cm output limit per step),
with zero rotation and the gripper at -1 (open) / +1 (closed). Their job is to make real robomimic-format
files on machines that cannot download the Hub ones; ``membot record robosuite`` reports their success rate.
"""

from __future__ import annotations

import numpy as np

GAIN = 10.0  # position error (m) -> action; saturates beyond 10 cm


def _move(eef: np.ndarray, target: np.ndarray, gripper: float, gain: float = GAIN) -> np.ndarray:
    action = np.zeros(7, dtype=np.float32)
    action[:3] = np.clip((target - eef) * gain, -1.0, 1.0)
    action[6] = gripper
    return action


class _PickExpert:
    """approach above -> descend -> close -> lift, then task-specific phases."""

    hover = 0.10
    grasp_depth = 0.0
    close_steps = 12

    def __init__(self, env):
        self.env = env
        self.reset()

    def reset(self) -> None:
        self.phase, self.timer = "approach", 0

    def object_pos(self) -> np.ndarray:
        raise NotImplementedError

    def eef(self) -> np.ndarray:
        robot = self.env.robots[0]
        return np.array(self.env.sim.data.site_xpos[robot.eef_site_id["right"]])

    def after_lift(self, eef: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def act(self) -> np.ndarray:
        eef, obj = self.eef(), self.object_pos()
        if self.phase == "approach":
            target = obj + [0, 0, self.hover]
            if np.linalg.norm(target - eef) < 0.012:
                self.phase = "descend"
            return _move(eef, target, -1.0)
        if self.phase == "descend":
            target = obj + [0, 0, self.grasp_depth]
            self.timer += 1
            # contact can stop the fingers a few mm short of the target: close when that close, or stalled
            if np.linalg.norm(target - eef) < 0.012 or self.timer > 40:
                self.phase, self.timer = "close", 0
            return _move(eef, target, -1.0, gain=6.0)
        if self.phase == "close":
            self.timer += 1
            if self.timer >= self.close_steps:
                self.phase, self.lift_from = "lift", eef.copy()
            return _move(eef, eef, 1.0)
        return self.after_lift(eef)


class LiftExpert(_PickExpert):
    def object_pos(self) -> np.ndarray:
        return np.array(self.env.sim.data.body_xpos[self.env.cube_body_id])

    def after_lift(self, eef: np.ndarray) -> np.ndarray:
        return _move(eef, self.lift_from + [0, 0, 0.15], 1.0)


class CanExpert(_PickExpert):
    """PickPlaceCan: lift the can, carry it above its bin at a safe height, lower it, release."""

    carry_height = 1.05

    def object_pos(self) -> np.ndarray:
        env = self.env
        return np.array(env.sim.data.body_xpos[env.obj_body_id["Can"]])

    def bin_target(self) -> np.ndarray:
        env = self.env
        return np.array(env.target_bin_placements[env.object_to_id["can"]])

    def after_lift(self, eef: np.ndarray) -> np.ndarray:
        goal = self.bin_target()
        if self.phase == "lift":
            target = np.array([eef[0], eef[1], self.carry_height])
            if abs(eef[2] - self.carry_height) < 0.02:
                self.phase = "carry"
            return _move(eef, target, 1.0)
        if self.phase == "carry":
            target = np.array([goal[0], goal[1], self.carry_height])
            if np.linalg.norm(target[:2] - eef[:2]) < 0.015:
                self.phase = "lower"
            return _move(eef, target, 1.0)
        if self.phase == "lower":
            target = np.array([goal[0], goal[1], goal[2] + 0.12])
            if abs(eef[2] - target[2]) < 0.015:
                self.phase, self.timer = "release", 0
            return _move(eef, target, 1.0)
        self.timer += 1
        return _move(eef, eef, -1.0)


EXPERTS = {"Lift": LiftExpert, "PickPlaceCan": CanExpert}
