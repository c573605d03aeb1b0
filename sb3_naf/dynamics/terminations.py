"""
Terminations as functions of observations, for the envs whose rule can be read off the observation: the rules
(``next_obs (B, obs_dim) -> terminated (B,) bool``) that the learned models on observations use
(:class:`~sb3_naf.dynamics.EnsembleModel`, :class:`~sb3_naf.dynamics.TVLGModel`).
"""

import importlib
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_naf.dynamics.rewards import TerminationFn, never_terminates

#: Envs whose episodes end only by time limit.
NEVER_TERMINATING_ENVS = ("Reacher-v5", "Pendulum-v1", "HalfCheetah-v5", "Swimmer-v5", "Pusher-v5")

#: The env kwargs each rule reads, with Gymnasium's defaults (hopper_v5.py, walker2d_v5.py, ant_v5.py).
TERMINATION_KWARGS: dict[str, dict[str, Any]] = {
    "InvertedPendulum-v5": {},
    "Hopper-v5": {
        "terminate_when_unhealthy": True,
        "healthy_state_range": (-100.0, 100.0),
        "healthy_z_range": (0.7, float("inf")),
        "healthy_angle_range": (-0.2, 0.2),
        "exclude_current_positions_from_observation": True,
    },
    "Walker2d-v5": {
        "terminate_when_unhealthy": True,
        "healthy_z_range": (0.8, 2.0),
        "healthy_angle_range": (-1.0, 1.0),
        "exclude_current_positions_from_observation": True,
    },
    "Ant-v5": {
        "terminate_when_unhealthy": True,
        "healthy_z_range": (0.2, 1.0),
        "exclude_current_positions_from_observation": True,
    },
}


def _inverted_pendulum_terminated(next_obs: np.ndarray) -> np.ndarray:
    # InvertedPendulum-v5 step(): terminated = not isfinite(obs).all() or |obs[1]| > 0.2 (obs = [qpos, qvel]).
    return ~(np.isfinite(next_obs).all(axis=1) & (np.abs(next_obs[:, 1]) <= 0.2))


def _open_interval(values: np.ndarray, bounds: tuple[float, float]) -> np.ndarray:
    # min < v < max, as the envs' is_healthy; NaN compares False, so a non-finite state is unhealthy there too.
    return (bounds[0] < values) & (values < bounds[1])


def _never_terminating_domain(env_id: str) -> bool:
    """
    :param env_id: a registered env id
    :return: whether it is one of the paper's ``sb3_naf/`` domains whose class keeps the base class's termination rule
        (never: the horizon truncates), e.g. ``sb3_naf/Peg-v0``, ``sb3_naf/Reacher3FixedTarget-v0``
    """
    if not env_id.startswith("sb3_naf/"):
        return False
    from sb3_naf.envs.base import NAFMujocoEnv

    try:
        entry_point = gym.spec(env_id).entry_point
    except gym.error.Error:
        return False
    if not isinstance(entry_point, str):
        cls = entry_point
    else:
        module, _, name = entry_point.partition(":")
        cls = getattr(importlib.import_module(module), name)
    return isinstance(cls, type) and issubclass(cls, NAFMujocoEnv) and cls.terminated is NAFMujocoEnv.terminated


def observation_termination_fn(env_id: str, env_kwargs: dict[str, Any] | None = None) -> TerminationFn | None:
    """
    The termination rule of a registered env as a function of the next observation, or ``None`` if none is known.

    Known: :data:`NEVER_TERMINATING_ENVS`, the paper's ``sb3_naf/`` domains (none terminates),
    ``InvertedPendulum-v5``, ``Hopper-v5``, ``Walker2d-v5`` and ``Ant-v5``
    (with the env's ``healthy_*`` / ``terminate_when_unhealthy`` / ``exclude_current_positions_from_observation``
    kwargs). Two rules are read from the observation rather than the state: Hopper-v5 checks ``healthy_state_range``
    on the unclipped qvel while its observation clips qvel to [-10, 10] (so velocities beyond +-100 are not seen),
    and Ant-v5 checks ``isfinite`` on the state while the observation lacks the x, y position.

    :param env_id: the env's registered id (``env.spec.id``)
    :param env_kwargs: the kwargs the env was made with (``env.spec.kwargs``); missing ones take Gymnasium's defaults
    :return: next_obs (B, obs_dim) -> terminated (B,) bool
    """
    if env_id in NEVER_TERMINATING_ENVS or _never_terminating_domain(env_id):
        return never_terminates
    if env_id not in TERMINATION_KWARGS:
        return None
    kw = {key: (env_kwargs or {}).get(key, default) for key, default in TERMINATION_KWARGS[env_id].items()}
    if env_id == "InvertedPendulum-v5":
        return _inverted_pendulum_terminated
    if not kw["terminate_when_unhealthy"]:
        return never_terminates
    # obs = [qpos[1:] (or qpos with exclude_current_positions_from_observation=False), qvel, ...]
    offset = 0 if kw["exclude_current_positions_from_observation"] else 1
    if env_id == "Ant-v5":
        # Ant excludes x and y: z = qpos[2] is obs[0] (obs[2] with the positions included).
        z_index = 0 if kw["exclude_current_positions_from_observation"] else 2
        low, high = kw["healthy_z_range"]

        def ant_terminated(next_obs: np.ndarray) -> np.ndarray:
            z = next_obs[:, z_index]
            return ~(np.isfinite(next_obs).all(axis=1) & (low <= z) & (z <= high))  # Ant's range is closed

        return ant_terminated

    def healthy_terminated(next_obs: np.ndarray) -> np.ndarray:
        # z, angle = qpos[1:3]
        healthy = _open_interval(next_obs[:, offset], kw["healthy_z_range"])
        healthy &= _open_interval(next_obs[:, offset + 1], kw["healthy_angle_range"])
        if "healthy_state_range" in kw:  # Hopper: state_vector()[2:] = [qpos[2:], qvel]
            healthy &= _open_interval(next_obs[:, offset + 1 :], kw["healthy_state_range"]).all(axis=1)
        return ~healthy

    return healthy_terminated
