"""
The guards of :class:`~sb3_naf.callbacks.ImaginationRolloutCallback` against a learned model it should not trust: the
disagreement cut-off (``max_disagreement``: a rollout ends before a step where the ensemble's members disagree too
much) and the validation check (``max_validation_error``: no rollouts after a refit that predicts the recent real
transitions too badly).
"""

from typing import Any

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import BasePolicy

from sb3_naf.dynamics.base import BufferFittedModel, ImaginedRollouts, LearnedDynamicsModel


def rollout_disagreement(rollouts: ImaginedRollouts, dynamics: Any, time_steps: np.ndarray) -> np.ndarray | None:
    """
    The model's ``disagreement`` at each valid step of the rollouts, on the model's own states: the observations, or
    [x, t] with t = the start's time step + k for a model on time-indexed states (``states_from_observations``: TVLG).

    :param rollouts: m rollouts of length l
    :param dynamics: the model that made them
    :param time_steps: (m,) the starts' time steps
    :return: (m, l), NaN at invalid steps; None for a model that does not measure its disagreement
    """
    measure = getattr(dynamics, "disagreement", None)
    if not callable(measure):
        return None  # a model without the measure (the simulator used as a model)
    valid = rollouts.valid
    m, length = valid.shape
    flat = rollouts.observations.reshape(m, length, -1)[valid]
    if not valid.any():
        return np.full((m, length), np.nan)
    to_states = getattr(dynamics, "states_from_observations", None)
    if callable(to_states):
        time = np.asarray(time_steps).reshape(m, 1) + np.arange(length)[None]
        flat = to_states(flat, time[valid])
    values = measure(flat, rollouts.actions[valid])
    if values is None:
        return None
    spread = np.full((m, length), np.nan)
    spread[valid] = values
    return spread


def cut_by_disagreement(
    rollouts: ImaginedRollouts, dynamics: LearnedDynamicsModel, max_disagreement: float, time_steps: np.ndarray
) -> tuple[ImaginedRollouts, int]:
    """
    Ends each rollout before its first step whose disagreement exceeds ``max_disagreement``; the rollout's last kept
    step is then a truncation (it bootstraps).

    :param rollouts: m rollouts of length l
    :param dynamics: the model that made them (its ``disagreement`` of each step's state and action)
    :param max_disagreement: the bound, in the units of ``dynamics.disagreement``
    :param time_steps: (m,) the starts' time steps (the time index of a time-indexed model's states)
    :return: the rollouts with the cut steps marked invalid, and the number of steps cut
    """
    valid = rollouts.valid
    spread = rollout_disagreement(rollouts, dynamics, time_steps)
    assert spread is not None, "max_disagreement needs a model that measures its disagreement"
    beyond = np.cumsum(np.nan_to_num(spread, nan=0.0) > max_disagreement, axis=1) > 0  # that step and all after it
    kept = valid & ~beyond
    return rollouts._replace(valid=kept, terminated=rollouts.terminated & kept), int((valid & beyond).sum())


def validation_error(dynamics: BufferFittedModel, buffer: ReplayBuffer, policy: BasePolicy, validation_size: int) -> float:
    """
    :param dynamics: the model to check
    :param buffer: the real replay buffer (actions stored scaled to [-1, 1])
    :param policy: the algorithm's policy (its ``unscale_action`` gives env actions)
    :param validation_size: real transitions checked, the newest ones (rounded up to whole rows of ``n_envs``)
    :return: the RMS error of the model's mean one-step prediction on the newest real transitions, per observation
        dimension in units of the real observations' std
    """
    size = buffer.size()
    count = min(size, int(np.ceil(validation_size / buffer.n_envs)))
    rows = (buffer.pos - 1 - np.arange(count)) % buffer.buffer_size  # the newest rows, also once the ring wrapped
    n = len(rows) * buffer.n_envs
    obs = buffer.observations[rows].reshape(n, -1).astype(np.float64)
    next_obs = buffer.next_observations[rows].reshape(n, -1).astype(np.float64)
    actions = np.asarray(policy.unscale_action(buffer.actions[rows].reshape(n, -1)), dtype=np.float64)
    real = buffer.observations[:size].reshape(size * buffer.n_envs, -1)
    scale = np.maximum(real.std(axis=0), 1e-8)
    error = (dynamics.mean_prediction(obs, actions) - next_obs) / scale
    return float(np.sqrt(np.mean(error**2)))


def rollouts_paused(validation_error: float, max_validation_error: float | None) -> bool:
    """Whether the last refit's validation error (NaN before the first check) exceeds ``max_validation_error``
    (None: never paused)."""
    return max_validation_error is not None and not validation_error <= max_validation_error
