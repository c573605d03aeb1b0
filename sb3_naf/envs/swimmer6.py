"""``sb3_naf/Swimmer6-v0``: the paper's Swimmer6 (appendix Table 1), a six-joint snake in a viscous fluid swimming
from random poses toward a fixed target."""

from typing import Any

import numpy as np

from sb3_naf.envs.base import NAFMujocoEnv
from sb3_naf.envs.scripted import ScriptedController


class Swimmer6Env(NAFMujocoEnv):
    """
    Planar swimmer of seven 0.2 m links and six actuated joints (torques ``gear=2``, joint range +-1.75 rad) in
    MuJoCo's viscous fluid model (density 4000, viscosity 0.1, as Gymnasium's ``swimmer.xml``), ``dt = 0.04`` s
    (RK4, 0.01 s timestep, frame skip 4), swimming its nose to a fixed target 1.5 m from the origin.
    Horizon: 300 steps (12 s, at registration).

    - Start: head position U(-0.1, 0.1)^2 m, heading U(-pi, pi), joint angles U(-1, 1) rad, velocities N(0, 0.05^2);
      the nose starts 1.2 to 1.8 m from the target, in any direction relative to the body.
    - Observation (19): joint angles (6), joint velocities (6), heading cos / sin (2), head velocity in the head frame
      (forward, lateral, angular: 3), target relative to the nose in the head frame (2).
    - Reward: -|nose - target| (``reward_dist``) - ctrl_cost_weight * |u|^2 (``reward_ctrl``) + success_bonus within
      ``success_distance`` (``reward_success``), from the state after the step. ``info["is_success"]``: the nose
      within ``success_distance`` of the target.

    :param ctrl_cost_weight: weight of the squared-action penalty
    :param success_distance: nose-target distance (m) counted as reached
    :param success_bonus: reward per step within ``success_distance``
    """

    xml_file = "swimmer6.xml"
    frame_skip = 4
    default_camera_config = {"distance": 4.6, "elevation": -90.0, "azimuth": 90.0, "lookat": np.array([0.4, 0.0, 0.0])}

    def __init__(
        self, ctrl_cost_weight: float = 0.01, success_distance: float = 0.15, success_bonus: float = 1.0, **kwargs: Any
    ) -> None:
        self.ctrl_cost_weight = ctrl_cost_weight
        self.success_distance = success_distance
        self.success_bonus = success_bonus
        super().__init__(
            ctrl_cost_weight=ctrl_cost_weight, success_distance=success_distance, success_bonus=success_bonus, **kwargs
        )

    def _setup_geometry(self) -> None:
        """Constants of the head frame: nose offset in the head body and the fixed target (called lazily, because
        the base class builds the observation space before ``__init__`` returns)."""
        head = self.model.body("head").id
        self._head_pos = self.model.body_pos[head, :2].copy()
        self._nose_offset = self.model.site_pos[self.model.site("nose").id, :2].copy()
        self.target = self.model.site_pos[self.model.site("target").id, :2].copy()

    def _head_frame(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        :param states: (B, state_size)
        :return: nose world position (B, 2), cos and sin of the heading (B,) each
        """
        if not hasattr(self, "target"):
            self._setup_geometry()
        qpos = self.state_qpos(states)
        # The head body only translates (root_x, root_y) and rotates (root_rot): its frame in closed form, which is
        # several times cheaper than forward kinematics.
        cos, sin = np.cos(qpos[:, 2]), np.sin(qpos[:, 2])
        nose = np.empty((qpos.shape[0], 2))
        nose[:, 0] = self._head_pos[0] + qpos[:, 0] + cos * self._nose_offset[0] - sin * self._nose_offset[1]
        nose[:, 1] = self._head_pos[1] + qpos[:, 1] + sin * self._nose_offset[0] + cos * self._nose_offset[1]
        return nose, cos, sin

    def _nose_distance(self, states: np.ndarray) -> np.ndarray:
        """:return: (B,) distance from the nose to the target"""
        nose, _, _ = self._head_frame(states)
        return np.sqrt(np.sum(np.square(nose - self.target), axis=1))

    def observation_from_state(self, states: np.ndarray) -> np.ndarray:
        qpos, qvel = self.state_qpos(states), self.state_qvel(states)
        nose, cos, sin = self._head_frame(states)
        target = self.target - nose
        obs = np.empty((qpos.shape[0], 19))
        obs[:, 0:6] = qpos[:, 3:]
        obs[:, 6:12] = qvel[:, 3:]
        obs[:, 12], obs[:, 13] = cos, sin
        # World to head frame (rotation by -heading) of the head's linear velocity and of the target offset.
        obs[:, 14] = cos * qvel[:, 0] + sin * qvel[:, 1]
        obs[:, 15] = -sin * qvel[:, 0] + cos * qvel[:, 1]
        obs[:, 16] = qvel[:, 2]
        obs[:, 17] = cos * target[:, 0] + sin * target[:, 1]
        obs[:, 18] = -sin * target[:, 0] + cos * target[:, 1]
        return obs

    def reward_terms(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> dict[str, np.ndarray]:
        dist = self._nose_distance(next_states)
        return {
            "reward_dist": -dist,
            "reward_ctrl": -self.ctrl_cost_weight * np.sum(np.square(actions), axis=1),
            "reward_success": self.success_bonus * (dist < self.success_distance).astype(np.float64),
        }

    def _step_info(self, next_state: np.ndarray) -> dict[str, Any]:
        return {"is_success": bool(self._nose_distance(next_state[None])[0] < self.success_distance)}

    def reset_model(self) -> np.ndarray:
        qpos = np.zeros(self.model.nq)
        qpos[:2] = self.np_random.uniform(-0.1, 0.1, size=2)
        qpos[2] = self.np_random.uniform(-np.pi, np.pi)
        qpos[3:] = self.np_random.uniform(-1.0, 1.0, size=self.model.nq - 3)
        qvel = 0.05 * self.np_random.standard_normal(self.model.nv)
        self.set_state(qpos, qvel)
        return self._get_obs()

    def make_scripted_controller(self) -> ScriptedController:
        return Swimmer6Scripted(self)


class Swimmer6Scripted(ScriptedController):
    """
    Travelling-wave gait with steering: joint i tracks amplitude * sin(2 pi f t - i * phase_lag) + bias by PD
    (the wave runs from head to tail, which pushes the body head first), and the bias, common to all joints, curves
    the body toward the target in proportion to the heading error (target direction from the body's centre minus the
    mean link direction, which averages out the gait's wiggle).

    :param env: the env
    :param amplitude: joint angle amplitude (rad)
    :param frequency: gait frequency (Hz)
    :param phase_lag: phase lag between neighbouring joints (rad)
    :param steer_gain: bias per rad of heading error
    :param max_bias: bias limit (rad)
    :param kp: PD stiffness (N m / rad)
    :param kd: PD damping (N m s / rad)
    :param stop_distance: nose-target distance (m) where the gait stops (latched until the nose drifts beyond
        ``stop_distance + 2 * fade_distance``)
    :param fade_distance: the gait fades out linearly over this distance (m) before ``stop_distance``
    """

    def __init__(
        self,
        env: Any,
        amplitude: float = 0.8,
        frequency: float = 1.5,
        phase_lag: float = 1.0,
        steer_gain: float = 2.0,
        max_bias: float = 0.5,
        kp: float = 5.0,
        kd: float = 0.2,
        stop_distance: float = 0.2,
        fade_distance: float = 0.2,
    ) -> None:
        super().__init__(env)
        self.amplitude, self.frequency, self.phase_lag = amplitude, frequency, phase_lag
        self.steer_gain, self.max_bias = steer_gain, max_bias
        self.kp, self.kd = kp, kd
        self.stop_distance, self.fade_distance = stop_distance, fade_distance
        self.arrived = False
        self.nose = self.model.site("nose").id
        self.links = np.array([self.model.body(name).id for name in ["head"] + [f"link{i}" for i in range(1, 7)]])
        self.target = self.model.site_pos[self.model.site("target").id, :2].copy()
        self.gear = self.model.actuator_gear[:, 0]

    def reset(self) -> None:
        """Forget the arrival latch."""
        self.arrived = False

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        qpos, qvel = self.data.qpos, self.data.qvel
        # Mean link direction and the body's centre (link frames are up to date after step()).
        link_angles = qpos[2] + np.concatenate([[0.0], np.cumsum(qpos[3:])])
        heading = np.arctan2(np.mean(np.sin(link_angles)), np.mean(np.cos(link_angles)))
        centre = np.mean(self.data.xpos[self.links, :2], axis=0)
        to_target = self.target - centre
        error = (np.arctan2(to_target[1], to_target[0]) - heading + np.pi) % (2.0 * np.pi) - np.pi
        # A positive bias on every joint curls the tail counter-clockwise, so the head points clockwise of the body's
        # mean direction and the swimmer turns clockwise: the bias takes the opposite sign of the heading error.
        bias = -np.clip(self.steer_gain * error, -self.max_bias, self.max_bias)
        # Slow down near the target and stop on arrival (the fluid stops the body within a fraction of a stroke); the
        # latch keeps the swimmer from restarting when it coasts a little past the target, and releases only if it
        # drifts well away.
        nose_dist = float(np.linalg.norm(self.target - self.data.site_xpos[self.nose, :2]))
        if nose_dist < self.stop_distance:
            self.arrived = True
        elif nose_dist > self.stop_distance + 2.0 * self.fade_distance:
            self.arrived = False
        fade = np.clip((nose_dist - self.stop_distance) / self.fade_distance, 0.0, 1.0)
        amplitude = 0.0 if self.arrived else self.amplitude * fade
        phase = 2.0 * np.pi * self.frequency * self.data.time - self.phase_lag * np.arange(6)
        q_des = amplitude * np.sin(phase) + bias
        torque = self.kp * (q_des - qpos[3:]) - self.kd * qvel[3:]
        return np.clip(torque / self.gear, -1.0, 1.0)
