"""
What :class:`~sb3_naf.callbacks.ImaginationRolloutCallback` logs about a learned model (measured by
:mod:`sb3_naf.callbacks.diagnostics`): its rollouts' error against the true simulator (``imagination/model_error_k<k>``,
``reward_error_k<k>``, ``disagreement_k<k>``) and the Bellman targets on imagined against real rows
(``imagination/target_q_real``, ``target_q_imagined``). They draw from the callback's own generator only, so a run
with diagnostics trains as one without them.
"""

from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_naf.callbacks.diagnostics import bellman_targets, rollout_errors
from sb3_naf.common.buffers import ImaginationReplayBuffer
from sb3_naf.common.utils import in_process_envs
from sb3_naf.dynamics.base import DynamicsModel, ImaginationStarts, ImaginedRollouts


def true_simulator(env: VecEnv, model_error_freq: int | None) -> tuple[DynamicsModel | None, list[gym.Env] | None]:
    """
    The true MuJoCo model of the training env, for the model-error diagnostics.

    :param env: the training env
    :param model_error_freq: the callback's (None: diagnostics off, no simulator looked for)
    :return: the simulator and the in-process envs whose states it records, or (None, None) where there is none (not
        MuJoCo, a ``SubprocVecEnv``, wrappers imagination cannot reproduce)
    """
    if model_error_freq is None:
        return None, None
    from sb3_naf.dynamics.mujoco_model import MujocoModel

    try:
        envs = in_process_envs(env, "the model-error diagnostics")
        truth = MujocoModel(envs[0], require_reward=False)
        truth.prepare_imagination()
    except (TypeError, ValueError):  # not MuJoCo, a SubprocVecEnv, wrappers imagination cannot reproduce: no truth
        return None, None
    return truth, envs


def record_model_errors(
    logger: Logger,
    rollouts: ImaginedRollouts,
    truth: DynamicsModel,
    starts: ImaginationStarts,
    buffer: ReplayBuffer,
    dynamics: DynamicsModel | None,
    num_timesteps: int,
    algorithm: OffPolicyAlgorithm | None = None,
) -> dict[str, Any]:
    """
    Steps the starts of a batch on the true simulator under the rollouts' actions and logs the error per rollout step
    k: ``imagination/model_error_k<k>`` (RMS of (imagined - true) next observation, in units of the real observations'
    std), ``imagination/reward_error_k<k>`` (mean absolute reward error), ``imagination/disagreement_k<k>`` (where the
    model measures it) and, given the algorithm, ``imagination/target_error_k<k>`` (mean ``|y_imagined - y_true|`` of its
    Bellman targets on the imagined and the simulator's step) and ``imagination/target_signal_k<k>`` (mean
    ``|y_true - y_recorded|``: the simulator's targets under the imagined against the recorded actions, where the
    starts carry their recorded continuation).

    :param logger: where to record
    :param rollouts: the learned model's rollouts of the batch
    :param truth: the true simulator (:func:`true_simulator`)
    :param starts: the batch's starts
    :param buffer: the real replay buffer (the std of its observations is the unit)
    :param dynamics: the learned model (its disagreement along the rollouts)
    :param num_timesteps: the algorithm's, stored in the entry
    :param algorithm: the algorithm whose targets are compared (None: no target error)
    :return: ``{"num_timesteps"}`` and the fields of :class:`~sb3_naf.callbacks.diagnostics.RolloutErrors` (arrays
        over k = 1..l)
    """
    n = buffer.size() * buffer.n_envs
    real_std = buffer.observations[: buffer.size()].reshape(n, -1).std(axis=0)
    errors = rollout_errors(rollouts, truth, starts, real_std, dynamics, algorithm)
    entry = {"num_timesteps": num_timesteps, **errors._asdict()}
    for k in range(len(errors.observation)):
        if np.isfinite(errors.observation[k]):
            logger.record(f"imagination/model_error_k{k + 1}", float(errors.observation[k]))
            logger.record(f"imagination/reward_error_k{k + 1}", float(errors.reward[k]))
        if np.isfinite(errors.disagreement[k]):
            logger.record(f"imagination/disagreement_k{k + 1}", float(errors.disagreement[k]))
        if np.isfinite(errors.target[k]):
            logger.record(f"imagination/target_error_k{k + 1}", float(errors.target[k]))
        if np.isfinite(errors.target_signal[k]):
            logger.record(f"imagination/target_signal_k{k + 1}", float(errors.target_signal[k]))
    return entry


def record_targets(logger: Logger, model: OffPolicyAlgorithm, rng: np.random.Generator) -> dict[str, float] | None:
    """
    The Bellman targets on a real and an imagined minibatch of ``batch_size`` rows, drawn with ``rng`` (the schedule's
    counters are not touched), logged as ``imagination/target_q_real``, ``target_q_imagined`` (means) and
    ``..._absmax`` (largest absolute values).

    :param logger: where to record
    :param model: the algorithm (its buffer, an :class:`~sb3_naf.common.buffers.ImaginationReplayBuffer`)
    :param rng: the callback's diagnostics generator
    :return: ``{"num_timesteps", "real_mean", "imagined_mean", "real_absmax", "imagined_absmax"}``; None while either
        part of the buffer is empty
    """
    buffer = model.replay_buffer
    assert isinstance(buffer, ImaginationReplayBuffer)
    if buffer.imagined_size() == 0 or buffer.size() == 0:
        return None
    env = model._vec_normalize_env
    real = bellman_targets(model, buffer.peek(model.batch_size, False, rng, env))
    imagined = bellman_targets(model, buffer.peek(model.batch_size, True, rng, env))
    entry = {
        "num_timesteps": float(model.num_timesteps),
        "real_mean": float(real.mean()),
        "imagined_mean": float(imagined.mean()),
        "real_absmax": float(real.abs().max()),
        "imagined_absmax": float(imagined.abs().max()),
    }
    for key in ("real_mean", "imagined_mean", "real_absmax", "imagined_absmax"):
        part, stat = key.split("_")
        logger.record(f"imagination/target_q_{part}" + ("" if stat == "mean" else "_absmax"), entry[key])
    return entry
