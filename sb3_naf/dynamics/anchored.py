"""
Imagination anchored on the real trajectory for a model of observations (``EnsembleModel(anchored_imagination=True)``):
each imagined step is the recorded next observation plus the model's predicted **difference** between the imagined
and the recorded input,

    x_{k+1} = x^real_{t+k+1} + g(x_k, u_k) - g(x^real_{t+k}, u^real_{t+k}),    x_0 = x^real_t,

with g the model's mean prediction of the next observation. Where the imagined input equals the recorded one the step
is the recorded transition exactly; the model's error at the data (its bias, which a free rollout adds at every step)
cancels, and what the model contributes is how the next observation changes with the input. That is what an imagined
row tells the value function beyond the real one. Measured on CartpoleSwingup-v0 against the simulator (central
differences from the recorded states; benchmarks/results/tvlg_fit_CartpoleSwingup-v0.md, medians over the held-out
steps): the ensemble's Jacobian d x' / d u is off by 0.28 of the true response, where the TVLG fit's B_t is off by
1.16 (worse than predicting no response at all).
"""

from collections.abc import Callable

import numpy as np

from sb3_naf.dynamics.base import ImaginationStarts, ImaginedRollouts, RolloutPolicy, reference_continuations

#: (obs (B, n), actions (B, m)) -> (B, n): the model's mean next observation
MeanNext = Callable[[np.ndarray, np.ndarray], np.ndarray]
#: (obs (B, n), actions (B, m), next_obs (B, n)) -> (B,)
TransitionFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def anchored_rollouts(
    starts: ImaginationStarts,
    policy: RolloutPolicy,
    length: int,
    mean_next: MeanNext,
    reward: TransitionFn,
    termination: TransitionFn,
    action_low: np.ndarray,
    action_high: np.ndarray,
    owner: str,
) -> ImaginedRollouts:
    """
    Closed-loop rollouts of ``length`` steps under ``policy``, anchored on each start's recorded continuation (see the
    module). A rollout stops after its first predicted termination and, as a truncation, where its recorded
    continuation ends (the episode's end, or steps not taken yet).

    :param starts: ``m`` starts with ``reference_observations`` (m, >= l + 1, ...) and ``reference_actions``
        (m, >= l, du)
    :param policy: (obs, rollout indices) -> actions in env units
    :param length: l
    :param mean_next: the model's mean next observation g
    :param reward: the reward of an imagined transition
    :param termination: whether an imagined transition terminates
    :param action_low: (du,) the env's action bounds (actions are clipped to them, as the env does)
    :param action_high: (du,)
    :param owner: the model's option, named in the errors
    :return: the rollouts, arrays of shape (m, l, ...)
    """
    obs0 = np.array(starts.observations, dtype=np.float64)
    m, obs_shape = len(obs0), obs0.shape[1:]
    x = obs0.reshape(m, -1)
    du = len(action_low)
    real_obs, real_actions, recorded = reference_continuations(starts, length, x.shape[1], du, owner)
    out = ImaginedRollouts(
        np.zeros((m, length, *obs_shape)),
        np.zeros((m, length, du)),
        np.zeros((m, length)),
        np.zeros((m, length, *obs_shape)),
        np.zeros((m, length), dtype=bool),
        np.zeros((m, length), dtype=bool),
    )
    alive = np.ones(m, dtype=bool)
    for k in range(length):
        alive &= recorded[:, k]
        idx = np.flatnonzero(alive)
        if len(idx) == 0:
            break
        obs_view = x[idx].reshape(len(idx), *obs_shape)
        actions = np.asarray(policy(obs_view, idx), dtype=np.float64).reshape(len(idx), du)
        u = np.clip(actions, action_low, action_high)
        u_real = np.clip(real_actions[idx, k], action_low, action_high)
        # one batched prediction for the imagined and the recorded inputs
        predicted = mean_next(np.concatenate([x[idx], real_obs[idx, k]]), np.concatenate([u, u_real]))
        next_x = real_obs[idx, k + 1] + predicted[: len(idx)] - predicted[len(idx) :]
        terminated = np.asarray(termination(x[idx], u, next_x), dtype=bool)
        out.observations[idx, k] = obs_view
        out.actions[idx, k] = actions
        out.rewards[idx, k] = reward(x[idx], u, next_x)
        out.next_observations[idx, k] = next_x.reshape(len(idx), *obs_shape)
        out.terminated[idx, k] = terminated
        out.valid[idx, k] = True
        x[idx] = next_x
        alive[idx] = ~terminated
    return out
