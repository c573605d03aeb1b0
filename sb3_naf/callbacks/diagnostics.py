"""
Diagnostics of imagination with learned models: how far a learned model's rollouts drift from the true simulator
from the same starts under the same actions, how much an ensemble's members disagree along them, and what the value
targets on imagined rows are against those on real rows. Measured before any fix is tuned (DESIGN.md: diagnose
before tuning); :class:`~sb3_naf.callbacks.ImaginationRolloutCallback` logs them under ``imagination/``.
"""

from typing import Any, NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from sb3_naf.callbacks.imagination_guards import rollout_disagreement
from sb3_naf.dynamics.base import DynamicsModel, ImaginationStarts, ImaginedRollouts


class RolloutErrors(NamedTuple):
    """Errors of imagined rollouts against the true simulator, per rollout step k = 1..l (index k - 1)."""

    #: (l,) RMS over rollouts and observation dimensions of (imagined - true) / std of the real observations
    observation: np.ndarray
    #: (l,) mean |imagined reward - true reward|
    reward: np.ndarray
    #: (l,) rollouts compared at each step (both still running)
    n_compared: np.ndarray
    #: (l,) mean over rollouts of the model's disagreement (the ensemble's spread, the TVLG input distance; NaN for a
    #: model without one)
    disagreement: np.ndarray
    #: (l,) mean ``|y_imagined - y_true|`` of the Bellman targets y = r + gamma (1 - terminated) V'(x') the algorithm would
    #: regress onto for the imagined row and for the simulator's row from the same state and action (NaN without an
    #: algorithm): what the model's error does to the targets, row by row
    target: np.ndarray
    #: (l,) mean ``|y_true|`` of the simulator's targets at step k, the scale of :attr:`target`
    target_scale: np.ndarray
    #: (l,) mean y_imagined - y_true (signed: > 0 where the model's steps look better to the value function than the
    #: simulator's)
    target_bias: np.ndarray
    #: (l,) mean ``|y_true - y_recorded|``: the simulator's targets under the imagined actions against those under the
    #: recorded actions of the start's episode, from the same start (NaN without the starts' recorded continuation,
    #: ``ImaginationStarts.reference_actions``): what the imagined row tells the value function that replaying the
    #: recorded step would not, the signal :attr:`target` is to be read against
    target_signal: np.ndarray


def replay_actions(actions: np.ndarray) -> Any:
    """
    A rollout policy that plays back recorded actions: at its t-th call, rollout i gets ``actions[i, t]``.

    :param actions: (m, l, action_dim), env units
    :return: (obs, rollout indices) -> (len(indices), action_dim)
    """
    calls = [0]

    def policy(obs: np.ndarray, idx: np.ndarray) -> np.ndarray:
        t = calls[0]
        calls[0] += 1
        return actions[idx, t]

    return policy


def rollout_errors(
    imagined: ImaginedRollouts,
    truth_model: DynamicsModel,
    starts: ImaginationStarts,
    observation_std: np.ndarray,
    learned_model: Any = None,
    algorithm: Any = None,
) -> RolloutErrors:
    """
    Step the true simulator from the starts of ``imagined`` with its actions (open loop) and compare step by step.

    :param imagined: the learned model's rollouts, arrays (m, l, ...)
    :param truth_model: the true simulator (a :class:`~sb3_naf.dynamics.MujocoModel` that recorded the starts)
    :param starts: the starts both began from (with the simulator records the true model needs)
    :param observation_std: (obs_dim,) per-dimension std of the real observations, the error's scale
    :param learned_model: the learned model, for its disagreement (``LearnedDynamicsModel.disagreement``)
    :param algorithm: the algorithm whose Bellman targets (:func:`bellman_targets`) on the imagined and the true next
        steps are compared (None: no target error); with the starts' recorded continuations also the simulator's
        targets under the recorded actions (:attr:`RolloutErrors.target_signal`)
    :return: the errors per step k
    """
    length = imagined.actions.shape[1]
    truth = truth_model.imagine(starts, replay_actions(imagined.actions), length)
    both = imagined.valid & truth.valid  # (m, l): both rollouts still running at step k
    m = len(both)
    scale = np.maximum(np.asarray(observation_std, dtype=np.float64).reshape(-1), 1e-8)
    diff = (imagined.next_observations.reshape(m, length, -1) - truth.next_observations.reshape(m, length, -1)) / scale
    obs_error = np.full(length, np.nan)
    reward_error = np.full(length, np.nan)
    disagreement = np.full(length, np.nan)
    target_error = np.full(length, np.nan)
    target_scale = np.full(length, np.nan)
    target_bias = np.full(length, np.nan)
    target_signal = np.full(length, np.nan)
    recorded, recorded_valid = None, np.zeros_like(both)
    if algorithm is not None and starts.reference_actions is not None:
        recorded, recorded_valid = _replay_recorded(truth_model, starts, length)
    n_compared = both.sum(axis=0)
    spread = None if learned_model is None else rollout_disagreement(imagined, learned_model, starts.time_steps)
    for k in range(length):
        rows = both[:, k]
        if not rows.any():
            continue
        obs_error[k] = float(np.sqrt(np.mean(diff[rows, k] ** 2)))
        reward_error[k] = float(np.mean(np.abs(imagined.rewards[rows, k] - truth.rewards[rows, k])))
        if spread is not None:
            disagreement[k] = float(np.mean(spread[rows, k]))
        if algorithm is not None:
            y_imagined = step_targets(algorithm, imagined, rows, k)
            y_true = step_targets(algorithm, truth, rows, k)
            target_error[k] = float(np.mean(np.abs(y_imagined - y_true)))
            target_scale[k] = float(np.mean(np.abs(y_true)))
            target_bias[k] = float(np.mean(y_imagined - y_true))
            with_recorded = rows & recorded_valid[:, k]
            if recorded is not None and with_recorded.any():
                y_recorded = step_targets(algorithm, recorded, with_recorded, k)
                y_true_here = y_true[with_recorded[rows]]
                target_signal[k] = float(np.mean(np.abs(y_true_here - y_recorded)))
    return RolloutErrors(
        obs_error, reward_error, n_compared, disagreement, target_error, target_scale, target_bias, target_signal
    )


