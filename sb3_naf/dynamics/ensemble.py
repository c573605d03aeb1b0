"""
A learned dynamics model on observations: an ensemble of probabilistic neural networks (PETS, Chua et al. 2018;
MBPO, Janner et al. 2019) behind the :class:`~sb3_naf.dynamics.DynamicsModel` interface.

Each member is an MLP that maps the standardised input [obs, action] to a diagonal Gaussian over the standardised
target [next_obs - obs, reward]: a mean and a log-variance kept between learned soft bounds (PETS). Members are trained
with the Gaussian negative log-likelihood, each on its own bootstrap resample of the data; training stops early on the
held-out MSE, each member keeps its best weights, and the ``n_elites`` members with the lowest held-out MSE are the
ones that predict. :meth:`EnsembleModel.step` samples from the Gaussian of a random elite per transition (MBPO's
rollouts); :meth:`EnsembleModel.predict` (deterministic) and the derivatives use the mean over the elites.

States are observations of a flat ``Box`` space (``state_dim = tangent_dim = obs_dim``), actions are in the env's units.
"""

import importlib
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.utils import get_device
from stable_baselines3.common.vec_env import VecEnv
from torch import nn
from torch.func import functional_call, grad, jacrev
from torch.nn import functional as F

from sb3_naf.common.env_util import registered_spec
from sb3_naf.dynamics.base import BufferFittedModel, RewardExpansion, StepResult, as_batch
from sb3_naf.dynamics.rewards import ObservationRewardFn, TerminationFn, observation_reward_fn
from sb3_naf.dynamics.terminations import (  # noqa: F401  (the rules moved; their names stay importable here)
    NEVER_TERMINATING_ENVS,
    TERMINATION_KWARGS,
    observation_termination_fn,
)

#: Version of the dict written by :meth:`EnsembleModel.save`.
SAVE_FORMAT = 1
#: The floor of the fitted targets' std: an output whose std in the data is at most this is a constant (not learned).
CONSTANT_STD = 1e-6


# ---------------------------------------------------------------------------------------------------------------------
# The network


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


