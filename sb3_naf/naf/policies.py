"""Policies of NAF: one network with a value head ``V(x)``, a mean head ``mu(x)`` and a Cholesky head ``L(x)``."""

from typing import Any, NamedTuple

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel, BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn
from torch.nn import functional as F

from sb3_naf.common.naf_math import advantage, build_cholesky, precision_from_cholesky, tril_indices
from sb3_naf.common.utils import mode_matters

#: Keys of ``net_arch`` when V, mu and L get separate towers.
TOWER_KEYS = ("v", "mu", "l")


def default_optimizer_kwargs(optimizer_class: type[th.optim.Optimizer]) -> dict[str, Any]:
    """
    ``{"fused": True}`` for Adam/AdamW on torch >= 2.4 (which has fused CPU kernels), else ``{}``.

    One fused Adam step on a 2x256 MLP takes 0.24 ms against 0.66 ms for the default per-tensor loop
    (benchmarks/results/throughput_cpu.md); the update itself is the same Adam.
    """
    version = tuple(int(part) for part in th.__version__.split("+")[0].split(".")[:2])
    if optimizer_class in (th.optim.Adam, th.optim.AdamW) and version >= (2, 4):
        return {"fused": True}
    return {}


class NAFOutput(NamedTuple):
    """All heads of a NAF network for a batch of ``B`` observations (``n`` = number of entries of the action space)."""

    value: th.Tensor  #: ``V(x)``, ``B x 1``
    mu: th.Tensor  #: ``mu(x)`` in the scaled ``[-1, 1]`` action space, ``B x n``
    mu_preact: th.Tensor  #: pre-tanh activation of ``mu``, ``B x n``
    chol: th.Tensor  #: ``L(x)``, lower-triangular with positive diagonal, ``B x n x n``


def _mlp(input_dim: int, net_arch: list[int], activation_fn: type[nn.Module], batch_norm: bool) -> tuple[nn.Sequential, int]:
    """Hidden layers ``[Linear (-> BatchNorm1d) -> activation] * len(net_arch)``; returns the module and its output size."""
    layers: list[nn.Module] = []
    last = input_dim
    for size in net_arch:
        layers.append(nn.Linear(last, size))
        if batch_norm:
            layers.append(nn.BatchNorm1d(size))
        layers.append(activation_fn())
        last = size
    return nn.Sequential(*layers), last


