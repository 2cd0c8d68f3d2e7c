"""Scripted experts for robosuite Lift, PickPlaceCan and NutAssemblySquare (Panda, OSC_POSE), as small state
machines.

They read the simulator's true object poses (not the policy's observation) and command end-effector
position deltas in the controller's [-1, 1] input box (1 = the controller's 5 cm output limit per step),
the gripper at -1 (open) / +1 (closed), and no rotation except a turn about the vertical (Square's nut).
Their job is to make real robomimic-format files on machines that cannot download the Hub ones;
``membot record robosuite`` reports their success rate.
"""

from __future__ import annotations

import numpy as np

GAIN = 10.0  # position error (m) -> action; saturates beyond 10 cm
YAW_GAIN = 3.0  # yaw error (rad) -> action about the vertical (1 = the controller's 0.5 rad limit per step)


def _move(eef: np.ndarray, target: np.ndarray, gripper: float, gain: float = GAIN, yaw: float = 0.0) -> np.ndarray:
    action = np.zeros(7, dtype=np.float32)
    action[:3] = np.clip((target - eef) * gain, -1.0, 1.0)
    action[5] = np.clip(yaw * YAW_GAIN, -1.0, 1.0)
    action[6] = gripper
    return action


def wrap_angle(angle: float | np.ndarray, period: float) -> float | np.ndarray:
    """``angle`` into [-period / 2, period / 2)."""
    return (angle + period / 2) % period - period / 2


