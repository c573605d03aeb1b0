"""``sb3_naf/Peg-v0``: the paper's Peg (appendix Table 1), a 3-DOF planar arm inserting the tip of its last link
(the peg) into a fixed slot, from starts perturbed around a nominal configuration away from the slot."""

from functools import cached_property
from typing import Any

import mujoco
import numpy as np

from sb3_naf.envs.base import NAFMujocoEnv
from sb3_naf.envs.scripted import ScriptedController

#: nominal start configuration (rad): the peg points away from the slot, its tip about 0.25 m from the slot's bottom
NOMINAL_QPOS = np.array([-1.2, 1.0, 1.0])
#: half the slot's free width (m), between the inner faces of its side walls (peg.xml)
HOLE_HALF_WIDTH = 0.02
#: distance (m) from joint 2 to the peg's tip site (peg.xml)
PEG_LENGTH = 0.11


class PegEnv(NAFMujocoEnv):
    """
    3-DOF planar arm (three 0.1 links, torques ``gear=100`` on each joint, ``dt = 0.02`` s: 4 implicit-fast steps of
    5 ms) whose last link is a peg (capsule of radius 0.01) that collides with the static walls of a fixed slot
    (0.04 wide, 0.05 deep, bottom at (0.15, 0.2), opening facing -y). Horizon: 100 steps (at registration).

    - Start: joints at :data:`NOMINAL_QPOS` plus uniform noise in [-joint_noise, joint_noise] rad, joint velocities
      N(0, 0.05^2).
    - Observation (13): cos q (3), sin q (3), q_dot (3), peg tip xy (2), peg tip - slot bottom xy (2).
    - Reward: -|tip - bottom| (``reward_dist``) - align_weight * (1 - cos(peg axis, slot axis)) / 2
      (``reward_align``) - ctrl_cost_weight * |u|^2 (``reward_ctrl``) + success_bonus when inserted
      (``reward_success``), all from the state after the step. ``info["is_success"]``: the tip is inside the slot
      (laterally within its walls) and within ``success_depth`` of its bottom.

    :param ctrl_cost_weight: weight of the squared-action penalty
    :param align_weight: weight of the peg / slot misalignment penalty (in [0, align_weight])
    :param success_bonus: reward added at each step the peg is inserted
    :param success_depth: distance (m) from the slot's bottom, along its axis, counted as inserted
    :param joint_noise: half-width (rad) of the uniform start noise around the nominal configuration
    """

    xml_file = "peg.xml"
    frame_skip = 4
    default_camera_config = {"distance": 0.9, "elevation": -90.0, "azimuth": 90.0, "lookat": np.array([0.0, 0.0, 0.0])}

    def __init__(
        self,
        ctrl_cost_weight: float = 0.1,
        align_weight: float = 0.1,
        success_bonus: float = 0.5,
        success_depth: float = 0.015,
        joint_noise: float = 0.15,
        **kwargs: Any,
    ) -> None:
        self.ctrl_cost_weight = ctrl_cost_weight
        self.align_weight = align_weight
        self.success_bonus = success_bonus
        self.success_depth = success_depth
        self.joint_noise = joint_noise
        super().__init__(
            ctrl_cost_weight=ctrl_cost_weight,
            align_weight=align_weight,
            success_bonus=success_bonus,
            success_depth=success_depth,
            joint_noise=joint_noise,
            **kwargs,
        )
        self.arm_dofs = np.arange(3)

    # Model constants, looked up on first use (the base class's __init__ already computes an observation).
    @cached_property
    def _tip(self) -> int:
        """id of the peg-tip site"""
        return self.model.site("peg_tip").id

    @cached_property
    def _peg_base(self) -> int:
        """id of the site at the peg's base (joint 2)"""
        return self.model.site("peg_base").id

    @cached_property
    def _peg_body(self) -> int:
        """id of the last link's body (the peg)"""
        return self.model.body("body2").id

    @cached_property
    def _hole_sites(self) -> np.ndarray:
        """world xy of the static sites ``hole_bottom`` and ``hole_entry``, shape (2, 2)"""
        data = mujoco.MjData(self.model)
        mujoco.mj_kinematics(self.model, data)
        return data.site_xpos[[self.model.site("hole_bottom").id, self.model.site("hole_entry").id], :2].copy()

    @property
    def hole_bottom(self) -> np.ndarray:
        """(2,) xy of the slot's bottom (the inner face of its back wall)"""
        return self._hole_sites[0]

    @property
    def hole_entry(self) -> np.ndarray:
        """(2,) xy of the waypoint on the slot's axis in front of its opening"""
        return self._hole_sites[1]

    @property
    def hole_axis(self) -> np.ndarray:
        """(2,) unit vector along the slot's axis, pointing out of the slot (bottom -> opening)"""
        axis = self._hole_sites[1] - self._hole_sites[0]
        return axis / np.linalg.norm(axis)

    def _tip_and_peg_axis(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        :param states: (B, state_size)
        :return: peg tip xy (B, 2) and the peg's unit axis xy, base -> tip (B, 2)
        """
        tip = self.site_positions(states, [self._tip])[:, 0, :2]
        _, mat = self.body_frames(states, [self._peg_body])
        return tip, mat[:, 0, :2, 0]

    def _inserted(self, tip: np.ndarray) -> np.ndarray:
        """:param tip: (B, 2) peg tip xy :return: (B,) bool, the tip inside the slot near its bottom"""
        rel = tip - self.hole_bottom
        depth = rel @ self.hole_axis
        lateral = rel @ np.array([-self.hole_axis[1], self.hole_axis[0]])
        # Small negative depths allowed: contact penetration into the back wall.
        return (depth > -0.005) & (depth < self.success_depth) & (np.abs(lateral) < HOLE_HALF_WIDTH)

    def observation_from_state(self, states: np.ndarray) -> np.ndarray:
        qpos, qvel = self.state_qpos(states), self.state_qvel(states)
        tip = self.site_positions(states, [self._tip])[:, 0, :2]
        q = qpos[:, :3]
        return np.concatenate([np.cos(q), np.sin(q), qvel[:, :3], tip, tip - self.hole_bottom], axis=1)

    def reward_terms(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> dict[str, np.ndarray]:
        tip, axis = self._tip_and_peg_axis(next_states)
        # The peg is aligned when it points into the slot, i.e. along -hole_axis.
        cos_align = -(axis @ self.hole_axis)
        return {
            "reward_dist": -np.linalg.norm(tip - self.hole_bottom, axis=1),
            "reward_align": -self.align_weight * 0.5 * (1.0 - cos_align),
            "reward_ctrl": -self.ctrl_cost_weight * np.sum(np.square(actions), axis=1),
            "reward_success": self.success_bonus * self._inserted(tip).astype(np.float64),
        }

    def _step_info(self, next_state: np.ndarray) -> dict[str, Any]:
        tip = self.site_positions(next_state[None], [self._tip])[:, 0, :2]
        return {"is_success": bool(self._inserted(tip)[0])}

    def reset_model(self) -> np.ndarray:
        qpos = np.zeros(self.model.nq)
        qpos[:3] = NOMINAL_QPOS + self.np_random.uniform(-self.joint_noise, self.joint_noise, size=3)
        qvel = 0.05 * self.np_random.standard_normal(self.model.nv)
        self.set_state(qpos, qvel)
        return self._get_obs()

    def make_scripted_controller(self) -> ScriptedController:
        return PegScripted(self)


class PegScripted(ScriptedController):
    """
    The peg held along the slot's axis while its tip goes first to the waypoint in front of the slot, then along the
    axis to the bottom. With the peg's angle fixed, the tip target fixes the peg's base (joint 2): task-space PD
    (:meth:`ScriptedController.reach`) of that point with joints 0 and 1, and joint-space PD of joint 2 to the angle.

    :param env: a :class:`PegEnv` (wrappers are looked through)
    """

    def __init__(self, env: Any) -> None:
        super().__init__(env)
        self.phase = 0

    def reset(self) -> None:
        """Start an episode: head for the waypoint in front of the slot."""
        self.phase = 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """:param obs: (13,) observation (unused: the controller reads the env's MuJoCo data) :return: (3,) action"""
        env = self.env
        angle = float(np.arctan2(-env.hole_axis[1], -env.hole_axis[0]))
        tip = self.data.site_xpos[env._tip, :2]
        if self.phase == 0 and np.linalg.norm(tip - env.hole_entry) < 0.005:
            self.phase = 1
        # Aim slightly past the bottom, so that the peg keeps pressing against it.
        target = env.hole_entry if self.phase == 0 else env.hole_bottom - 0.005 * env.hole_axis
        base_target = target - PEG_LENGTH * np.array([np.cos(angle), np.sin(angle)])
        u = np.empty(3)
        u[:2] = self.reach(env._peg_base, base_target, env.arm_dofs[:2], kp=8.0, gain=20.0)
        q = self.data.qpos[:3]
        # Joint 2 sets the peg's world angle q0 + q1 + q2; the wrapped error avoids a turn the long way round.
        angle_err = np.arctan2(np.sin(angle - q.sum()), np.cos(angle - q.sum()))
        u[2:] = self.joint_velocity_control(np.array([8.0 * angle_err]), env.arm_dofs[2:], 20.0, np.array([2]))
        return np.clip(u, -1.0, 1.0).astype(np.float32)