class NAFNetwork(BaseModel):
    """
    ``Q(x, u) = V(x) - 1/2 (u - mu(x))^T L(x) L(x)^T (u - mu(x))`` (Gu et al. 2016, Sec. 4).

    ``L`` depends on the observation only, never on the action (keras-rl fed it the action, which breaks
    ``argmax_u Q = mu``). Its ``n (n + 1) / 2`` entries come from a linear head; the diagonal is exponentiated.

    :param observation_space: observation space
    :param action_space: Box action space of any shape, with ``n`` entries (the heads use the flattened action)
    :param features_extractor: network turning observations into ``features_dim`` features
    :param features_dim: number of features
    :param net_arch: a list of hidden sizes for one trunk shared by the three heads, or a dict
        ``{"v": [...], "mu": [...], "l": [...]}`` for separate towers
    :param activation_fn: activation function of the hidden layers
    :param batch_norm: batch normalisation of the features and of every hidden layer (the paper tunes it per task)
    :param normalize_images: whether to divide image observations by 255
    :param log_diag_bounds: clamp of the log-diagonal of ``L`` before ``exp``
    """

    action_space: spaces.Box

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        net_arch: list[int] | dict[str, list[int]],
        activation_fn: type[nn.Module] = nn.ReLU,
        batch_norm: bool = False,
        normalize_images: bool = True,
        log_diag_bounds: tuple[float, float] = (-10.0, 5.0),
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            features_extractor=features_extractor,
            normalize_images=normalize_images,
        )
        self.net_arch = net_arch
        self.activation_fn = activation_fn
        self.batch_norm = batch_norm
        self.features_dim = features_dim
        self.log_diag_bounds = log_diag_bounds
        # n = the number of action entries (a (2, 2) Box has n = 4): mu and L act on the flattened action, as SB3's
        # replay buffer stores it. ``action_space.shape[0]`` would size them for 2 entries of a (2, 2) space.
        n = get_action_dim(action_space)
        self.action_dim = n

        self.input_bn: nn.Module = nn.BatchNorm1d(features_dim) if batch_norm else nn.Identity()
        self.shared = isinstance(net_arch, list)
        n_chol = n * (n + 1) // 2  # first n: log-diagonal of L; the remaining n (n - 1) / 2: strictly lower entries
        if isinstance(net_arch, list):
            self.trunk, last = _mlp(features_dim, net_arch, activation_fn, batch_norm)
            # One output layer for [V | mu | L]: the same maths as three heads, in one GEMM forward and two
            # backward instead of three and six (forward + backward of a [256, 256] net at batch 256: 4.0 ms
            # against 4.8 ms on a 2-core CPU).
            self.head = nn.Linear(last, 1 + n + n_chol)
            small_rows = slice(1, None)
        else:
            self.v_tower, last_v = _mlp(features_dim, net_arch["v"], activation_fn, batch_norm)
            self.mu_tower, last_mu = _mlp(features_dim, net_arch["mu"], activation_fn, batch_norm)
            self.l_tower, last_l = _mlp(features_dim, net_arch["l"], activation_fn, batch_norm)
            self.v_head = nn.Linear(last_v, 1)
            self.mu_head = nn.Linear(last_mu, n)
            self.l_head = nn.Linear(last_l, n_chol)
        # Small final layers (as in DDPG's appendix): mu starts near 0, far from tanh's flat tails, and L near I.
        with th.no_grad():
            for weight, bias in (
                [(self.head.weight[small_rows], self.head.bias[small_rows])]
                if self.shared
                else [(self.mu_head.weight, self.mu_head.bias), (self.l_head.weight, self.l_head.bias)]
            ):
                weight.uniform_(-3e-3, 3e-3)
                bias.zero_()
        diag_idx, offdiag_idx = tril_indices(n)
        self.register_buffer("diag_idx", diag_idx, persistent=False)
        self.register_buffer("offdiag_idx", offdiag_idx, persistent=False)

    def _features(self, obs: PyTorchObs) -> th.Tensor:
        assert self.features_extractor is not None
        return self.input_bn(self.extract_features(obs, self.features_extractor))

    def _chol(self, l_out: th.Tensor) -> th.Tensor:
        n = self.action_dim
        return build_cholesky(
            l_out[:, :n], l_out[:, n:], self.diag_idx, self.offdiag_idx, self.log_diag_bounds[0], self.log_diag_bounds[1]
        )

    diag_idx: th.Tensor
    offdiag_idx: th.Tensor

    def _head_rows(self, features: th.Tensor, rows: slice) -> th.Tensor:
        """Rows ``rows`` of the shared output layer applied to the trunk's output (no work for the other rows)."""
        return F.linear(self.trunk(features), self.head.weight[rows], self.head.bias[rows])

    def forward(self, obs: PyTorchObs) -> NAFOutput:
        """
        :param obs: batch of ``B`` observations
        :return: every head, see :class:`NAFOutput`
        """
        features = self._features(obs)
        n = self.action_dim
        if self.shared:
            out = self.head(self.trunk(features))
            value, mu_preact, l_out = out[:, :1], out[:, 1 : 1 + n], out[:, 1 + n :]
        else:
            value = self.v_head(self.v_tower(features))
            mu_preact = self.mu_head(self.mu_tower(features))
            l_out = self.l_head(self.l_tower(features))
        return NAFOutput(value, th.tanh(mu_preact), mu_preact, self._chol(l_out))

    def value(self, obs: PyTorchObs) -> th.Tensor:
        """
        ``V(x)`` only (the Bellman target needs nothing else; the mu and L outputs are not computed).

        :param obs: batch of ``B`` observations
        :return: ``B x 1``
        """
        features = self._features(obs)
        if self.shared:
            return self._head_rows(features, slice(0, 1))
        return self.v_head(self.v_tower(features))

    def mu(self, obs: PyTorchObs) -> th.Tensor:
        """
        ``mu(x) = argmax_u Q(x, u)`` in the scaled ``[-1, 1]`` action space.

        :param obs: batch of ``B`` observations
        :return: ``B x n``
        """
        features = self._features(obs)
        if self.shared:
            return th.tanh(self._head_rows(features, slice(1, 1 + self.action_dim)))
        return th.tanh(self.mu_head(self.mu_tower(features)))

    def cholesky(self, obs: PyTorchObs) -> th.Tensor:
        """
        ``L(x)``, lower-triangular with a positive diagonal.

        :param obs: batch of ``B`` observations
        :return: ``B x n x n``
        """
        features = self._features(obs)
        if self.shared:
            return self._chol(self._head_rows(features, slice(1 + self.action_dim, None)))
        return self._chol(self.l_head(self.l_tower(features)))

    def q_value(self, obs: PyTorchObs, actions: th.Tensor) -> th.Tensor:
        """
        :param obs: batch of ``B`` observations
        :param actions: scaled actions in ``[-1, 1]``, ``B x n`` or ``B x action_space.shape`` (flattened here)
        :return: ``Q(x, u)``, ``B x 1``
        """
        out = self(obs)
        return out.value + advantage(actions.reshape(len(actions), self.action_dim), out.mu, out.chol)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            {
                "features_dim": self.features_dim,
                "net_arch": self.net_arch,
                "activation_fn": self.activation_fn,
                "batch_norm": self.batch_norm,
                "features_extractor": self.features_extractor,
                "log_diag_bounds": self.log_diag_bounds,
            }
        )
        return data


