"""
Derivatives of :class:`~sb3_naf.dynamics.EnsembleModel`'s elite-mean prediction, by autograd (``torch.func``) in
float64: the Jacobians of the next observation and the gradient and Hessian of the reward, per row.
"""

from collections.abc import Callable

import numpy as np
import torch as th
from torch import nn
from torch.func import functional_call, grad, jacrev

from sb3_naf.dynamics.base import RewardExpansion

#: z = [x, u] (T, n + m) -> elite mean [next_obs, reward] (T, n + 1), float64
MeanFunction = Callable[[th.Tensor], th.Tensor]


def elite_mean_function(
    network: nn.Module,
    elites: th.Tensor,
    inputs: Callable[[th.Tensor, th.Tensor, th.dtype], th.Tensor],
    target_mean: th.Tensor,
    target_std: th.Tensor,
    learned: th.Tensor,
    n: int,
) -> MeanFunction:
    """
    :param network: the fitted :class:`~sb3_naf.dynamics.ensemble_network.GaussianEnsembleNetwork` (its parameters
        are copied in float64)
    :param elites: (n_elites,) indices of the predicting members
    :param inputs: (states (T, n), actions (T, m), dtype) -> standardised inputs (T, n + m)
    :param target_mean: (n + 1,) the targets' mean [delta_obs, reward], env units
    :param target_std: (n + 1,) the targets' std
    :param learned: (n + 1,) bool, the outputs that vary in the fitted data (the others are their mean)
    :param n: obs_dim
    :return: the elite-mean prediction as a function of z = [x, u]
    """
    params = {k: v.detach().double() for k, v in network.named_parameters()}
    target_mean, target_std = target_mean.double(), target_std.double()
    learned_f64 = learned.double()

    def mean_fn(z: th.Tensor) -> th.Tensor:
        standardised = inputs(z[:, :n], z[:, n:], th.float64)
        mean, _ = functional_call(network, params, (standardised.expand(len(elites), *standardised.shape), elites))
        out = mean.mean(0) * learned_f64 * target_std + target_mean
        return th.cat([z[:, :n] + out[:, :n], out[:, n:]], dim=1)

    return mean_fn


def transition_jacobians(mean_fn: MeanFunction, z: th.Tensor, n: int) -> tuple[np.ndarray, np.ndarray]:
    """
    :param mean_fn: z = [x, u] (T, n + m) -> [next_obs, reward] (T, n + 1)
    :param z: (T, n + m) float64
    :param n: obs_dim
    :return: A = d next_obs / dx (T, n, n), B = d next_obs / du (T, n, m)
    """
    # Rows do not interact (no batch statistics), so the Jacobian of the sum over rows holds each row's own.
    jac = jacrev(lambda z_: mean_fn(z_)[:, :n].sum(0))(z)  # (n, T, n + m)
    jac = jac.permute(1, 0, 2).cpu().numpy()
    return jac[:, :, :n], jac[:, :, n:]


def reward_derivatives(mean_fn: MeanFunction, z: th.Tensor, n: int) -> RewardExpansion:
    """
    :param mean_fn: z = [x, u] (T, n + m) -> [next_obs, reward] (T, n + 1)
    :param z: (T, n + m) float64
    :param n: obs_dim
    :return: the reward (T,), its gradient and its Hessian blocks in x and u, per row
    """

    def total_reward(z_: th.Tensor) -> th.Tensor:
        return mean_fn(z_)[:, n].sum()

    with th.no_grad():
        r = mean_fn(z)[:, n].cpu().numpy()
    gradient = grad(total_reward)
    g = gradient(z).cpu().numpy()  # (T, n + m)
    # As in transition_jacobians: the Hessian of the total reward is block diagonal over rows.
    hess = jacrev(lambda z_: gradient(z_).sum(0))(z).permute(1, 0, 2).cpu().numpy()  # (T, n + m, n + m)
    return RewardExpansion(r, g[:, :n], g[:, n:], hess[:, :n, :n], hess[:, n:, n:], hess[:, n:, :n])
