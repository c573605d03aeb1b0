"""Small utilities shared by the algorithms, controllers and callbacks."""

from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.torch_layers import CombinedExtractor, FlattenExtractor, NatureCNN
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from torch import nn

from sb3_naf.common.env_util import unwrap_vec_env

# Modules whose forward does not depend on `training`: when a network holds only these, switching it between
# train and eval mode (a walk over all submodules, about 35 us for a 2x256 MLP) can be skipped.
_MODE_FREE_TORCH_MODULES = {
    "torch.nn.modules.linear",
    "torch.nn.modules.conv",
    "torch.nn.modules.container",
    "torch.nn.modules.flatten",
    "torch.nn.modules.activation",
}
_MODE_FREE_SB3_MODULES = (FlattenExtractor, NatureCNN, CombinedExtractor)


def mode_matters(module: nn.Module, mode_free: tuple[type[nn.Module], ...] = ()) -> bool:
    """
    Whether ``module`` behaves differently in train and eval mode (batch norm, dropout, or anything unknown).

    :param module: a network
    :param mode_free: further classes known to ignore ``training`` in their own forward (their children are checked)
    :return: False only if every submodule is a torch linear/conv/container/flatten/activation layer, an SB3
        features extractor class or one of ``mode_free``
    """
    for sub in module.modules():
        if type(sub) in (*_MODE_FREE_SB3_MODULES, *mode_free) or type(sub).__module__ in _MODE_FREE_TORCH_MODULES:
            continue
        return True
    return False


def polyak_update_(params: Sequence[th.Tensor], target_params: Sequence[th.Tensor], tau: float) -> None:
    """
    In-place soft update ``target <- (1 - tau) target + tau param`` (SB3's ``polyak_update``, one fused call).

    ``torch._foreach_lerp_`` updates all tensors in one call: 0.034 ms against 0.122 ms for SB3's per-tensor loop on a
    2x256 MLP (10 tensors), benchmarks/results/throughput_cpu.md.

    :param params: source tensors
    :param target_params: tensors updated in place (same shapes, same order)
    :param tau: soft update coefficient in ``[0, 1]``; 1 copies
    """
    if len(params) == 0:
        return
    with th.no_grad():
        if tau == 1.0:
            th._foreach_copy_(list(target_params), list(params))
        else:
            th._foreach_lerp_(list(target_params), list(params), tau)


def in_process_envs(env: VecEnv, user: str) -> list[gym.Env]:
    """
    The envs of the DummyVecEnv under ``env``'s VecEnv wrappers, for code that reads their simulator state.

    :param user: who needs them, for the error message
    :raise TypeError: for a VecEnv whose envs live in other processes (SubprocVecEnv)
    """
    _, base = unwrap_vec_env(env)
    if not isinstance(base, DummyVecEnv):
        raise TypeError(
            f"{user} reads the simulator state of each env in-process: {type(base).__name__} is not supported "
            "(use a DummyVecEnv)"
        )
    return list(base.envs)


def derive_seed(seed: int | None, *keys: int) -> int | None:
    """
    An independent seed for one consumer of ``seed`` (``keys`` name it, e.g. ``(SEED_MPC_NOISE, i)``), so that one
    seed drives every random stream without two streams being the same; None stays None (OS entropy).
    """
    if seed is None:
        return None
    return int(np.random.SeedSequence([int(seed), *keys]).generate_state(1)[0])