class NAFPolicy(BasePolicy):
    """
    Policy of :class:`sb3_naf.NAF`: the online NAF network, its target copy and the optimizer.

    ``squash_output=True``: ``mu`` lives in the scaled ``[-1, 1]`` space and ``predict()`` maps it to the env's
    bounds (clipping instead would be wrong on, e.g., Pendulum's ``[-2, 2]``). The tensor methods
    :meth:`q_value`, :meth:`value`, :meth:`precision` and :meth:`cholesky` use the online network and the
    scaled action space.

    :param observation_space: observation space
    :param action_space: Box action space
    :param lr_schedule: learning rate schedule
    :param net_arch: hidden sizes, a list for one trunk shared by V, mu and L, or a dict
        ``{"v": [...], "mu": [...], "l": [...]}`` for separate towers. Default: three towers of
        ``[200, 200]`` (the paper's "two layers of 200 rectified linear units" for each of V, mu and L; with
        ``CnnPolicy`` they follow the CNN features). The shared ``[200, 200]`` trunk is a third of the compute
        but less stable on Reacher-v5 (measured: ``benchmarks/learning.py --algos naf_shared``,
        ``benchmarks/results/learning.md``).
    :param activation_fn: activation function (default ReLU, as in the paper)
    :param batch_norm: batch normalisation on the features and hidden layers; the running statistics are
        copied into the target network after each update
    :param features_extractor_class: features extractor class
    :param features_extractor_kwargs: keyword arguments of the features extractor
    :param normalize_images: whether to divide image observations by 255
    :param optimizer_class: optimizer class (default Adam, as in the paper)
    :param optimizer_kwargs: extra keyword arguments of the optimizer (default ``{"fused": True}`` for Adam on
        torch >= 2.4, see :func:`default_optimizer_kwargs`)
    :param log_diag_bounds: clamp ``(min, max)`` of ``log L_ii`` before the exponential
    """

    action_space: spaces.Box
    naf_net: NAFNetwork
    naf_net_target: NAFNetwork

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        batch_norm: bool = False,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        log_diag_bounds: tuple[float, float] = (-10.0, 5.0),
    ) -> None:
        if optimizer_kwargs is None:
            optimizer_kwargs = default_optimizer_kwargs(optimizer_class)
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
            squash_output=True,
        )
        if net_arch is None:
            net_arch = {key: [200, 200] for key in TOWER_KEYS}
        self.net_arch = self._check_net_arch(net_arch)
        self.activation_fn = activation_fn
        self.batch_norm = batch_norm
        if not log_diag_bounds[0] < log_diag_bounds[1]:
            raise ValueError(f"log_diag_bounds must be (min, max) with min < max, got {log_diag_bounds}")
        self.log_diag_bounds = (float(log_diag_bounds[0]), float(log_diag_bounds[1]))
        self._build(lr_schedule)

    @staticmethod
    def _check_net_arch(net_arch: list[int] | dict[str, list[int]]) -> list[int] | dict[str, list[int]]:
        if isinstance(net_arch, dict):
            if set(net_arch) != set(TOWER_KEYS):
                raise ValueError(
                    f"net_arch as a dict needs exactly the keys {TOWER_KEYS} (one tower each for V, mu and L), "
                    f"got {sorted(net_arch)}; pass a list for a shared trunk"
                )
            return {key: [int(size) for size in net_arch[key]] for key in TOWER_KEYS}
        if not isinstance(net_arch, (list, tuple)):
            raise ValueError(f"net_arch must be a list of layer sizes or a dict of towers, got {net_arch!r}")
        return [int(size) for size in net_arch]

    def _build(self, lr_schedule: Schedule) -> None:
        self.naf_net = self.make_naf_net()
        self.naf_net_target = self.make_naf_net()
        self.naf_net_target.load_state_dict(self.naf_net.state_dict())
        # The target network always runs in evaluation mode (batch norm uses the copied running statistics).
        self.naf_net_target.set_training_mode(False)
        self.naf_net_target.requires_grad_(False)
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.naf_net.parameters(),
            lr=lr_schedule(1),
            **self.optimizer_kwargs,
        )
        # Without batch norm / dropout, train and eval mode are the same network: skip the per-step mode switch.
        self._mode_matters = mode_matters(self.naf_net, mode_free=(NAFNetwork,))

    def make_naf_net(self) -> NAFNetwork:
        features_extractor = self.make_features_extractor()
        return NAFNetwork(
            self.observation_space,
            self.action_space,
            features_extractor=features_extractor,
            features_dim=features_extractor.features_dim,
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            batch_norm=self.batch_norm,
            normalize_images=self.normalize_images,
            log_diag_bounds=self.log_diag_bounds,
        ).to(self.device)

    def forward(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        # NAF's greedy action is mu(x) (argmax of the quadratic Q); exploration noise is added by the algorithm.
        return self.naf_net.mu(observation)

    def q_value(self, obs: PyTorchObs, actions: th.Tensor) -> th.Tensor:
        """
        :param obs: batch of ``B`` observations
        :param actions: scaled actions in ``[-1, 1]``, ``B x n`` (``n`` entries of the action space, flattened) or
            ``B x action_space.shape``
        :return: ``Q(x, u)``, ``B x 1``
        """
        return self.naf_net.q_value(obs, actions)

    def value(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: batch of ``B`` observations
        :return: ``V(x) = max_u Q(x, u)``, ``B x 1``
        """
        return self.naf_net.value(obs)

    def cholesky(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: batch of ``B`` observations
        :return: ``L(x)``, ``B x n x n``
        """
        return self.naf_net.cholesky(obs)

    def precision(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: batch of ``B`` observations
        :return: ``P(x) = L(x) L(x)^T`` (symmetric positive definite), ``B x n x n``
        """
        return precision_from_cholesky(self.naf_net.cholesky(obs))

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            {
                "net_arch": self.net_arch,
                "activation_fn": self.activation_fn,
                "batch_norm": self.batch_norm,
                "lr_schedule": self._dummy_schedule,  # dummy lr schedule, not needed for loading policy alone
                "optimizer_class": self.optimizer_class,
                "optimizer_kwargs": self.optimizer_kwargs,
                "features_extractor_class": self.features_extractor_class,
                "features_extractor_kwargs": self.features_extractor_kwargs,
                "normalize_images": self.normalize_images,
                "log_diag_bounds": self.log_diag_bounds,
            }
        )
        return data

    def set_training_mode(self, mode: bool) -> None:
        """
        Put the online network in training or evaluation mode (the target network stays in evaluation mode).

        :param mode: True for training mode
        """
        if self._mode_matters:
            self.naf_net.set_training_mode(mode)
        self.training = mode


MlpPolicy = NAFPolicy


class CnnPolicy(NAFPolicy):
    """NAF policy for image observations: :class:`NAFPolicy` with SB3's ``NatureCNN`` features extractor."""

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        *,
        features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN,
        **kwargs: Any,
    ) -> None:
        super().__init__(
            observation_space, action_space, lr_schedule, features_extractor_class=features_extractor_class, **kwargs
        )


class MultiInputPolicy(NAFPolicy):
    """NAF policy for Dict observations (SB3's ``CombinedExtractor``), e.g. goal-conditioned envs with HER."""

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        *,
        features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor,
        **kwargs: Any,
    ) -> None:
        super().__init__(
            observation_space, action_space, lr_schedule, features_extractor_class=features_extractor_class, **kwargs
        )
