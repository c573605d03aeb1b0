"""``sb3_naf/Gripper-v0`` and ``sb3_naf/GripperM-v0``: the paper's Gripper and mobile Gripper (appendix Table 1), a
3-DOF planar arm with a two-finger gripper that grasps a puck and carries it to a fixed target; in GripperM the arm
sits on a mobile platform and the target is out of the fixed arm's reach."""

from typing import Any, ClassVar

import mujoco
import numpy as np

from sb3_naf.envs.base import NAFMujocoEnv
from sb3_naf.envs.scripted import ScriptedController


def _wrap(angle: np.ndarray | float) -> np.ndarray | float:
    """:return: the angle wrapped to [-pi, pi)"""
    return (angle + np.pi) % (2 * np.pi) - np.pi


class GripperEnv(NAFMujocoEnv):
    """
    3-DOF planar arm (links 0.15 and 0.12, a hand with the wrist joint; torques ``gear=1.5``) in the horizontal plane
    with a parallel two-finger gripper (one tendon motor, ``gear=4`` N, +1 opens, -1 closes; the fingers are coupled
    by a joint equality). A puck (cylinder, radius 0.02, 0.05 kg, damped slide x / y joints) must be grasped and
    moved to a fixed target site at (0, 0.24). ``dt = 0.02`` s (timestep 0.004, implicit-fast), horizon 200 steps
    (at registration).

    - Start: arm joints at the home pose (1.0, -1.8, 1.3) rad + U(-0.1, 0.1), joint velocities N(0, 0.05^2);
      fingers half open (0.02 + U(-0.005, 0.005) m each); puck uniform in the square (0.22, -0.08) +- 0.03.
    - Observation (24): cos / sin of the hinges (6), finger slide positions (2), robot joint velocities (5),
      gripper-centre xy (2), finger opening (1), puck xy (2), puck velocity (2), puck - gripper centre (2),
      puck - target (2).
    - Reward: -reach_weight * |puck - gripper centre| (``reward_reach``) - |puck - target| (``reward_dist``)
      - ctrl_cost_weight * |u|^2 (``reward_ctrl``) + success_bonus if |puck - target| < success_distance
      (``reward_success``), all from the state after the step. ``info["is_success"]``: the puck within
      ``success_distance`` of the target.

    :param reach_weight: weight of the gripper-to-puck distance (the shaping term)
    :param ctrl_cost_weight: weight of the squared-action penalty
    :param success_distance: puck-to-target distance (m) counted as success
    :param success_bonus: reward per step while successful
    """

    xml_file = "gripper.xml"
    frame_skip = 5
    default_camera_config = {"distance": 1.05, "elevation": -90.0, "azimuth": 90.0, "lookat": np.array([0.0, 0.0, 0.0])}
    #: slide joints of the mobile platform (none: the arm's base is fixed)
    platform_joints: ClassVar[tuple[str, ...]] = ()
    #: the arm's hinge joints (shoulder, elbow, wrist)
    hinge_joints: ClassVar[tuple[str, ...]] = ("joint0", "joint1", "wrist")
    #: home pose of the hinges at the start (rad)
    home_pose: ClassVar[tuple[float, ...]] = (1.0, -1.8, 1.3)
    #: centre and half width (m) of the square the puck starts in
    object_start_center: ClassVar[tuple[float, float]] = (0.22, -0.08)
    object_start_half_width: ClassVar[float] = 0.03

    def __init__(
        self,
        reach_weight: float = 0.2,
        ctrl_cost_weight: float = 0.02,
        success_distance: float = 0.03,
        success_bonus: float = 0.5,
        **kwargs: Any,
    ) -> None:
        self.reach_weight = reach_weight
        self.ctrl_cost_weight = ctrl_cost_weight
        self.success_distance = success_distance
        self.success_bonus = success_bonus
        super().__init__(
            reach_weight=reach_weight,
            ctrl_cost_weight=ctrl_cost_weight,
            success_distance=success_distance,
            success_bonus=success_bonus,
            **kwargs,
        )

    # Model layout (static, from the model; computed on first use because the base class's __init__ already needs it)
    @property
    def layout(self) -> dict[str, Any]:
        """
        :return: qpos / dof indices of the model's parts (``platform_q``, ``hinge_q``, ``finger_q``, ``object_q`` and
            the matching ``*_dof``; ``robot_dof`` = platform, hinge and finger dofs, in actuator order), site ids
            (``grip``), the static target position ``target`` (2,) and the closed finger gap ``closed_gap``
        """
        if "_layout" not in self.__dict__:
            model = self.model

            def qpos_ids(names: tuple[str, ...]) -> np.ndarray:
                return np.array([model.joint(name).qposadr[0] for name in names], dtype=int)

            def dof_ids(names: tuple[str, ...]) -> np.ndarray:
                return np.array([model.joint(name).dofadr[0] for name in names], dtype=int)

            fingers, obj = ("finger_l", "finger_r"), ("object_x", "object_y")
            self.__dict__["_layout"] = {
                "platform_q": qpos_ids(self.platform_joints),
                "hinge_q": qpos_ids(self.hinge_joints),
                "finger_q": qpos_ids(fingers),
                "object_q": qpos_ids(obj),
                "object_dof": dof_ids(obj),
                "platform_dof": dof_ids(self.platform_joints),
                "hinge_dof": dof_ids(self.hinge_joints),
                "finger_dof": dof_ids(fingers),
                "robot_dof": dof_ids(self.platform_joints + self.hinge_joints + fingers),
                "grip": model.site("grip").id,
                # The target site is a child of the world body: its model position is its world position.
                "target": model.site("target").pos[:2].copy(),
                # Finger gap at q = 0: the finger bodies' offsets across the hand.
                "closed_gap": float(model.body("finger_l").pos[1] - model.body("finger_r").pos[1]),
            }
        return self.__dict__["_layout"]

    @property
    def target_position(self) -> np.ndarray:
        """:return: the fixed target's xy, shape (2,)"""
        return self.layout["target"]

    def _positions(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:param states: (B, state_size) :return: gripper-centre xy (B, 2) and puck xy (B, 2)"""
        grip = self.site_positions(states, [self.layout["grip"]])[:, 0, :2]
        return grip, self.state_qpos(states)[:, self.layout["object_q"]]

    def observation_from_state(self, states: np.ndarray) -> np.ndarray:
        layout = self.layout
        qpos, qvel = self.state_qpos(states), self.state_qvel(states)
        grip, obj = self._positions(states)
        hinges = qpos[:, layout["hinge_q"]]
        slides = qpos[:, np.concatenate([layout["platform_q"], layout["finger_q"]])]
        opening = layout["closed_gap"] + qpos[:, layout["finger_q"]].sum(axis=1, keepdims=True)
        return np.concatenate(
            [
                np.cos(hinges),
                np.sin(hinges),
                slides,
                qvel[:, layout["robot_dof"]],
                grip,
                opening,
                obj,
                qvel[:, layout["object_dof"]],
                obj - grip,
                obj - self.target_position,
            ],
            axis=1,
        )

    def reward_terms(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> dict[str, np.ndarray]:
        grip, obj = self._positions(next_states)
        dist = np.linalg.norm(obj - self.target_position, axis=1)
        return {
            "reward_reach": -self.reach_weight * np.linalg.norm(obj - grip, axis=1),
            "reward_dist": -dist,
            "reward_ctrl": -self.ctrl_cost_weight * np.sum(np.square(actions), axis=1),
            "reward_success": self.success_bonus * (dist < self.success_distance).astype(np.float64),
        }

    def _step_info(self, next_state: np.ndarray) -> dict[str, Any]:
        obj = next_state[self._qpos_slice][self.layout["object_q"]]
        return {"is_success": bool(np.linalg.norm(obj - self.target_position) < self.success_distance)}

    def reset_model(self) -> np.ndarray:
        layout = self.layout
        qpos = np.zeros(self.model.nq)
        qvel = np.zeros(self.model.nv)
        # The platform (GripperM) starts near the origin; the puck region is in world coordinates.
        qpos[layout["platform_q"]] = self.np_random.uniform(-0.02, 0.02, size=len(layout["platform_q"]))
        qpos[layout["hinge_q"]] = np.asarray(self.home_pose) + self.np_random.uniform(-0.1, 0.1, size=3)
        # Both fingers alike: the equality constraint q_r = q_l holds from the start.
        qpos[layout["finger_q"]] = 0.02 + self.np_random.uniform(-0.005, 0.005)
        half = self.object_start_half_width
        qpos[layout["object_q"]] = np.asarray(self.object_start_center) + self.np_random.uniform(-half, half, size=2)
        qvel[layout["hinge_dof"]] = 0.05 * self.np_random.standard_normal(3)
        self.set_state(qpos, qvel)
        return self._get_obs()

    def make_scripted_controller(self) -> ScriptedController:
        return GripperScripted(self)


class GripperMEnv(GripperEnv):
    """
    The Gripper task with the arm on a mobile platform (1 kg, damped slide x / y joints within the arena, forces
    ``gear=5``), target at (0.45, 0.45): 0.64 m from the platform's start, out of the arm's reach (0.355 m), so the
    platform must move. Horizon 200 steps (at registration).

    - Start: as :class:`GripperEnv`, platform uniform in (-0.02, 0.02)^2.
    - Observation (28): cos / sin of the hinges (6), platform and finger slide positions (4), robot joint velocities
      (platform, hinges, fingers: 7), gripper-centre xy (2), finger opening (1), puck xy (2), puck velocity (2),
      puck - gripper centre (2), puck - target (2).
    - Actions (6): platform x / y forces, 3 joint torques, gripper. Reward and success as :class:`GripperEnv`.
    """

    xml_file = "gripper_m.xml"
    default_camera_config = {"distance": 1.75, "elevation": -90.0, "azimuth": 90.0, "lookat": np.array([0.2, 0.2, 0.0])}
    platform_joints = ("base_x", "base_y")


class GripperScripted(ScriptedController):
    """
    Grasp, carry, hold, with phases:

    1. ``approach``: gripper open, move the gripper centre to a pre-grasp point 5 cm behind the puck on the line from
       the shoulder, the hand pointing along that line (so the open fingers come around the puck);
    2. ``insert``: move the gripper centre onto the puck;
    3. ``close``: close the fingers for a few steps while holding still;
    4. ``carry``: fingers closed, move the gripper centre to the target in small polar steps around the shoulder
       (a swing rather than a straight cut past the base), hand radial; then hold. With a platform (GripperM), the
       platform drives to 0.22 m before the target while the arm reaches as far toward the target as it can.

    If the puck slips out of the grasp, it starts over at ``approach``. The arm is controlled in task space (x, y and
    hand angle) by damped least squares on the gripper-site Jacobian and joint-velocity tracking.
    """

    #: pre-grasp offset behind the puck (m)
    pregrasp_offset = 0.05
    #: gripper radius around the shoulder the arm carries at (m)
    carry_radius = (0.15, 0.27)
    #: platform-to-target distance the platform drives to (m)
    platform_standoff = 0.22

    def __init__(self, env: Any) -> None:
        super().__init__(env)
        self.layout = self.env.layout
        self._shoulder = self.model.body("body0").id
        self._base = self.model.body("base").id if len(self.layout["platform_dof"]) else -1
        self.reset()

    def reset(self) -> None:
        """Start over with the approach; remember where the platform should wait."""
        self.phase = "approach"
        self.close_steps = 0
        self.platform_home = self.data.xpos[self._base, :2].copy() if self._base >= 0 else None

    def _hand(self) -> tuple[np.ndarray, float]:
        """:return: gripper-centre xy (2,) and the hand's heading (rad)"""
        grip = self.layout["grip"]
        mat = self.data.site_xmat[grip]
        return self.data.site_xpos[grip, :2].copy(), float(np.arctan2(mat[3], mat[0]))

    def arm_control(self, goal: np.ndarray, heading: float, kp: float = 8.0, max_speed: float = 0.4) -> np.ndarray:
        """
        :param goal: (2,) gripper-centre goal (world xy)
        :param heading: goal heading of the hand (rad)
        :return: (3,) hinge controls (torque / gear)
        """
        dofs = self.layout["hinge_dof"]
        grip, angle = self._hand()
        jacp, jacr = np.zeros((3, self.model.nv)), np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, self.data, jacp, jacr, self.layout["grip"])
        jac = np.vstack([jacp[:2, dofs], jacr[2:3, dofs]])
        vel = kp * (goal - grip)
        speed = np.linalg.norm(vel)
        if speed > max_speed:
            vel *= max_speed / speed
        if self._base >= 0:
            # The platform's own motion moves the gripper too: ask the arm only for the rest.
            vel = vel - self.data.qvel[self.layout["platform_dof"]]
        task_vel = np.concatenate([vel, [kp * _wrap(heading - angle)]])
        qvel_des = jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(3), task_vel)
        qvel_des = np.clip(qvel_des, -3.0, 3.0)
        # Feed-forward of the joint damping plus velocity feedback.
        torque = self.model.dof_damping[dofs] * qvel_des + 1.0 * (qvel_des - self.data.qvel[dofs])
        return torque / self.model.actuator_gear[self._hinge_actuators, 0]

    @property
    def _hinge_actuators(self) -> np.ndarray:
        """:return: (3,) ids of the hinge motors (after the platform's, if any)"""
        return len(self.layout["platform_dof"]) + np.arange(3)

    def platform_control(self, goal: np.ndarray, kp: float = 4.0, max_speed: float = 0.45) -> np.ndarray:
        """:param goal: (2,) platform goal (world xy) :return: (2,) platform controls (force / gear)"""
        dofs = self.layout["platform_dof"]
        vel = kp * (goal - self.data.xpos[self._base, :2])
        speed = np.linalg.norm(vel)
        if speed > max_speed:
            vel *= max_speed / speed
        force = self.model.dof_damping[dofs] * vel + 20.0 * (vel - self.data.qvel[dofs])
        return force / self.model.actuator_gear[: len(dofs), 0]

    def _carry_goal(self, shoulder: np.ndarray, grip: np.ndarray, target: np.ndarray) -> np.ndarray:
        """:return: the next gripper-centre goal (2,): a small polar step around the shoulder toward the target (the
        target clamped into the carry annulus)"""
        rel = target - shoulder
        dist = np.linalg.norm(rel)
        rel *= np.clip(dist, *self.carry_radius) / max(dist, 1e-9)
        grip_rel = grip - shoulder
        radius, angle = np.linalg.norm(grip_rel), np.arctan2(grip_rel[1], grip_rel[0])
        radius += np.clip(np.linalg.norm(rel) - radius, -0.04, 0.04)
        angle += np.clip(_wrap(np.arctan2(rel[1], rel[0]) - angle), -0.25, 0.25)
        return shoulder + radius * np.array([np.cos(angle), np.sin(angle)])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """
        :param obs: the observation (unused: the controller reads the env's MuJoCo data)
        :return: the action, (4,) or (6,) with a platform
        """
        shoulder = self.data.xpos[self._shoulder, :2].copy()
        grip, _ = self._hand()
        obj = self.data.qpos[self.layout["object_q"]].copy()
        target = self.env.target_position
        line = obj - shoulder
        radial = float(np.arctan2(line[1], line[0]))
        if self.phase == "carry" and np.linalg.norm(obj - grip) > 0.03:
            self.phase, self.close_steps = "approach", 0  # lost the puck: start over
        if self.phase == "approach":
            goal = obj - self.pregrasp_offset * line / max(float(np.linalg.norm(line)), 1e-9)
            _, angle = self._hand()
            if np.linalg.norm(grip - goal) < 0.01 and abs(float(_wrap(radial - angle))) < 0.15:
                self.phase = "insert"
        if self.phase == "insert":
            goal = obj
            if np.linalg.norm(grip - obj) < 0.006:
                self.phase = "close"
        if self.phase == "close":
            goal = obj
            self.close_steps += 1
            if self.close_steps >= 8:
                self.phase = "carry"
        heading = radial
        if self.phase == "carry":
            # Aim the gripper so that the puck, wherever it sits between the fingers, lands on the target.
            goal = self._carry_goal(shoulder, grip, target - (obj - grip))
            heading = float(np.arctan2(goal[1] - shoulder[1], goal[0] - shoulder[0]))
        gripper = 1.0 if self.phase in ("approach", "insert") else -1.0
        action: list[np.ndarray] = [self.arm_control(goal, heading), np.array([gripper])]
        if self._base >= 0:
            if self.phase == "carry":
                to_target = target - self.data.xpos[self._base, :2]
                base_goal = target - self.platform_standoff * to_target / max(float(np.linalg.norm(to_target)), 1e-9)
            else:
                base_goal = self.platform_home
            action.insert(0, self.platform_control(base_goal))
        return np.clip(np.concatenate(action), -1.0, 1.0)
