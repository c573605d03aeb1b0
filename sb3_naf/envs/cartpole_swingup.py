"""``sb3_naf/CartpoleSwingup-v0``: the paper's Cartpole (appendix Table 1), swinging a pole up from hanging down and
balancing it, with a single force on the cart."""

from typing import Any

import mujoco
import numpy as np

from sb3_naf.envs.base import NAFMujocoEnv
from sb3_naf.envs.scripted import ScriptedController


class CartpoleSwingupEnv(NAFMujocoEnv):
    """
    Cart (1 kg) on a rail limited to ``|x| <= 2`` m with a 1 m, 0.1 kg pole on a hinge; force ``gear=5`` N on the cart,
    ``dt = 0.05`` s (RK4, 0.01 s timestep, frame skip 5). The force is too weak to lift the pole in one swing: the
    swing-up takes a few pumps. Horizon: 200 steps (10 s, at registration).

    - Start: pole hanging down, theta = pi + U(-0.1, 0.1) rad (theta = 0 is upright), cart x ~ U(-0.1, 0.1) m,
      velocities N(0, 0.05^2).
    - Observation (5): cart x, cos theta, sin theta, x_dot, theta_dot.
    - Reward: (1 + cos theta) / 2 (``reward_upright``, in [0, 1]) - cart_cost_weight * x^2 (``reward_cart``)
      - ctrl_cost_weight * u^2 (``reward_ctrl``), from the state after the step. ``info["is_success"]``: the pole
      within ``success_angle`` of upright.

    :param cart_cost_weight: weight of the squared cart position penalty
    :param ctrl_cost_weight: weight of the squared-action penalty
    :param success_angle: angle from upright (rad) counted as balanced
    """

    xml_file = "cartpole_swingup.xml"
    frame_skip = 5
    default_camera_config = {"distance": 6.0, "elevation": -10.0, "azimuth": 90.0, "lookat": np.array([0.0, 0.0, 1.1])}

    def __init__(
        self,
        cart_cost_weight: float = 0.01,
        ctrl_cost_weight: float = 0.01,
        success_angle: float = 0.2,
        **kwargs: Any,
    ) -> None:
        self.cart_cost_weight = cart_cost_weight
        self.ctrl_cost_weight = ctrl_cost_weight
        self.success_angle = success_angle
        super().__init__(
            cart_cost_weight=cart_cost_weight, ctrl_cost_weight=ctrl_cost_weight, success_angle=success_angle, **kwargs
        )

    def _cart_and_angle(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:return: cart position x (B,) and pole angle theta (B,), theta = 0 upright"""
        qpos = self.state_qpos(states)
        return qpos[:, 0], qpos[:, 1]

    def observation_from_state(self, states: np.ndarray) -> np.ndarray:
        x, theta = self._cart_and_angle(states)
        qvel = self.state_qvel(states)
        return np.stack([x, np.cos(theta), np.sin(theta), qvel[:, 0], qvel[:, 1]], axis=1)

    def reward_terms(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> dict[str, np.ndarray]:
        x, theta = self._cart_and_angle(next_states)
        return {
            "reward_upright": 0.5 * (1.0 + np.cos(theta)),
            "reward_cart": -self.cart_cost_weight * np.square(x),
            "reward_ctrl": -self.ctrl_cost_weight * np.sum(np.square(actions), axis=1),
        }

    def _step_info(self, next_state: np.ndarray) -> dict[str, Any]:
        _, theta = self._cart_and_angle(next_state[None])
        return {"is_success": bool(np.cos(theta[0]) > np.cos(self.success_angle))}

    def reset_model(self) -> np.ndarray:
        qpos = np.array([self.np_random.uniform(-0.1, 0.1), np.pi + self.np_random.uniform(-0.1, 0.1)])
        qvel = 0.05 * self.np_random.standard_normal(self.model.nv)
        self.set_state(qpos, qvel)
        return self._get_obs()

    def make_scripted_controller(self) -> ScriptedController:
        return CartpoleSwingupScripted(self)


class CartpoleSwingupScripted(ScriptedController):
    """
    Energy-based swing-up (Astrom & Furuta 2000) switching to LQR balancing near upright.

    Swing-up: the pole's energy relative to upright rest, E = J theta_dot^2 / 2 + m g l (cos theta - 1), changes as
    dE/dt = -m l a theta_dot cos theta under a cart acceleration a, so a = k E theta_dot cos theta (saturated) pumps
    E up to 0, the homoclinic orbit through upright; a weak PD term keeps the cart near the middle of the rail.
    Balance: discrete-time LQR on (x, theta, x_dot, theta_dot), from MuJoCo's finite-difference linearisation at
    upright over one env step (frame_skip substeps with the control held).

    :param env: the env
    :param energy_gain: k of the swing-up law (per J, per rad/s)
    :param balance_angle: |theta| (rad) below which LQR takes over
    """

    def __init__(self, env: Any, energy_gain: float = 20.0, balance_angle: float = 0.5) -> None:
        super().__init__(env)
        self.energy_gain = energy_gain
        self.balance_angle = balance_angle
        pole = self.model.body("pole").id
        self.mass = float(self.model.body_mass[pole])
        self.com = float(np.linalg.norm(self.model.body_ipos[pole]))
        # Inertia about the hinge axis (y): about the CoM plus the parallel-axis term.
        self.inertia = float(self.model.body_inertia[pole, 1]) + self.mass * self.com**2
        self.total_mass = float(np.sum(self.model.body_mass))
        self.gear = float(self.model.actuator_gear[0, 0])
        self.gravity = -float(self.model.opt.gravity[2])
        self.gain = self._lqr_gain(q=np.diag([1.0, 10.0, 0.1, 0.1]), r=np.array([[0.1]]))

    def _lqr_gain(self, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        """
        :param q: (4, 4) state cost
        :param r: (1, 1) control cost
        :return: (1, 4) feedback gain K of u = -K [x, theta, x_dot, theta_dot] for one env step
        """
        # Central finite differences of one env step (frame_skip RK4 substeps, control held) around upright rest, on
        # private data (mjd_transitionFD does not support RK4).
        data = mujoco.MjData(self.model)
        nv, eps = self.model.nv, 1e-6

        def env_step(z: np.ndarray, u: np.ndarray) -> np.ndarray:
            mujoco.mj_resetData(self.model, data)
            data.qpos[:], data.qvel[:], data.ctrl[:] = z[:nv], z[nv:], u
            mujoco.mj_step(self.model, data, nstep=self.env.frame_skip)
            return np.concatenate([data.qpos, data.qvel])

        z0, u0 = np.zeros(2 * nv), np.zeros(self.model.nu)
        a_step = np.stack([(env_step(z0 + eps * e, u0) - env_step(z0 - eps * e, u0)) / (2 * eps) for e in np.eye(2 * nv)], 1)
        b_step = np.stack([(env_step(z0, u0 + eps * e) - env_step(z0, u0 - eps * e)) / (2 * eps) for e in np.eye(len(u0))], 1)
        p = q.copy()
        # Riccati iteration (no scipy here); it converges in a few hundred sweeps for this 4-state system.
        for _ in range(2000):
            gain = np.linalg.solve(r + b_step.T @ p @ b_step, b_step.T @ p @ a_step)
            p = q + a_step.T @ p @ (a_step - b_step @ gain)
        return gain

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x, theta = float(self.data.qpos[0]), float(self.data.qpos[1])
        x_dot, theta_dot = float(self.data.qvel[0]), float(self.data.qvel[1])
        theta_wrapped = (theta + np.pi) % (2.0 * np.pi) - np.pi
        if abs(theta_wrapped) < self.balance_angle:
            u = -float(self.gain[0] @ np.array([x, theta_wrapped, x_dot, theta_dot]))
        else:
            energy = 0.5 * self.inertia * theta_dot**2 + self.mass * self.gravity * self.com * (np.cos(theta) - 1.0)
            accel = self.energy_gain * energy * theta_dot * np.cos(theta)
            accel = np.clip(accel, -4.0, 4.0) - 1.0 * x - 1.0 * x_dot
            u = self.total_mass * accel / self.gear
        return np.clip(np.array([u]), -1.0, 1.0)
