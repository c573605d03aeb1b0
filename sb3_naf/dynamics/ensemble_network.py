"""
The network of :class:`~sb3_naf.dynamics.EnsembleModel`: E independent MLPs evaluated in batched matmuls, each mapping
an input to a diagonal Gaussian (mean and bounded log-variance, PETS), their Gaussian negative log-likelihood and
their optimizer.
"""

from collections.abc import Sequence

import numpy as np
import torch as th
from torch import nn
from torch.nn import functional as F


class EnsembleLinear(nn.Module):
    """
    ``n_members`` independent linear layers applied in one batched matmul.

    :param n_members: E
    :param in_features: I
    :param out_features: O
    :param generator: torch generator of the weight initialisation
    """

    def __init__(self, n_members: int, in_features: int, out_features: int, generator: th.Generator) -> None:
        super().__init__()
        # Truncated normal with std 1 / (2 sqrt(I)), zero bias: the initialisation of the PETS / MBPO models.
        std = 1.0 / (2.0 * np.sqrt(in_features))
        weight = th.empty(n_members, in_features, out_features)
        nn.init.trunc_normal_(weight, std=std, a=-2 * std, b=2 * std, generator=generator)
        self.weight = nn.Parameter(weight)
        self.bias = nn.Parameter(th.zeros(n_members, 1, out_features))

    def forward(self, x: th.Tensor, members: th.Tensor | None = None) -> th.Tensor:
        """
        :param x: (E', B, I), E' = E or len(members)
        :param members: (E',) indices of the members to apply (all when None)
        :return: (E', B, O)
        """
        weight, bias = (self.weight, self.bias) if members is None else (self.weight[members], self.bias[members])
        return th.baddbmm(bias, x, weight)


class GaussianEnsembleNetwork(nn.Module):
    """
    E MLPs, each mapping an input to the mean and the bounded log-variance of a diagonal Gaussian.

    :param n_members: E
    :param in_dim: I
    :param out_dim: O (the Gaussian's dimension)
    :param hidden_sizes: widths of the hidden layers
    :param activation_fn: activation class of the hidden layers
    :param generator: torch generator of the weight initialisation
    """

    def __init__(
        self,
        n_members: int,
        in_dim: int,
        out_dim: int,
        hidden_sizes: Sequence[int],
        activation_fn: type[nn.Module],
        generator: th.Generator,
    ) -> None:
        super().__init__()
        sizes = [in_dim, *hidden_sizes, 2 * out_dim]
        self.layers = nn.ModuleList(
            EnsembleLinear(n_members, sizes[i], sizes[i + 1], generator) for i in range(len(sizes) - 1)
        )
        self.activation = activation_fn()
        # Learned soft bounds of the log-variance, one per member and output (PETS' initial values): they keep the
        # variance from collapsing on the training data or exploding off it.
        self.max_logvar = nn.Parameter(th.full((n_members, 1, out_dim), 0.5))
        self.min_logvar = nn.Parameter(th.full((n_members, 1, out_dim), -10.0))

    def forward(self, x: th.Tensor, members: th.Tensor | None = None) -> tuple[th.Tensor, th.Tensor]:
        """
        :param x: (E', B, I) inputs, one batch per member
        :param members: (E',) the members to apply (all when None)
        :return: mean (E', B, O), log-variance (E', B, O) within (min_logvar, max_logvar)
        """
        h = x
        for i, layer in enumerate(self.layers):
            h = layer(h, members)
            if i < len(self.layers) - 1:
                h = self.activation(h)
        mean, raw_logvar = h.chunk(2, dim=-1)
        max_logvar = self.max_logvar if members is None else self.max_logvar[members]
        min_logvar = self.min_logvar if members is None else self.min_logvar[members]
        # Softplus bounds (PETS): smooth, so the gradient reaches the bounds and the network near them.
        logvar = max_logvar - F.softplus(max_logvar - raw_logvar)
        logvar = min_logvar + F.softplus(logvar - min_logvar)
        return mean, logvar


def gaussian_nll(mean: th.Tensor, logvar: th.Tensor, target: th.Tensor, learned: th.Tensor | None = None) -> th.Tensor:
    """
    Gaussian negative log-likelihood per member, averaged over the batch and the dimensions, without the constant
    0.5 log(2 pi).

    :param mean: (E, B, O)
    :param logvar: (E, B, O)
    :param target: (E, B, O)
    :param learned: (O,) bool, the output dimensions that count (default: all); the mean is over these
    :return: (E,)
    """
    terms = (mean - target).square() * th.exp(-logvar) + logvar
    if learned is None:
        return 0.5 * terms.mean(dim=(1, 2))
    return 0.5 * terms[..., learned].mean(dim=(1, 2))


def ensemble_optimizer(network: GaussianEnsembleNetwork, learning_rate: float, weight_decay: float) -> th.optim.Adam:
    """
    Adam with L2 weight decay on the weight matrices only (MBPO decays the weights, not the biases or the log-variance
    bounds).

    :param network: the ensemble to train
    :param learning_rate: Adam's step size
    :param weight_decay: L2 coefficient of the weight matrices, in Adam's gradient
    :return: the optimizer, parameter groups [weights, others]
    """
    decayed = [layer.weight for layer in network.layers]
    others = [p for name, p in network.named_parameters() if not name.endswith(".weight")]
    return th.optim.Adam(
        [{"params": decayed, "weight_decay": weight_decay}, {"params": others, "weight_decay": 0.0}],
        lr=learning_rate,
    )
