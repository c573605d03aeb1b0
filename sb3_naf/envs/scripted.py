"""
Hand-written (privileged) controllers for the paper's domains: they read the env's MuJoCo data and show that each
task is solvable, as a reference next to random actions (``benchmarks/domains.py``) and MPC (``benchmarks/mpc.py``).
"""

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np


class ScriptedController:
    """
    Base class: ``controller(obs) -> action`` for one (unwrapped) env; ``reset()`` at each episode start.

    :param env: the env (wrappers are looked through); the controller reads ``env.unwrapped.data``
    """

    def __init__(self, env: gym.Env) -> None:
        unwrapped: Any = env.unwrapped
        self.env: Any = unwrapped
        self.model: mujoco.MjModel = unwrapped.model
        self.data: mujoco.MjData = unwrapped.data

    def reset(self) -> None:
        """Called after each ``env.reset()``."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def predict(
        self, obs: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        """SB3-style ``predict`` for one env: (action, None)."""
        return self(obs), None

    # Helpers ----------------------------------------------------------------------------------------------------
    def site_jacobian(self, site_id: int) -> np.ndarray:
        """:return: translational Jacobian of a site, shape (3, nv), from the env's current kinematics"""
        jacp = np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, self.data, jacp, None, site_id)
        return jacp

    def joint_velocity_control(
        self, qvel_des: np.ndarray, dofs: np.ndarray, gain: float, actuators: np.ndarray | None = None
    ) -> np.ndarray:
        """
        Torques that track joint velocities, in the actuators' control units (divided by the gear).

        :param qvel_des: (len(dofs),) desired joint velocities
        :param dofs: dof indices the actuators drive, in actuator order
        :param gain: torque per unit velocity error
        :param actuators: actuator ids (default: the first len(dofs))
        """
        actuators = np.arange(len(dofs)) if actuators is None else actuators
        torque = gain * (qvel_des - self.data.qvel[dofs])
        return torque / self.model.actuator_gear[actuators, 0]

    def reach(
        self,
        site_id: int,
        target: np.ndarray,
        dofs: np.ndarray,
        kp: float = 10.0,
        gain: float = 50.0,
        damping: float = 1e-3,
        max_speed: float = 2.0,
    ) -> np.ndarray:
        """
        Task-space reaching: desired site velocity kp * (target - site), mapped to joint velocities by damped least
        squares on the site Jacobian and tracked with :meth:`joint_velocity_control`.

        :param site_id: the site to move
        :param target: (2,) or (3,) world position (only the given coordinates are controlled)
        :param dofs: dofs of the actuated joints, in actuator order
        :return: controls for those actuators
        """
        k = len(target)
        jac = self.site_jacobian(site_id)[:k, dofs]
        err = kp * (np.asarray(target) - self.data.site_xpos[site_id, :k])
        qvel_des = jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(k), err)
        qvel_des = np.clip(qvel_des, -max_speed * kp, max_speed * kp)
        return self.joint_velocity_control(qvel_des, dofs, gain)
