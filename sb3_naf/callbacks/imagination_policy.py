"""
The behaviour policy of :class:`~sb3_naf.callbacks.ImaginationRolloutCallback`'s rollouts: the algorithm's current
policy plus its exploration noise, one noise process per rollout (NAF-P precisions at each rollout's state; SAC: its
own sampling).
"""

import copy
from collections.abc import Callable

import numpy as np
import torch as th
from stable_baselines3.common.noise import ActionNoise, VectorizedActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from sb3_naf.common.utils import derive_seed


def rollout_noise(noise: ActionNoise | None, m: int, seed: int | None, *keys: int) -> VectorizedActionNoise | None:
    """
    One fresh copy of the algorithm's exploration noise per rollout, each with its own stream.

    :param noise: the algorithm's ``action_noise`` (a ``VectorizedActionNoise``: its first env's noise is copied, with
        that noise's warm-up count, e.g. PrecisionOUNoise's precision_start)
    :param m: rollouts
    :param seed: the callback's base seed; a copy with its own generator (``seed`` method, PrecisionOUNoise) is seeded
        with ``derive_seed(seed, *keys, j)`` for rollout j; SB3's noises use numpy's global generator
    :param keys: the stream's keys (:func:`~sb3_naf.common.utils.derive_seed`)
    :return: m noise processes (None: the algorithm has no ``action_noise``)
    """
    if noise is None:
        return None
    base = noise.noises[0] if isinstance(noise, VectorizedActionNoise) else noise
    copies = VectorizedActionNoise(copy.deepcopy(base), m)
    for j, item in enumerate(copies.noises):
        item.reset()
        if callable(getattr(item, "seed", None)):  # own generator (PrecisionOUNoise); SB3's use numpy's global one
            item.seed(derive_seed(seed, *keys, j))  # type: ignore[attr-defined]
    return copies


def behaviour_policy(
    model: OffPolicyAlgorithm, noise: VectorizedActionNoise | None
) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """
    The policy of a batch of rollouts: raw observations -> env actions.

    :param model: the algorithm (``predict(deterministic=False)``; its ``VecNormalize`` normalises the observations)
    :param noise: one process per rollout (:func:`rollout_noise`), added to the scaled action and clipped to [-1, 1];
        None: the policy's own sampling
    :return: ``act(obs, idx)``: obs (len(idx), obs_dim) of the rollouts ``idx`` still running -> (len(idx), action_dim)
    """
    vec_normalize = model._vec_normalize_env

    def act(obs: np.ndarray, idx: np.ndarray) -> np.ndarray:
        obs_in = vec_normalize.normalize_obs(obs) if vec_normalize is not None else obs
        actions, _ = model.predict(np.asarray(obs_in, dtype=np.float32), deterministic=False)
        if noise is None:
            return np.asarray(actions).reshape(len(obs), -1)
        scaled = model.policy.scale_action(np.asarray(actions))
        precision_noises = [n for n in noise.noises if callable(getattr(n, "set_precision", None))]
        if precision_noises and hasattr(model, "naf_net"):  # NAF-P: each rollout's precision at its state
            with th.no_grad():
                chol = model.naf_net.cholesky(model.policy.obs_to_tensor(obs_in)[0]).cpu().numpy()
            for j, i in enumerate(idx.tolist()):
                noise.noises[i].set_precision(cholesky=chol[j])  # type: ignore[attr-defined]
        sample = np.asarray(noise())[idx].reshape(scaled.shape)
        return np.asarray(model.policy.unscale_action(np.clip(scaled + sample, -1.0, 1.0))).reshape(len(obs), -1)

    return act