def _replay_recorded(
    truth_model: DynamicsModel, starts: ImaginationStarts, length: int
) -> tuple[ImaginedRollouts, np.ndarray]:
    """
    The simulator from the starts under their episodes' recorded actions (the recorded continuation, re-simulated).

    :return: the rollouts (m, l, ...) and (m, l) bool: step k is recorded (its action and all before it)
    """
    reference = np.asarray(starts.reference_actions, dtype=np.float64)
    m = len(reference)
    actions = np.zeros((m, length, reference.shape[-1]))
    recorded = np.zeros((m, length), dtype=bool)
    n = min(length, reference.shape[1])
    recorded[:, :n] = np.cumprod(np.isfinite(reference[:, :n]).all(axis=-1), axis=1).astype(bool)
    actions[:, :n] = np.where(recorded[:, :n, None], reference[:, :n], 0.0)  # past the recording: any action, unused
    rollouts = truth_model.imagine(starts, replay_actions(actions), length)
    return rollouts, recorded & rollouts.valid


def step_targets(algorithm: Any, rollouts: ImaginedRollouts, rows: np.ndarray, k: int) -> np.ndarray:
    """
    The algorithm's Bellman targets for step ``k`` of the selected rollouts, normalised as its replay buffer would
    normalise them (VecNormalize's observations and rewards).

    :param algorithm: NAF, TD3, DDPG or SAC (:func:`bellman_targets`)
    :param rollouts: arrays (m, l, ...)
    :param rows: (m,) bool, the rollouts to take
    :param k: the rollout step
    :return: (rows.sum(),) targets
    """
    buffer, env = algorithm.replay_buffer, algorithm._vec_normalize_env
    next_obs = buffer._normalize_obs(rollouts.next_observations[rows, k].astype(np.float32), env)
    rewards = buffer._normalize_reward(rollouts.rewards[rows, k].astype(np.float32), env)
    n = int(rows.sum())

    def tensor(array: np.ndarray) -> th.Tensor:
        return th.as_tensor(np.asarray(array, dtype=np.float32), device=algorithm.device)

    batch = ReplayBufferSamples(
        observations=tensor(next_obs),  # not read by the targets
        actions=tensor(rollouts.actions[rows, k]),  # not read by the targets
        next_observations=tensor(next_obs),
        dones=tensor(rollouts.terminated[rows, k].reshape(n, 1)),
        rewards=tensor(rewards.reshape(n, 1)),
    )
    return bellman_targets(algorithm, batch).cpu().numpy()


@th.no_grad()
def bellman_targets(algorithm: Any, batch: ReplayBufferSamples) -> th.Tensor:
    """
    The targets y = r + gamma (1 - terminated) V'(s') the algorithm regresses its Q onto, for a sampled minibatch.

    V' is the algorithm's own: NAF's target value network; TD3 / DDPG: the smaller target critic at the target actor's
    action (without TD3's smoothing noise); SAC: the smaller target critic at a sampled action minus the entropy term.

    :param algorithm: NAF, TD3, DDPG or SAC
    :param batch: a minibatch as the buffer samples it (normalised under VecNormalize, as the algorithm sees it)
    :return: (B,) targets
    """
    # SAC's sampled action draws from torch's generator: forked, so that looking changes no training run
    device = th.device(getattr(algorithm, "device", "cpu"))
    with th.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        return _bellman_targets(algorithm, batch)


def _bellman_targets(algorithm: Any, batch: ReplayBufferSamples) -> th.Tensor:
    next_obs = batch.next_observations
    if hasattr(algorithm, "naf_net_target"):
        next_values = algorithm.naf_net_target.value(next_obs).reshape(-1)
    elif hasattr(algorithm, "ent_coef_tensor") or hasattr(algorithm, "log_ent_coef"):  # SAC
        actions, log_prob = algorithm.actor.action_log_prob(next_obs)
        q = th.cat(algorithm.critic_target(next_obs, actions), dim=1).min(dim=1).values
        ent_coef = th.exp(algorithm.log_ent_coef) if algorithm.log_ent_coef is not None else algorithm.ent_coef_tensor
        next_values = q - ent_coef.reshape(-1) * log_prob.reshape(-1)
    elif hasattr(algorithm, "actor_target"):  # TD3, DDPG
        actions = algorithm.actor_target(next_obs)
        next_values = th.cat(algorithm.critic_target(next_obs, actions), dim=1).min(dim=1).values
    else:
        raise TypeError(f"No value target known for {type(algorithm).__name__}")
    rewards, dones = batch.rewards.reshape(-1), batch.dones.reshape(-1)
    discounts = batch.discounts.reshape(-1) if batch.discounts is not None else algorithm.gamma
    return rewards + (1.0 - dones) * discounts * next_values.to(rewards.dtype)