def quat_yaw(quat_xyzw: np.ndarray) -> float | np.ndarray:
    """The turn about the vertical of an x y z w quaternion, or of each row of an array of them."""
    x, y, z, w = np.asarray(quat_xyzw).T
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _turn(v: np.ndarray, yaw: float) -> np.ndarray:
    """``v`` turned by ``yaw`` about the vertical."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


class _ScriptedExpert:
    """A state machine over the simulator. ``eef`` and ``object_pos`` (and Square's ``object_quat``) are the poses
    it reads, so that the sweep's observed expert can read them from a frame instead."""

    def __init__(self, env):
        self.env = env
        self.reset()

    def reset(self) -> None:
        self.phase, self.timer = "approach", 0

    def eef(self) -> np.ndarray:
        robot = self.env.robots[0]
        return np.array(self.env.sim.data.site_xpos[robot.eef_site_id["right"]])

    def object_pos(self) -> np.ndarray:
        raise NotImplementedError


class _PickExpert(_ScriptedExpert):
    """approach above -> descend -> close -> lift, then task-specific phases."""

    hover = 0.10
    grasp_depth = 0.0
    close_steps = 12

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


class SquareExpert(_ScriptedExpert):
    """NutAssemblySquare: turn the hand to the nut's handle, grasp it, lift, carry the nut's centre over the square
    peg and turn it to a quarter turn that fits, hold just above the peg until centred, lower, release.

    With the handle pointing away from the robot (nut yaw 0) the held nut tilts and jams on the peg's top (7 of 8
    such tries failed), so the expert turns it to the nearest of the other three quarter turns."""

    hover = 0.10
    carry_height = 1.02
    above_peg = 0.96  # the nut's centre, just above the peg's top (about 0.93)
    grip_inward = 0.01  # grasp the handle this far from its site toward the nut
    turn_rate = 0.3  # the largest turn action while holding the nut
    fits = np.array([np.pi / 2, np.pi, -np.pi / 2])

    def hand_yaw(self) -> float:
        m = self.env.sim.data.site_xmat[self.env.robots[0].eef_site_id["right"]].reshape(3, 3)
        return float(np.arctan2(m[1, 0], m[0, 0]))

    def _body(self) -> int:
        return self.env.obj_body_id["SquareNut"]

    def object_pos(self) -> np.ndarray:
        return np.array(self.env.sim.data.body_xpos[self._body()])

    def object_quat(self) -> np.ndarray:
        """The nut's orientation, x y z w (robosuite's observation order; MuJoCo's own is w x y z)."""
        return np.roll(self.env.sim.data.body_xquat[self._body()], -1)

    def nut(self) -> tuple[np.ndarray, np.ndarray, float]:
        """The nut's centre, its handle and its yaw, from ``object_pos`` and ``object_quat``: the handle is placed
        by its offset in the nut's own frame (from the simulator), as it lies flat on the table."""
        env = self.env
        site = env.sim.model.site_name2id(next(n for n in env.nuts if n.name == "SquareNut").important_sites["handle"])
        # the simulator's pose (SquareExpert's methods, which an observed expert overrides with the frame's)
        true_centre, true_yaw = SquareExpert.object_pos(self), quat_yaw(SquareExpert.object_quat(self))
        local = _turn(env.sim.data.site_xpos[site] - true_centre, -true_yaw)
        centre, yaw = self.object_pos(), quat_yaw(self.object_quat())
        return centre, centre + _turn(local, yaw), yaw

    def act(self) -> np.ndarray:
        eef = self.eef()
        centre, handle, nut_yaw = self.nut()
        if self.phase in ("approach", "descend"):
            grasp_turn = float(wrap_angle(nut_yaw - self.hand_yaw(), np.pi))  # the hand's x axis along the handle
            toward = (centre - handle) * [1, 1, 0]
            handle = handle + self.grip_inward * toward / max(np.linalg.norm(toward), 1e-6)  # less swing when held
            if self.phase == "approach":
                target = handle + [0, 0, self.hover]
                if np.linalg.norm(target - eef) < 0.01 and abs(grasp_turn) < 0.05:
                    self.phase = "descend"
                return _move(eef, target, -1.0, yaw=grasp_turn)
            self.timer += 1
            if np.linalg.norm(handle - eef) < 0.008 or self.timer > 40:
                self.phase, self.timer = "close", 0
            return _move(eef, handle, -1.0, gain=6.0, yaw=grasp_turn)
        if self.phase == "close":
            self.timer += 1
            if self.timer >= 12:
                self.phase = "lift"
            return _move(eef, eef, 1.0)
        if self.phase == "lift":
            if abs(eef[2] - self.carry_height) < 0.02:
                self.phase = "turn"
            return _move(eef, np.array([eef[0], eef[1], self.carry_height]), 1.0)
        peg = np.array(self.env.sim.data.body_xpos[self.env.peg1_body_id])
        turns = wrap_angle(self.fits - nut_yaw, 2 * np.pi)
        turn = float(turns[np.argmin(np.abs(turns))])
        hand_from_nut = eef - centre  # steer the nut's centre onto the peg, not the hand
        off_centre = np.linalg.norm(centre[:2] - peg[:2])
        held = hand_from_nut[2] <= 0.1  # a dropped nut (or one never held) lies far below the hand
        if self.phase in ("turn", "carry", "above", "insert") and not held:
            self.phase, self.timer = "approach", 0
            return _move(eef, eef, -1.0)

        def hand_for(nut_z: float) -> np.ndarray:
            return np.array([peg[0], peg[1], nut_z]) + hand_from_nut

        if self.phase == "turn":  # in place and slowly: a held nut turned on the move swings and tilts in the grasp
            if abs(turn) < 0.05:
                self.phase = "carry"
            action = _move(eef, np.array([eef[0], eef[1], self.carry_height]), 1.0, yaw=turn)
            action[5] = np.clip(action[5], -self.turn_rate, self.turn_rate)
            return action
        if self.phase == "carry":
            target = hand_for(0.0)
            target[2] = self.carry_height
            if off_centre < 0.01 and abs(turn) < 0.05:
                self.phase, self.timer = "above", 0
            return _move(eef, target, 1.0, yaw=turn)
        if self.phase == "above":
            self.timer += 1
            if (off_centre < 0.003 and abs(turn) < 0.02 and self.timer > 5) or self.timer > 60:
                self.phase, self.timer = "insert", 0
            return _move(eef, hand_for(self.above_peg), 1.0, yaw=turn)
        if self.phase == "insert":
            self.timer += 1
            if centre[2] < 0.86 or self.timer > 60:
                self.phase, self.timer = "release", 0
            elif self.timer > 30 and centre[2] > self.above_peg - 0.02:  # jammed on the peg's top: let go, centred
                self.phase, self.timer = "release", 0
            action = _move(eef, hand_for(self.env.table_offset[2] + 0.01), 1.0, yaw=turn)
            action[2] = np.clip(action[2], -0.15, 0.15)  # slowly down the peg
            return action
        if self.phase == "release":
            self.timer += 1
            if self.timer > 15:
                self.phase = "retreat"
            return _move(eef, eef, -1.0)
        return _move(eef, eef + [0, 0, 0.02], -1.0)


EXPERTS = {"Lift": LiftExpert, "PickPlaceCan": CanExpert, "NutAssemblySquare": SquareExpert}
