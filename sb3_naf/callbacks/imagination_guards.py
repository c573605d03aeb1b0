"""
The guards of :class:`~sb3_naf.callbacks.ImaginationRolloutCallback` against a learned model it should not trust: the
disagreement cut-off (``max_disagreement``: a rollout ends before a step where the ensemble's members disagree too
much) and the validation check (``max_validation_error``: no rollouts after a refit that predicts the recent real
transitions too badly).
"""

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import BasePolicy

from sb3_naf.dynamics.base import BufferFittedModel, ImaginedRollouts, LearnedDynamicsModel


def cut_by_disagreement(
    rollouts: ImaginedRollouts, dynamics: LearnedDynamicsModel, max_disagreement: float
) -> tuple[ImaginedRollouts, int]:
    """
    Ends each rollout before its first step whose disagreement exceeds ``max_disagreement``; the rollout's last kept
    step is then a truncation (it bootstraps).

    :param rollouts: m rollouts of length l
    :param dynamics: the model that made them (its ``disagreement`` of each step's observation and action)
    :param max_disagreement: the bound, in the units of ``dynamics.disagreement``
    :return: the rollouts with the cut steps marked invalid, and the number of steps cut
    """
    valid = rollouts.valid
    m, length = valid.shape
    spread = np.zeros((m, length))
    flat = rollouts.observations.reshape(m, length, -1)
    spread[valid] = dynamics.disagreement(flat[valid], rollouts.actions[valid])  # type: ignore[index]
    beyond = np.cumsum(spread > max_disagreement, axis=1) > 0  # that step and all after it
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