def _class_path(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def _import_class(path: str) -> type:
    module, _, name = path.rpartition(".")
    try:
        obj: Any = importlib.import_module(module)
        for part in name.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as error:
        raise ValueError(f"Cannot import the activation class {path!r} of the saved model") from error
    return obj


# ---------------------------------------------------------------------------------------------------------------------
# The model


class EnsembleModel(BufferFittedModel):
    """
    Probabilistic ensemble dynamics on observations (PETS / MBPO): x_{t+1} = x_t + delta, [delta, r] ~ N(mu_e, Sigma_e)
    of a random elite member e.

    Defaults are MBPO's for MuJoCo (7 members, 5 elites, 4 x 200 SiLU, lr 1e-3, batch 256, patience 5): an ensemble
    member is one slice of a batched matmul, so 7 members cost about 7/5 of 5 and give the spread MBPO's ablations
    rely on; tests and small tasks pass smaller nets.

    :param observation_space: a flat ``Box`` (the states are its observations)
    :param action_space: a flat ``Box`` (actions in its units)
    :param n_members: ensemble size E [MBPO: 7]
    :param n_elites: members that predict after a fit, those with the lowest held-out MSE [MBPO: 5]
    :param hidden_sizes: hidden-layer widths of each member [MBPO: 4 x 200]
    :param activation_fn: activation class of the hidden layers [MBPO: swish = SiLU]
    :param learning_rate: Adam's step size [MBPO, PETS: 1e-3]
    :param weight_decay: L2 on the weight matrices (not on biases or log-variance bounds), in Adam's gradient
        [sb3_naf: 5e-5, the middle of MBPO's per-layer 2.5e-5 .. 1e-4]
    :param batch_size: minibatch size per member [MBPO: 256]
    :param logvar_penalty: weight of sum(max_logvar) - sum(min_logvar) in the loss [PETS: 0.01]
    :param termination_fn: next_obs (B, obs_dim) -> (B,) bool; default: the rule of ``env_id``
        (:func:`observation_termination_fn`); ``sb3_naf.dynamics.rewards.never_terminates`` for tasks without
        terminations. A custom function is not saved: pass it again to :meth:`load`.
    :param env_id: the env's registered id, for the built-in termination rule (:meth:`from_env` sets it)
    :param env_kwargs: the kwargs the env was made with (``env.spec.kwargs``), read by the built-in termination rule
    :param reward_fn: the task's reward r(obs (B, n), action (B, m), next_obs (B, n)) -> (B,), used for the predicted
        rewards instead of the learned reward (which is still fitted: ``fit`` reports its error); ``"known"``: the
        env's own where its observations determine it (``sb3_naf.dynamics.rewards.observation_reward_fn`` of
        ``env_id``); None: the learned reward [MBPO: learned]. A custom function is not saved: pass it to
        :meth:`load` again
    :param deterministic: :meth:`step` returns the elite-mean prediction instead of a sample (for planners such as
        iLQG, whose line search compares rollouts)
    :param seed: seed of the weight initialisation, of the data splits and bootstraps of :meth:`fit` and of the samples
        of :meth:`step`; ``None``: fresh entropy (a callback may then call :meth:`seed` with the algorithm's seed,
        see :attr:`user_seeded`)
    :param device: torch device (``"auto"``: CUDA when available)
    """

    rng_attribute = "np_random"

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        n_members: int = 7,
        n_elites: int = 5,
        hidden_sizes: Sequence[int] = (200, 200, 200, 200),
        activation_fn: type[nn.Module] = nn.SiLU,
        learning_rate: float = 1e-3,
        weight_decay: float = 5e-5,
        batch_size: int = 256,
        logvar_penalty: float = 0.01,
        termination_fn: TerminationFn | None = None,
        env_id: str | None = None,
        env_kwargs: dict[str, Any] | None = None,
        reward_fn: ObservationRewardFn | str | None = None,
        deterministic: bool = False,
        seed: int | None = None,
        device: th.device | str = "auto",
    ) -> None:
        for name, space in (("observation", observation_space), ("action", action_space)):
            if not isinstance(space, spaces.Box) or len(space.shape) != 1:
                raise ValueError(
                    f"EnsembleModel needs a flat Box {name} space, got {space}: flatten the observations "
                    "(gymnasium.wrappers.FlattenObservation) or use a model of another kind"
                )
        assert isinstance(observation_space, spaces.Box) and isinstance(action_space, spaces.Box)  # for mypy
        if not 1 <= n_elites <= n_members:
            raise ValueError(f"Need 1 <= n_elites <= n_members, got n_elites={n_elites}, n_members={n_members}")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.observation_space = observation_space
        self.action_space = action_space
        self.state_dim = self.tangent_dim = int(observation_space.shape[0])
        self.action_dim = int(action_space.shape[0])
        self.action_low = action_space.low.astype(np.float64)
        self.action_high = action_space.high.astype(np.float64)
        self.n_members = int(n_members)
        self.n_elites = int(n_elites)
        self.hidden_sizes = tuple(int(h) for h in hidden_sizes)
        self.activation_fn = activation_fn
        self.learning_rate = float(learning_rate)
        self.weight_decay = float(weight_decay)
        self.batch_size = int(batch_size)
        self.logvar_penalty = float(logvar_penalty)
        self.deterministic = bool(deterministic)
        self.device = get_device(device)
        self.env_id = env_id
        self.env_kwargs = (
            {k: env_kwargs[k] for k in TERMINATION_KWARGS.get(env_id or "", {}) if k in env_kwargs} if env_kwargs else {}
        )
        self.custom_termination = termination_fn is not None
        if termination_fn is None:
            termination_fn = observation_termination_fn(env_id, self.env_kwargs) if env_id is not None else None
            if termination_fn is None:
                raise ValueError(
                    f"No observation-space termination rule is known for env_id={env_id!r}: pass "
                    "termination_fn(next_obs) -> (B,) bool (sb3_naf.dynamics.rewards.never_terminates for tasks "
                    "whose episodes end only by time limit)"
                )
        self.termination_fn: TerminationFn = termination_fn
        #: "known" (rebuilt from env_id by load), "custom" (pass it to load again) or None (the learned reward)
        self.reward_source: str | None = None
        self.reward_fn: ObservationRewardFn | None = None
        if isinstance(reward_fn, str):
            if reward_fn != "known":
                raise ValueError(f"reward_fn must be a function, 'known' or None, got {reward_fn!r}")
            known = observation_reward_fn(env_id, self.env_kwargs or None) if env_id is not None else None
            if known is None:
                raise ValueError(
                    f"No reward known as a function of observations for env_id={env_id!r} (sb3_naf.dynamics.rewards."
                    "observation_reward_fn): pass reward_fn(obs, action, next_obs) -> (B,), or None for the learned one"
                )
            self.reward_fn, self.reward_source = known, "known"
        elif reward_fn is not None:
            self.reward_fn, self.reward_source = reward_fn, "custom"
        #: whether the seed came from the user (the constructor); an unseeded model may be seeded by the algorithm
        self.user_seeded = seed is not None
        init_seed, _ = np.random.SeedSequence(seed).generate_state(2, dtype=np.uint32)
        self.seed(seed)

        self.in_dim = self.state_dim + self.action_dim
        self.out_dim = self.state_dim + 1
        generator = th.Generator().manual_seed(int(init_seed))
        self.network = GaussianEnsembleNetwork(
            self.n_members, self.in_dim, self.out_dim, self.hidden_sizes, activation_fn, generator
        ).to(self.device)
        # Weight decay on the weight matrices only (MBPO decays the weights, not the biases or the variance bounds).
        decayed = [layer.weight for layer in self.network.layers]
        others = [p for name, p in self.network.named_parameters() if not name.endswith(".weight")]
        self.optimizer = th.optim.Adam(
            [{"params": decayed, "weight_decay": self.weight_decay}, {"params": others, "weight_decay": 0.0}],
            lr=self.learning_rate,
        )
        # Standardisation of inputs [obs, action] and targets [delta_obs, reward] (set by fit).
        self.input_mean = th.zeros(self.in_dim, device=self.device)
        self.input_std = th.ones(self.in_dim, device=self.device)
        self.target_mean = th.zeros(self.out_dim, device=self.device)
        self.target_std = th.ones(self.out_dim, device=self.device)
        #: (n_elites,) indices of the predicting members
        self.elites = np.arange(self.n_elites)
        self.fitted = False

    @classmethod
    def from_env(cls, env: gym.Env | VecEnv, **kwargs: Any) -> "EnsembleModel":
        """
        A model with the env's spaces and, unless ``termination_fn`` is given, its built-in termination rule.

        The rules read the observations of the registered env: an env whose observation wrappers change the
        observation space needs ``termination_fn`` (checked for a ``gym.Env`` and the envs of a ``DummyVecEnv``).

        :param env: a Gymnasium env or an SB3 VecEnv
        :param kwargs: the constructor's other arguments
        """
        spec, wrapped = registered_spec(env)
        if spec is not None and "termination_fn" not in kwargs:
            if wrapped:
                raise ValueError(
                    f"{spec.id}'s observation space is changed by a wrapper, so its termination rule on raw "
                    "observations does not apply: pass termination_fn(next_obs) -> (B,) bool"
                )
            kwargs.setdefault("env_id", spec.id)
            kwargs.setdefault("env_kwargs", dict(spec.kwargs))
        return cls(env.observation_space, env.action_space, **kwargs)

    def seed(self, seed: int | None = None) -> None:
        """
        Re-seed the random numbers of :meth:`fit` (splits, bootstraps, shuffles) and :meth:`step` (elite choice,
        Gaussian samples). A model not fitted yet also draws its initial weights anew from the seed, so that it is
        the model built with that seed (an imagination callback seeds an unseeded model this way); a fitted model
        keeps its weights.

        :param seed: ``None``: fresh entropy
        """
        init_seed, data_seed = np.random.SeedSequence(seed).generate_state(2, dtype=np.uint32)
        self._seed = seed
        self.np_random = np.random.default_rng(int(data_seed))
        if getattr(self, "network", None) is not None and not self.fitted:
            generator = th.Generator().manual_seed(int(init_seed))
            fresh = GaussianEnsembleNetwork(
                self.n_members, self.in_dim, self.out_dim, self.hidden_sizes, self.activation_fn, generator
            )
            self.network.load_state_dict(fresh.state_dict())

    # -----------------------------------------------------------------------------------------------------------------
    # Data
    def _check(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return as_batch(states, actions, self.state_dim, self.action_dim)

    def _inputs(self, states: th.Tensor, actions: th.Tensor, dtype: th.dtype = th.float32) -> th.Tensor:
        """
        :param states: (B, obs_dim)
        :param actions: (B, action_dim), env units
        :return: (B, in_dim) standardised [obs, action]
        """
        low = th.as_tensor(self.action_low, dtype=actions.dtype, device=actions.device)
        high = th.as_tensor(self.action_high, dtype=actions.dtype, device=actions.device)
        # The env clips (SB3) or clamps (MuJoCo ctrlrange) actions to the bounds; the data never lies beyond them.
        actions = th.maximum(th.minimum(actions, high), low)
        inputs = th.cat([states, actions], dim=-1).to(dtype)
        return (inputs - self.input_mean.to(dtype)) / self.input_std.to(dtype)

    @property
    def is_fitted(self) -> bool:  # type: ignore[override]  # LearnedDynamicsModel's attribute, kept as `fitted` here
        """Whether :meth:`fit` has run (``fitted``)."""
        return self.fitted

    def _require_fitted(self) -> None:
        if not self.fitted:
            raise RuntimeError("The EnsembleModel has not been fitted: call fit() or fit_replay_buffer() first")

    # -----------------------------------------------------------------------------------------------------------------
    # Training
    def fit(
        self,
        observations: np.ndarray,
        actions: np.ndarray,
        next_observations: np.ndarray,
        rewards: np.ndarray,
        max_epochs: int = 100,
        holdout_ratio: float = 0.2,
        max_holdout: int | None = 5000,
        patience: int = 5,
        improvement_threshold: float = 0.01,
        bootstrap: bool = True,
        verbose: int = 0,
    ) -> dict[str, Any]:
        """
        Fit the ensemble (continuing from its current weights) and choose the elites.

        Inputs and targets are standardised with the mean / std of all given data (a rescaling only, independent of
        the random split), so the NLL weighs each target dimension alike and the log-variance bounds are in units of
        the data's spread. An epoch passes each member once over its bootstrap resample (drawn once per fit) in
        minibatches of ``batch_size``. Before training and after each epoch every member's held-out MSE (standardised
        targets) is measured; a member whose MSE improves by more than ``improvement_threshold`` (relative) saves its
        weights, and training stops once no member has improved for ``patience`` epochs [MBPO: 5] or after
        ``max_epochs``. Each member then gets its saved weights back, and the elites are the ``n_elites`` members with
        the lowest held-out MSE.

        :param observations: (N, obs_dim)
        :param actions: (N, action_dim), env units
        :param next_observations: (N, obs_dim)
        :param rewards: (N,)
        :param max_epochs: epoch limit (0: only evaluate and choose the elites)
        :param holdout_ratio: fraction of the data held out [MBPO: 0.2]; 0: no held-out set, the whole data (not the
            bootstraps) is scored instead, and every epoch counts as an improvement
        :param max_holdout: cap on the held-out size [MBPO: 5000]
        :param patience: epochs without improvement before stopping
        :param improvement_threshold: relative held-out MSE decrease that counts as an improvement [MBPO: 0.01]
        :param bootstrap: each member trains on its own resample with replacement [PETS]; False: on the whole set
        :param verbose: 1 prints one line per epoch
        :return: ``epochs`` (trained), ``train_nll`` (last epoch, mean over members), ``train_nll_history`` (per
            epoch), ``holdout_mse`` (E,) (per member, at the kept weights), ``holdout_mse_history`` (epochs + 1, E),
            ``best_epoch`` (E,), ``elites``, ``n_train``, ``n_holdout``, ``fit_time`` (seconds)
        """
        start = time.perf_counter()
        obs = np.asarray(observations, dtype=np.float64)
        act = np.asarray(actions, dtype=np.float64)
        next_obs = np.asarray(next_observations, dtype=np.float64)
        rew = np.asarray(rewards, dtype=np.float64)
        rew = rew[:, 0] if rew.ndim == 2 and rew.shape[1] == 1 else rew
        n = len(obs)
        if (
            n == 0
            or obs.shape != (n, self.state_dim)
            or act.shape != (n, self.action_dim)
            or next_obs.shape != obs.shape
            or rew.shape != (n,)
        ):
            raise ValueError(
                f"Expected observations and next_observations (N, {self.state_dim}), actions (N, {self.action_dim}) "
                f"and rewards (N,) with N >= 1, got {obs.shape}, {next_obs.shape}, {act.shape}, {rew.shape}"
            )
        if not (np.isfinite(obs).all() and np.isfinite(act).all() and np.isfinite(next_obs).all() and np.isfinite(rew).all()):
            raise ValueError("The training data contains non-finite values: drop those transitions first")
        if not 0.0 <= holdout_ratio < 1.0:
            raise ValueError(f"holdout_ratio must be in [0, 1), got {holdout_ratio}")
        n_holdout = round(n * holdout_ratio)
        if max_holdout is not None:
            n_holdout = min(n_holdout, max_holdout)
        if holdout_ratio > 0 and not 1 <= n_holdout < n:
            raise ValueError(f"{n} transitions are too few for holdout_ratio={holdout_ratio}: need a held-out set")

        # The env clips (SB3) or clamps (MuJoCo) actions to the bounds: the statistics are of the actions that acted.
        act = np.clip(act, self.action_low, self.action_high)
        device = self.device
        x_all = th.as_tensor(np.concatenate([obs, act], axis=1), device=device)
        y_all = th.as_tensor(np.concatenate([next_obs - obs, rew[:, None]], axis=1), device=device)
        with th.no_grad():
            # Statistics in float64; std floored so that constant dimensions (e.g. a fixed target) stay finite.
            self.input_mean = x_all.mean(0).float()
            self.input_std = x_all.std(0, correction=0).clamp_min(1e-6).float()
            self.target_mean = y_all.mean(0).float()
            self.target_std = y_all.std(0, correction=0).clamp_min(CONSTANT_STD).float()
            x_std = self._inputs(x_all[:, : self.state_dim], x_all[:, self.state_dim :])
            y_std = ((y_all - self.target_mean.double()) / self.target_std.double()).float()
        # Outputs that do not vary in the data (Reacher-v5's target position: its change is 0 in every transition) are
        # left out of the loss and predicted as their constant. In the loss they had a target of exactly 0, so the NLL
        # fell without bound as their log-variance went to its floor and past it (the learned bound moves), their
        # precision grew with it, and their tiny mean errors took over the shared layers' updates: on Reacher-v5 the
        # fitted ensemble then predicted the change of the joint angles' cos / sin and of the fingertip no better than
        # "no change" (error / |change| 0.96-0.99 on 2000 held-out random-action steps), benchmarks/results/
        # ensemble_constant_outputs.md
        learned = self.learned_outputs

        rng = self.np_random
        perm = rng.permutation(n)
        hold_idx, train_idx = perm[:n_holdout], perm[n_holdout:]
        x_train, y_train = x_std[train_idx], y_std[train_idx]
        # No held-out set: members are scored on the whole training set.
        x_hold, y_hold = (x_std[hold_idx], y_std[hold_idx]) if n_holdout else (x_train, y_train)
        n_train = len(train_idx)
        e = self.n_members
        if bootstrap:
            resample = rng.integers(n_train, size=(e, n_train))
        else:
            resample = np.tile(np.arange(n_train), (e, 1))

        best_mse = self._holdout_mse(x_hold, y_hold)
        history = [best_mse.copy()]
        best_state = {k: v.detach().clone() for k, v in self.network.state_dict().items()}
        best_epoch = np.zeros(e, dtype=int)
        train_nll: list[float] = []
        epochs_since_update = 0
        epoch = 0
        self.network.train()
        for epoch in range(1, max_epochs + 1):
            order = np.take_along_axis(resample, rng.permuted(np.tile(np.arange(n_train), (e, 1)), axis=1), axis=1)
            epoch_nll = np.zeros(e)
            for begin in range(0, n_train, self.batch_size):
                idx = th.as_tensor(order[:, begin : begin + self.batch_size], device=device)
                mean, logvar = self.network(x_train[idx], None)
                nll = gaussian_nll(mean, logvar, y_train[idx], learned)
                # Each member's loss is its own term: members share no parameters, so the sum trains them
                # independently; the penalty keeps the learned log-variance bounds tight (PETS).
                bounds = self.network.max_logvar.sum() - self.network.min_logvar.sum()
                loss = nll.sum() + self.logvar_penalty * bounds
                if not th.isfinite(loss):
                    raise RuntimeError(
                        f"Non-finite ensemble loss at epoch {epoch}: lower learning_rate or check the data's scale"
                    )
                self.optimizer.zero_grad()
                loss.backward()
                self.optimizer.step()
                epoch_nll += nll.detach().cpu().numpy() * idx.shape[1]
            train_nll.append(float(np.mean(epoch_nll / n_train)))

            mse = self._holdout_mse(x_hold, y_hold)
            history.append(mse)
            improved = (best_mse - mse) / np.abs(best_mse) > improvement_threshold if n_holdout else np.ones(e, bool)
            if improved.any():
                members = th.as_tensor(np.flatnonzero(improved), device=device)
                with th.no_grad():
                    for name, value in self.network.state_dict().items():
                        best_state[name][members] = value[members]
                best_mse[improved] = mse[improved]
                best_epoch[improved] = epoch
                epochs_since_update = 0
            else:
                epochs_since_update += 1
            if verbose:
                print(f"epoch {epoch}: train NLL {train_nll[-1]:.4f}, held-out MSE {np.array2string(mse, precision=4)}")
            if epochs_since_update >= patience:
                break

        self.network.load_state_dict(best_state)
        self.network.eval()
        self.elites = np.sort(np.argsort(best_mse, kind="stable")[: self.n_elites])
        self.fitted = True
        return {
            "epochs": epoch,
            "train_nll": train_nll[-1] if train_nll else float("nan"),
            "train_nll_history": train_nll,
            "holdout_mse": best_mse,
            "holdout_mse_history": np.array(history),
            "best_epoch": best_epoch,
            "elites": self.elites.copy(),
            "n_train": n_train,
            "n_holdout": n_holdout,
            "fit_time": time.perf_counter() - start,
        }

    @th.no_grad()
    def _holdout_mse(self, x: th.Tensor, y: th.Tensor, chunk: int = 10_000) -> np.ndarray:
        """:return: (E,) MSE of each member's mean on standardised targets, over the learned outputs"""
        self.network.eval()
        learned = self.learned_outputs
        total = th.zeros(self.n_members, device=self.device)
        for begin in range(0, len(x), chunk):
            xb, yb = x[begin : begin + chunk], y[begin : begin + chunk]
            mean, _ = self.network(xb.expand(self.n_members, *xb.shape), None)
            total += (mean - yb)[..., learned].square().sum(dim=(1, 2))
        self.network.train()
        return (total / (len(x) * int(learned.sum()))).cpu().numpy().astype(np.float64)

    @property
    def learned_outputs(self) -> th.Tensor:
        """
        (out_dim,) bool: the outputs [delta_obs, reward] that vary in the fitted data; the others (std floored at
        ``CONSTANT_STD``) are predicted as the data's constant, with variance 0. All True before a fit.
        """
        return self.target_std > th.tensor(CONSTANT_STD, dtype=self.target_std.dtype)

    @staticmethod
    def replay_buffer_arrays(
        buffer: ReplayBuffer, n_recent: int | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        The transitions of an SB3 ``ReplayBuffer`` in env units, oldest first, rows (time) then env columns.

        SB3's off-policy algorithms store Box actions scaled to [-1, 1]; they are unscaled with the buffer's action
        bounds. Only the filled part counts (``buffer.size()`` rows; when full, the order starts at ``buffer.pos``).

        :param buffer: an SB3 ``ReplayBuffer`` with a flat Box observation space (not ``optimize_memory_usage``,
            which overwrites the last observation of each episode with the next episode's first)
        :param n_recent: only the last ``n_recent`` rows (a row holds ``buffer.n_envs`` transitions); None: all
        :return: observations (N, obs_dim), actions (N, action_dim), next_observations (N, obs_dim), rewards (N,),
            N = rows x n_envs
        """
        if isinstance(buffer, DictReplayBuffer) or not isinstance(buffer, ReplayBuffer):
            raise ValueError(f"Expected an SB3 ReplayBuffer on flat Box observations, got {type(buffer).__name__}")
        if buffer.optimize_memory_usage:
            raise ValueError(
                "A buffer with optimize_memory_usage=True holds the next episode's first observation in place of each "
                "episode's last next_observation: use optimize_memory_usage=False"
            )
        space = buffer.action_space
        if not isinstance(space, spaces.Box) or not (np.isfinite(space.low).all() and np.isfinite(space.high).all()):
            raise ValueError(f"Unscaling actions needs a Box action space with finite bounds, got {space}")
        if len(buffer.obs_shape) != 1:
            raise ValueError(f"Expected flat observations, got shape {buffer.obs_shape}")
        size = buffer.size()
        rows = size if n_recent is None else min(int(n_recent), size)
        if rows < 1:
            raise ValueError("The replay buffer holds no transitions (or n_recent < 1)")
        # Chronological: without wrap rows 0..pos-1; after a wrap the oldest row is pos.
        idx = (buffer.pos - rows + np.arange(rows)) % buffer.buffer_size

        def flat(array: np.ndarray) -> np.ndarray:
            return np.asarray(array[idx], dtype=np.float64).reshape(rows * buffer.n_envs, *array.shape[2:])

        scaled = flat(buffer.actions)
        low, high = space.low.astype(np.float64), space.high.astype(np.float64)
        actions = low + 0.5 * (scaled + 1.0) * (high - low)  # the inverse of BasePolicy.scale_action
        return flat(buffer.observations), actions, flat(buffer.next_observations), flat(buffer.rewards)

    def fit_replay_buffer(self, buffer: ReplayBuffer, n_recent: int | None = None, **fit_kwargs: Any) -> dict[str, Any]:
        """
        :meth:`fit` on the transitions of an SB3 ``ReplayBuffer`` (see :meth:`replay_buffer_arrays`).

        :param buffer: the algorithm's ``replay_buffer``
        :param n_recent: only the last ``n_recent`` rows (a row holds ``buffer.n_envs`` transitions); None: all
        :param fit_kwargs: passed to :meth:`fit`
        :return: the statistics of :meth:`fit`
        """
        if buffer.action_space.shape != self.action_space.shape or buffer.obs_shape != self.observation_space.shape:
            raise ValueError(
                f"The buffer's spaces ({buffer.observation_space}, {buffer.action_space}) do not match the model's "
                f"({self.observation_space}, {self.action_space})"
            )
        obs, actions, next_obs, rewards = self.replay_buffer_arrays(buffer, n_recent)
        return self.fit(obs, actions, next_obs, rewards, **fit_kwargs)

    # -----------------------------------------------------------------------------------------------------------------
    # Prediction
    @th.no_grad()
    def _elite_outputs(self, states: np.ndarray, actions: np.ndarray, chunk: int = 16_384) -> tuple[np.ndarray, np.ndarray]:
        """
        :param states: (B, obs_dim)
        :param actions: (B, action_dim)
        :param chunk: rows per forward pass (bounds the memory of the hidden activations, n_elites x chunk x width)
        :return: mean and variance of each elite's Gaussian over [delta_obs, reward] in env units, (n_elites, B, O)
        """
        self._require_fitted()
        elites = th.as_tensor(self.elites, device=self.device)
        means, variances = [], []
        for begin in range(0, len(states), chunk):
            inputs = self._inputs(
                th.as_tensor(states[begin : begin + chunk], device=self.device),
                th.as_tensor(actions[begin : begin + chunk], device=self.device),
            )
            mean, logvar = self.network(inputs.expand(len(elites), *inputs.shape), elites)
            learned = self.learned_outputs.double()
            means.append((mean.double() * learned * self.target_std.double() + self.target_mean.double()).cpu().numpy())
            variances.append((th.exp(logvar.double()) * learned * self.target_std.double().square()).cpu().numpy())
        return np.concatenate(means, axis=1), np.concatenate(variances, axis=1)

    def _sample(self, mean: np.ndarray, var: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One random elite per row, then a sample of its Gaussian: (B, O), and that elite's variance (B, O)."""
        batch = mean.shape[1]
        rows = np.arange(batch)
        member = self.np_random.integers(len(self.elites), size=batch)
        mu, v = mean[member, rows], var[member, rows]
        return mu + np.sqrt(v) * self.np_random.standard_normal(mu.shape), v

    def predict(
        self, states: np.ndarray, actions: np.ndarray, deterministic: bool = True, return_variance: bool = False
    ) -> tuple[np.ndarray, ...]:
        """
        :param states: (B, obs_dim)
        :param actions: (B, action_dim), env units
        :param deterministic: the mean over the elites; False: a sample from a random elite's Gaussian (as :meth:`step`)
        :param return_variance: also return the variances: deterministic, those of the elite mixture (mean of the
            elites' variances plus the variance of their means, i.e. aleatoric + epistemic); sampled, the chosen elite's
        :return: next_obs (B, obs_dim), rewards (B,) [, next_obs variance (B, obs_dim), reward variance (B,)]
        """
        states, actions = self._check(states, actions)
        mean, var = self._elite_outputs(states, actions)
        if deterministic:
            out = mean.mean(axis=0)
            out_var = var.mean(axis=0) + mean.var(axis=0)
        else:
            out, out_var = self._sample(mean, var)
        next_obs, rewards = states + out[:, : self.state_dim], out[:, self.state_dim]
        if self.reward_fn is not None:  # the task's reward of the predicted transition (the env clips the action)
            rewards = np.asarray(
                self.reward_fn(states, np.clip(actions, self.action_low, self.action_high), next_obs), dtype=np.float64
            )
        if return_variance:
            return next_obs, rewards, out_var[:, : self.state_dim], out_var[:, self.state_dim]
        return next_obs, rewards

    def mean_prediction(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """:return: the elite-mean next observation, (B, obs_dim)"""
        return self.predict(states, actions, deterministic=True)[0]

    def disagreement(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:  # type: ignore[override]
        """
        How much the elites disagree on the next observation: the std over elites of their mean predictions, per
        observation dimension in units of the fitted targets' std, averaged over the dimensions (epistemic spread;
        MBPO's and MOPO's measure of where the data ends).

        :param states: (B, obs_dim)
        :param actions: (B, action_dim), env units
        :return: (B,)
        """
        states, actions = self._check(states, actions)
        mean, _ = self._elite_outputs(states, actions)
        scale = self.target_std[: self.state_dim].double().cpu().numpy()
        learned = self.learned_outputs[: self.state_dim].cpu().numpy()  # a constant output has no spread to average in
        return np.mean(mean[:, :, : self.state_dim][:, :, learned].std(axis=0) / scale[learned], axis=1)

    def step(self, states: np.ndarray, actions: np.ndarray) -> StepResult:
        """
        One model step per row: a random elite's Gaussian sampled (MBPO), or the elite mean with ``deterministic``.

        :param states: (B, obs_dim)
        :param actions: (B, action_dim), env units (clipped to the bounds, as the env does)
        """
        next_obs, rewards = self.predict(states, actions, deterministic=self.deterministic)
        return StepResult(next_obs, rewards, np.asarray(self.termination_fn(next_obs), dtype=bool))

    def reward(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
        """
        The elite-mean predicted reward of (x_t, u_t); the learned reward is a function of x_t and u_t, so
        ``next_states`` is not used.

        :return: (B,)
        """
        return self.predict(states, actions, deterministic=True)[1]

    # -----------------------------------------------------------------------------------------------------------------
    # Derivatives (of the elite-mean prediction, by autograd in float64)
    def _mean_function(self) -> Callable[[th.Tensor], th.Tensor]:
        """:return: z = [x, u] (T, n + m) -> elite mean [next_obs, reward] (T, n + 1), in float64"""
        self._require_fitted()
        params = {k: v.detach().double() for k, v in self.network.named_parameters()}
        elites = th.as_tensor(self.elites, device=self.device)
        target_mean, target_std = self.target_mean.double(), self.target_std.double()
        learned = self.learned_outputs.double()
        n = self.state_dim

        def mean_fn(z: th.Tensor) -> th.Tensor:
            inputs = self._inputs(z[:, :n], z[:, n:], th.float64)
            mean, _ = functional_call(self.network, params, (inputs.expand(len(elites), *inputs.shape), elites))
            out = mean.mean(0) * learned * target_std + target_mean
            return th.cat([z[:, :n] + out[:, :n], out[:, n:]], dim=1)

        return mean_fn

    def _z(self, states: np.ndarray, actions: np.ndarray) -> th.Tensor:
        states, actions = self._check(states, actions)
        return th.as_tensor(np.concatenate([states, actions], axis=1), dtype=th.float64, device=self.device)

    def linearize(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Jacobians of the elite-mean prediction x_{t+1} = x_t + mean delta(x_t, u_t) (autograd).

        :param states: (T, obs_dim)
        :param actions: (T, action_dim)
        :return: A (T, obs_dim, obs_dim), B (T, obs_dim, action_dim)
        """
        z = self._z(states, actions)
        mean_fn = self._mean_function()
        n = self.state_dim
        # Rows do not interact (no batch statistics), so the Jacobian of the sum over rows holds each row's own.
        jac = jacrev(lambda z_: mean_fn(z_)[:, :n].sum(0))(z)  # (n, T, n + m)
        jac = jac.permute(1, 0, 2).cpu().numpy()
        return jac[:, :, :n], jac[:, :, n:]

    def reward_expansion(self, states: np.ndarray, actions: np.ndarray) -> RewardExpansion:
        """
        Gradient and Hessian of the elite-mean predicted reward r(x, u) (autograd; exact second derivatives of the
        network, which need not be negative definite: iLQG's regularisation handles that).

        :param states: (T, obs_dim)
        :param actions: (T, action_dim)
        """
        z = self._z(states, actions)
        mean_fn = self._mean_function()
        n = self.state_dim

        def total_reward(z_: th.Tensor) -> th.Tensor:
            return mean_fn(z_)[:, n].sum()

        with th.no_grad():
            r = mean_fn(z)[:, n].cpu().numpy()
        gradient = grad(total_reward)
        g = gradient(z).cpu().numpy()  # (T, n + m)
        # As in linearize: the Hessian of the total reward is block diagonal over rows.
        hess = jacrev(lambda z_: gradient(z_).sum(0))(z).permute(1, 0, 2).cpu().numpy()  # (T, n + m, n + m)
        return RewardExpansion(r, g[:, :n], g[:, n:], hess[:, :n, :n], hess[:, n:, n:], hess[:, n:, :n])

    # -----------------------------------------------------------------------------------------------------------------
    # Persistence
    def _constructor_args(self) -> dict[str, Any]:
        return {
            "n_members": self.n_members,
            "n_elites": self.n_elites,
            "hidden_sizes": list(self.hidden_sizes),
            "activation_fn": _class_path(self.activation_fn),
            "learning_rate": self.learning_rate,
            "weight_decay": self.weight_decay,
            "batch_size": self.batch_size,
            "logvar_penalty": self.logvar_penalty,
            "env_id": self.env_id,
            "env_kwargs": dict(self.env_kwargs),
            "reward_fn": "known" if self.reward_source == "known" else None,
            "deterministic": self.deterministic,
            "seed": self._seed,
        }

    def save(self, path: str | Path) -> None:
        """
        Write weights, standardisation, elites, optimizer state and constructor arguments (``torch.save`` of plain
        data, loadable with ``weights_only=True``). A custom ``termination_fn`` is not written: pass it to
        :meth:`load` again.

        :param path: file path
        """
        spaces_data = {
            name: {"low": th.as_tensor(space.low), "high": th.as_tensor(space.high), "dtype": str(space.dtype)}
            for name, space in (("observation_space", self.observation_space), ("action_space", self.action_space))
        }
        th.save(
            {
                "format": SAVE_FORMAT,
                "spaces": spaces_data,
                "constructor": self._constructor_args(),
                "custom_termination": self.custom_termination,
                "custom_reward": self.reward_source == "custom",
                "user_seeded": self.user_seeded,
                "network": self.network.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "normalisation": {
                    "input_mean": self.input_mean,
                    "input_std": self.input_std,
                    "target_mean": self.target_mean,
                    "target_std": self.target_std,
                },
                "elites": th.as_tensor(self.elites),
                "fitted": self.fitted,
            },
            path,
        )

    @classmethod
    def load(
        cls,
        path: str | Path,
        termination_fn: TerminationFn | None = None,
        device: th.device | str = "auto",
        reward_fn: ObservationRewardFn | None = None,
    ) -> "EnsembleModel":
        """
        Rebuild a saved model; it predicts exactly as the saved one. Its random numbers restart from the saved seed
        (call :meth:`seed` to choose another).

        :param path: file written by :meth:`save`
        :param termination_fn: required when the saved model had a custom one (it is not saved); else optional
        :param device: torch device
        :param reward_fn: required when the saved model had a custom one (a ``"known"`` one is rebuilt)
        """
        # On the CPU first: the spaces and elites become numpy arrays; load_state_dict copies onto the model's device.
        data = th.load(path, map_location="cpu", weights_only=True)
        if data.get("format") != SAVE_FORMAT:
            raise ValueError(f"{path} is not an EnsembleModel file of format {SAVE_FORMAT}")
        if data["custom_termination"] and termination_fn is None:
            raise ValueError(f"The model saved in {path} had a custom termination_fn, which is not saved: pass it to load()")
        if data.get("custom_reward", False) and reward_fn is None:
            raise ValueError(f"The model saved in {path} had a custom reward_fn, which is not saved: pass it to load()")
        box = {
            name: spaces.Box(low=item["low"].numpy(), high=item["high"].numpy(), dtype=np.dtype(item["dtype"]))
            for name, item in data["spaces"].items()
        }
        kwargs: dict[str, Any] = dict(data["constructor"])
        kwargs["activation_fn"] = _import_class(kwargs["activation_fn"])
        if reward_fn is not None:
            kwargs["reward_fn"] = reward_fn
        model = cls(box["observation_space"], box["action_space"], **kwargs, termination_fn=termination_fn, device=device)
        model.custom_termination = bool(data["custom_termination"])
        model.user_seeded = bool(data["user_seeded"])
        model.network.load_state_dict(data["network"])
        model.optimizer.load_state_dict(data["optimizer"])
        for name, value in data["normalisation"].items():
            setattr(model, name, value.to(model.device))
        model.elites = data["elites"].numpy()
        model.fitted = bool(data["fitted"])
        model.network.eval()
        return model

    def __repr__(self) -> str:
        return (
            f"EnsembleModel(obs_dim={self.state_dim}, action_dim={self.action_dim}, n_members={self.n_members}, "
            f"n_elites={self.n_elites}, hidden_sizes={self.hidden_sizes}, fitted={self.fitted})"
        )
