"""``sb3_naf/AntTarget-v0``: the paper's Ant (appendix Table 1), the four-legged ant moving toward a fixed target from a
fixed starting position and posture."""

from typing import Any

import numpy as np

from sb3_naf.envs.base import NAFMujocoEnv
from sb3_naf.envs.scripted import ScriptedController


class AntTargetEnv(NAFMujocoEnv):
    """
    Gymnasium's ant (``ant.xml``: torso on a free joint, 4 legs with a hip and an ankle hinge each, 8 motors with
    ``gear=150``, RK4, ``dt = 5 x 0.01 = 0.05`` s) walking to the fixed target site at (5, 0). Horizon: 500 steps (at
    registration), 25 s. The episode never terminates, not even when the ant flips over: the horizon truncates, as in
    the paper's task.

    - Start: ant.xml's ``init_qpos`` (upright, ankles at +-1 rad) with the torso at (0, 0, 0.75), feet 0.2 m above
      the floor, plus uniform noise of +-``reset_noise_scale`` on every ``qpos`` entry (the quaternion renormalised)
      and N(0, ``reset_noise_scale``^2) velocities, as Gymnasium's ``Ant-v5``.
    - Observation (29): torso height (1), torso orientation quaternion (4), joint angles (8), all velocities (14: torso
      linear and angular, joints), target - torso xy rotated into the torso's heading frame (2). Like Gymnasium's
      ``Ant-v5`` without the contact forces, plus the target.
    - Reward: progress toward the target, (distance before - distance after) / dt (``reward_progress``, the speed
      toward the target), - ctrl_cost_weight * |u|^2 (``reward_ctrl``), + success_bonus while the torso is within
      ``success_distance`` (xy) of the target after the step (``reward_success``). ``info["is_success"]``: within
      ``success_distance``; ``info["distance"]``: the xy distance of torso and target.

    :param ctrl_cost_weight: weight of the squared-action penalty
    :param success_distance: xy distance (m) of torso and target counted as reached
    :param success_bonus: reward per step within ``success_distance``
    :param reset_noise_scale: scale of the start noise (positions uniform in +-scale, velocities normal with std scale)
    """

    xml_file = "ant_target.xml"
    frame_skip = 5
    default_camera_config = {"distance": 9.0, "elevation": -40.0, "azimuth": 90.0, "lookat": np.array([2.5, 0.0, 0.0])}

    def __init__(
        self,
        ctrl_cost_weight: float = 0.5,
        success_distance: float = 0.5,
        success_bonus: float = 1.0,
        reset_noise_scale: float = 0.1,
        **kwargs: Any,
    ) -> None:
        self.ctrl_cost_weight = ctrl_cost_weight
        self.success_distance = success_distance
        self.success_bonus = success_bonus
        self.reset_noise_scale = reset_noise_scale
        super().__init__(
            ctrl_cost_weight=ctrl_cost_weight,
            success_distance=success_distance,
            success_bonus=success_bonus,
            reset_noise_scale=reset_noise_scale,
            **kwargs,
        )
        # The start posture of ant.xml's "init_qpos" (legs at their rest angles, inside the ankles' 30 .. 70 deg range)
        # rather than qpos0 (ankles at 0, outside their range), but at the torso's height in the model, 0.75: at
        # init_qpos's 0.55 the feet start 0.1 m inside the floor and the contacts throw the ant over.
        self.init_qpos = self.model.numeric("init_qpos").data.copy()
        self.init_qpos[2] = 0.75
        # Hinge joints (qpos 7..14: hip_1, ankle_1, ..., hip_4, ankle_4) driven by the actuators, in actuator order.
        self.actuated_qpos = np.array([self.model.jnt_qposadr[self.model.actuator_trnid[i, 0]] for i in range(self.model.nu)])
        self.actuated_dofs = np.array([self.model.jnt_dofadr[self.model.actuator_trnid[i, 0]] for i in range(self.model.nu)])

    @property
    def target_xy(self) -> np.ndarray:
        """The target's xy, shape (2,): a static site of the model, a constant rather than part of the state."""
        return self.model.site_pos[self.model.site("target").id, :2]

    def _target_in_heading_frame(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        :param states: (B, state_size)
        :return: target - torso xy in the torso's heading frame (B, 2) and the xy distance (B,)
        """
        qpos = self.state_qpos(states)
        delta = self.target_xy - qpos[:, :2]
        w, x, y, z = qpos[:, 3], qpos[:, 4], qpos[:, 5], qpos[:, 6]
        # Heading: the yaw of the torso's x axis (the free joint's quaternion, no kinematics needed).
        yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        cos, sin = np.cos(yaw), np.sin(yaw)
        local = np.stack([cos * delta[:, 0] + sin * delta[:, 1], -sin * delta[:, 0] + cos * delta[:, 1]], axis=1)
        return local, np.linalg.norm(delta, axis=1)

    def observation_from_state(self, states: np.ndarray) -> np.ndarray:
        qpos, qvel = self.state_qpos(states), self.state_qvel(states)
        local, _ = self._target_in_heading_frame(states)
        return np.concatenate([qpos[:, 2:], qvel, local], axis=1)

    def reward_terms(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> dict[str, np.ndarray]:
        _, dist_before = self._target_in_heading_frame(states)
        _, dist_after = self._target_in_heading_frame(next_states)
        return {
            "reward_progress": (dist_before - dist_after) / self.dt,
            "reward_ctrl": -self.ctrl_cost_weight * np.sum(np.square(actions), axis=1),
            "reward_success": self.success_bonus * (dist_after < self.success_distance),
        }

    def _step_info(self, next_state: np.ndarray) -> dict[str, Any]:
        _, dist = self._target_in_heading_frame(next_state[None])
        return {"is_success": bool(dist[0] < self.success_distance), "distance": float(dist[0])}

    def reset_model(self) -> np.ndarray:
        scale = self.reset_noise_scale
        qpos = self.init_qpos + self.np_random.uniform(-scale, scale, size=self.model.nq)
        # A unit quaternion from the start, so the observation of the start state is a valid orientation.
        qpos[3:7] /= np.linalg.norm(qpos[3:7])
        qvel = self.init_qvel + scale * self.np_random.standard_normal(self.model.nv)
        self.set_state(qpos, qvel)
        return self._get_obs()

    def make_scripted_controller(self) -> ScriptedController:
        return AntTargetScripted(self)


class AntTargetScripted(ScriptedController):
    """
    A trot (diagonal legs 1, 3 and 2, 4 in antiphase): sinusoidal hip and ankle position targets tracked by PD on
    the joint positions. The ant is 4-fold symmetric, so the gait is omnidirectional: the hip strokes blend the
    pattern that walks along the torso's x axis with the one that walks along its y axis, by the direction of the
    target in the heading frame, and this steers without turning the torso. Inside a quarter of the success radius it
    stands still on the rest posture.

    :param env: the env
    :param frequency: gait frequency (Hz)
    :param hip_amplitude: hip stroke amplitude (rad; the hips' range is +-30 deg)
    :param ankle_mean: mean ankle angle magnitude (rad; the range is 30 .. 70 deg)
    :param ankle_amplitude: ankle lift amplitude (rad)
    :param kp: PD stiffness, control units per rad
    :param kd: PD damping, control units per rad/s
    :param ramp_time: time (s) over which the gait's amplitudes ramp up from zero after a reset
    :param slow_distance: distance (m) to the target below which the amplitudes shrink in proportion to it
    """

    #: hip stroke signs of legs 1..4 that walk along the torso's +x axis, and along its +y axis
    HIP_X = np.array([1.0, 1.0, -1.0, -1.0])
    HIP_Y = np.array([-1.0, 1.0, 1.0, -1.0])
    #: ankle sign of legs 1..4: ankles 1, 4 range over +30 .. +70 deg, ankles 2, 3 over -70 .. -30 deg (larger = foot down)
    ANKLE_SIGN = np.array([1.0, -1.0, -1.0, 1.0])
    #: leg phases of the trot
    PHASE = np.array([0.0, np.pi, 0.0, np.pi])

    def __init__(
        self,
        env: Any,
        frequency: float = 0.8,
        hip_amplitude: float = 0.5,
        ankle_mean: float = 0.9,
        ankle_amplitude: float = 0.2,
        kp: float = 3.0,
        kd: float = 0.1,
        ramp_time: float = 1.0,
        slow_distance: float = 1.0,
    ) -> None:
        super().__init__(env)
        self.frequency = frequency
        self.hip_amplitude = hip_amplitude
        self.ankle_mean = ankle_mean
        self.ankle_amplitude = ankle_amplitude
        self.kp = kp
        self.kd = kd
        self.ramp_time = ramp_time
        self.slow_distance = slow_distance
        self.t = 0.0

    def reset(self) -> None:
        self.t = 0.0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        local = obs[-2:]
        q_des = np.empty(self.model.nq)
        if np.linalg.norm(local) < 0.25 * self.env.success_distance:
            # At the target: stand on the rest posture.
            q_des[7::2] = 0.0
            q_des[8::2] = self.ANKLE_SIGN * self.ankle_mean
        else:
            beta = np.arctan2(local[1], local[0])
            pattern = np.cos(beta) * self.HIP_X + np.sin(beta) * self.HIP_Y
            # Normalise so that the largest stroke is the full amplitude (the hips' range bounds it).
            pattern /= np.max(np.abs(pattern))
            theta = 2.0 * np.pi * self.frequency * self.t + self.PHASE
            # Ramp the gait in over the first second (the ant lands from its start height; a full stroke at once
            # can throw it over) and shorten the strides on the last metre (no overshoot).
            scale = min(1.0, self.t / self.ramp_time, float(np.linalg.norm(local)) / self.slow_distance)
            q_des[7::2] = scale * self.hip_amplitude * pattern * np.sin(theta)
            # Foot down (larger ankle angle) while the hip strokes backward: the stance half of the cycle.
            q_des[8::2] = self.ANKLE_SIGN * (self.ankle_mean + scale * self.ankle_amplitude * np.cos(theta))
        self.t += self.env.dt
        qpos, dofs = self.env.actuated_qpos, self.env.actuated_dofs
        u = self.kp * (q_des[qpos] - self.data.qpos[qpos]) - self.kd * self.data.qvel[dofs]
        return np.clip(u, -1.0, 1.0).astype(np.float32)
