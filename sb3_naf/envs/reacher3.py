"""``sb3_naf/Reacher3-v0``: the paper's Reacher (appendix Table 1), a 3-DOF planar arm from random starting
configurations to random target positions."""

from typing import Any

import numpy as np

from sb3_naf.envs.base import NAFMujocoEnv
from sb3_naf.envs.scripted import ScriptedController


class Reacher3Env(NAFMujocoEnv):
    """
    3-DOF planar arm (three 0.1 links, torques ``gear=100`` on each joint, ``dt = 0.02`` s, RK4) moving its fingertip to
    a random target. Horizon: 100 steps (at registration).

    - Start: joint 0 uniform in [-pi, pi], joints 1, 2 uniform in [-2.5, 2.5] rad, joint velocities N(0, 0.1^2);
      target uniform in the annulus 0.05 <= |target| <= 0.28 around the base (reach 0.31).
    - Observation (13): cos q (3), sin q (3), q_dot (3), target xy (2), fingertip - target xy (2).
    - Reward: -|fingertip - target| (``reward_dist``) - ctrl_cost_weight * |u|^2 (``reward_ctrl``), distances from
      the state after the step. ``info["is_success"]``: fingertip within ``success_distance`` of the target.

    With ``target`` and ``start_noise`` it is the fixed-target Reacher of the paper's experiments with local linear
    models (Sec. 5.3; ``sb3_naf/Reacher3FixedTarget-v0``): the target is always ``target`` and the joints start
    uniform in ``start_qpos +- start_noise`` with zero velocities: a low-variance initial state.

    :param ctrl_cost_weight: weight of the squared-action penalty
    :param success_distance: distance (m) counted as reached
    :param target: (2,) a fixed target xy (None: random, as above)
    :param start_noise: joints start uniform in ``start_qpos +- start_noise`` rad, velocities zero (None: the random
        start above)
    :param start_qpos: (3,) the nominal start of the joints when ``start_noise`` is given
    """

    xml_file = "reacher3.xml"
    frame_skip = 2
    default_camera_config = {"distance": 1.0, "elevation": -90.0, "azimuth": 90.0, "lookat": np.array([0.0, 0.0, 0.0])}

    def __init__(
        self,
        ctrl_cost_weight: float = 0.1,
        success_distance: float = 0.02,
        target: tuple[float, float] | None = None,
        start_noise: float | None = None,
        start_qpos: tuple[float, float, float] = (0.0, 0.0, 0.0),
        **kwargs: Any,
    ) -> None:
        self.ctrl_cost_weight = ctrl_cost_weight
        self.success_distance = success_distance
        if target is not None and not 0.0 < float(np.linalg.norm(target)) <= 0.3:
            raise ValueError(f"target must be within the arm's reach (0 < |target| <= 0.3), got {target}")
        if start_noise is not None and start_noise < 0:
            raise ValueError(f"start_noise must be >= 0, got {start_noise}")
        self.target = None if target is None else np.asarray(target, dtype=np.float64)
        self.start_noise = start_noise
        self.start_qpos = np.asarray(start_qpos, dtype=np.float64)
        super().__init__(
            ctrl_cost_weight=ctrl_cost_weight,
            success_distance=success_distance,
            target=target,
            start_noise=start_noise,
            start_qpos=start_qpos,
            **kwargs,
        )
        self._tip = self.model.site("fingertip").id
        self.arm_dofs = np.arange(3)

    def _tip_and_target(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tip = self.site_positions(states, [self.model.site("fingertip").id])[:, 0, :2]
        return tip, self.state_qpos(states)[:, 3:5]

    def observation_from_state(self, states: np.ndarray) -> np.ndarray:
        qpos, qvel = self.state_qpos(states), self.state_qvel(states)
        tip, target = self._tip_and_target(states)
        q = qpos[:, :3]
        return np.concatenate([np.cos(q), np.sin(q), qvel[:, :3], target, tip - target], axis=1)

    def reward_terms(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> dict[str, np.ndarray]:
        tip, target = self._tip_and_target(next_states)
        return {
            "reward_dist": -np.linalg.norm(tip - target, axis=1),
            "reward_ctrl": -self.ctrl_cost_weight * np.sum(np.square(actions), axis=1),
        }

    def _step_info(self, next_state: np.ndarray) -> dict[str, Any]:
        tip, target = self._tip_and_target(next_state[None])
        return {"is_success": bool(np.linalg.norm(tip - target) < self.success_distance)}

    def reset_model(self) -> np.ndarray:
        qpos = np.zeros(self.model.nq)
        qvel = np.zeros(self.model.nv)
        # the random start's draws in a fixed order (joints, then target), which the recorded Reacher3-v0 results rest on
        if self.start_noise is None:
            qpos[0] = self.np_random.uniform(-np.pi, np.pi)
            qpos[1:3] = self.np_random.uniform(-2.5, 2.5, size=2)
        else:
            qpos[:3] = self.start_qpos + self.np_random.uniform(-self.start_noise, self.start_noise, size=3)
        if self.target is None:
            radius = np.sqrt(self.np_random.uniform(0.05**2, 0.28**2))
            angle = self.np_random.uniform(-np.pi, np.pi)
            qpos[3:5] = radius * np.cos(angle), radius * np.sin(angle)
        else:
            qpos[3:5] = self.target
        if self.start_noise is None:
            qvel[:3] = 0.1 * self.np_random.standard_normal(3)
        self.set_state(qpos, qvel)
        return self._get_obs()

    def make_scripted_controller(self) -> ScriptedController:
        return Reacher3Scripted(self)


class Reacher3Scripted(ScriptedController):
    """Task-space reaching of the fingertip to the target (damped least squares + joint-velocity tracking)."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        target = self.data.qpos[3:5]
        u = self.reach(self.env._tip, target, self.env.arm_dofs, kp=8.0, gain=20.0)
        return np.clip(u, -1.0, 1.0).astype(np.float32)
