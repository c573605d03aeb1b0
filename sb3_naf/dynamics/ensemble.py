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

The parts: :mod:`~sb3_naf.dynamics.ensemble_network` (the network, its loss and optimizer),
:mod:`~sb3_naf.dynamics.ensemble_training` (the fit's data checks, held-out split, bootstraps, minibatch order and early
stopping; reading replay buffers), :mod:`~sb3_naf.dynamics.ensemble_derivatives` (autograd derivatives of the elite
mean), :mod:`~sb3_naf.dynamics.ensemble_args` (the constructor's checks, termination rule and reward function),
:mod:`~sb3_naf.dynamics.ensemble_io` (the save file) and this module (:class:`EnsembleModel`).
"""

# Over ~600 lines by a little: one class, whose methods are the DynamicsModel interface and the fit's outer loop.

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.utils import get_device
from stable_baselines3.common.vec_env import VecEnv
from torch import nn

# The names of the ensemble's sibling modules are importable from this one too (pickled models name the network's
# classes here); the imports marked noqa: F401 are only these re-exports.
from sb3_naf.dynamics import ensemble_io
from sb3_naf.dynamics.anchored import anchored_rollouts
from sb3_naf.dynamics.base import (
    BufferFittedModel,
    ImaginationStarts,
    ImaginedRollouts,
    RewardExpansion,
    RolloutPolicy,
    StepResult,
    as_batch,
)
from sb3_naf.dynamics.ensemble_args import check_spaces_and_sizes, env_arguments, reward_rule, termination_rule
from sb3_naf.dynamics.ensemble_derivatives import MeanFunction, elite_mean_function, reward_derivatives, transition_jacobians
from sb3_naf.dynamics.ensemble_io import SAVE_FORMAT  # noqa: F401
from sb3_naf.dynamics.ensemble_network import (
    EnsembleLinear,  # noqa: F401
    GaussianEnsembleNetwork,
    ensemble_optimizer,
    gaussian_nll,
)
from sb3_naf.dynamics.ensemble_training import (
    CONSTANT_STD,
    BestMembers,
    epoch_order,
    fit_arrays,
    holdout_size,
    replay_buffer_arrays,
    split_data,
)
from sb3_naf.dynamics.rewards import ObservationRewardFn, TerminationFn
from sb3_naf.dynamics.terminations import NEVER_TERMINATING_ENVS, TERMINATION_KWARGS, observation_termination_fn  # noqa: F401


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
    :param anchored_imagination: :meth:`imagine` steps from each start's recorded continuation with the elite mean's
        predicted difference, x' = x'^real + g(x, u) - g(x^real, u^real) (:mod:`sb3_naf.dynamics.anchored`), instead of
        sampling free rollouts; needs the starts' recorded continuations, which
        :class:`~sb3_naf.callbacks.ImaginationRolloutCallback` supplies for such a model [sb3_naf: False, MBPO's form]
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
        anchored_imagination: bool = False,
        seed: int | None = None,
        device: th.device | str = "auto",
    ) -> None:
        check_spaces_and_sizes(observation_space, action_space, n_members, n_elites, batch_size)
        assert isinstance(observation_space, spaces.Box) and isinstance(action_space, spaces.Box)  # for mypy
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
        self.anchored_imagination = bool(anchored_imagination)
        self.device = get_device(device)
        self.env_id = env_id
        self.env_kwargs = (
            {k: env_kwargs[k] for k in TERMINATION_KWARGS.get(env_id or "", {}) if k in env_kwargs} if env_kwargs else {}
        )
        self.custom_termination = termination_fn is not None
        self.termination_fn: TerminationFn = termination_rule(termination_fn, env_id, self.env_kwargs)
        #: "known" (rebuilt from env_id by load), "custom" (pass it to load again) or None (the learned reward)
        self.reward_fn, self.reward_source = reward_rule(reward_fn, env_id, self.env_kwargs)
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
        self.optimizer = ensemble_optimizer(self.network, self.learning_rate, self.weight_decay)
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
        return cls(env.observation_space, env.action_space, **env_arguments(env, kwargs))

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
        weights, and training stops once no member has improved for ``patience`` epochs or after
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
        :param patience: epochs without improvement before stopping [MBPO: 5]
        :param improvement_threshold: relative held-out MSE decrease that counts as an improvement [MBPO: 0.01]
        :param bootstrap: each member trains on its own resample with replacement [PETS]; False: on the whole set
        :param verbose: 1 prints one line per epoch
        :return: ``epochs`` (trained), ``train_nll`` (last epoch, mean over members), ``train_nll_history`` (per
            epoch), ``holdout_mse`` (E,) (per member, at the kept weights), ``holdout_mse_history`` (epochs + 1, E),
            ``best_epoch`` (E,), ``elites``, ``n_train``, ``n_holdout``, ``fit_time`` (seconds)
        """
        start = time.perf_counter()
        obs, act, next_obs, rew = fit_arrays(
            observations, actions, next_observations, rewards, self.state_dim, self.action_dim
        )
        n_holdout = holdout_size(len(obs), holdout_ratio, max_holdout)
        x_std, y_std = self._standardise(obs, act, next_obs, rew)
        # Outputs that do not vary in the data (Reacher-v5's target position: its change is 0 in every transition) are
        # left out of the loss and predicted as their constant: with a target of exactly 0 their NLL falls without
        # bound as their log-variance falls, and their growing precision takes over the shared layers' updates
        # (measured: benchmarks/results/ensemble_constant_outputs.md).
        learned = self.learned_outputs

        split = split_data(self.np_random, len(obs), n_holdout, self.n_members, bootstrap)
        x_train, y_train = x_std[split.train], y_std[split.train]
        # No held-out set: members are scored on the whole training set.
        x_hold, y_hold = (x_std[split.holdout], y_std[split.holdout]) if n_holdout else (x_train, y_train)

        best = BestMembers(self.network, self._holdout_mse(x_hold, y_hold), improvement_threshold, not n_holdout, self.device)
        epochs, train_nll = self._train_epochs(
            (x_train, y_train), (x_hold, y_hold), split.resample, learned, best, max_epochs, patience, verbose
        )
        self.network.load_state_dict(best.best_state)
        self.network.eval()
        self.elites = np.sort(np.argsort(best.best_mse, kind="stable")[: self.n_elites])
        self.fitted = True
        return {
            "epochs": epochs,
            "train_nll": train_nll[-1] if train_nll else float("nan"),
            "train_nll_history": train_nll,
            "holdout_mse": best.best_mse,
            "holdout_mse_history": np.array(best.history),
            "best_epoch": best.best_epoch,
            "elites": self.elites.copy(),
            "n_train": len(split.train),
            "n_holdout": n_holdout,
            "fit_time": time.perf_counter() - start,
        }

    def _train_epochs(
        self,
        train: tuple[th.Tensor, th.Tensor],
        holdout: tuple[th.Tensor, th.Tensor],
        resample: np.ndarray,
        learned: th.Tensor,
        best: BestMembers,
        max_epochs: int,
        patience: int,
        verbose: int,
    ) -> tuple[int, list[float]]:
        """
        Train epoch by epoch, scoring the members on the held-out set after each, until ``best`` has seen no
        improvement for ``patience`` epochs or after ``max_epochs``.

        :param train: standardised training inputs (N_train, in_dim) and targets (N_train, out_dim)
        :param holdout: standardised held-out inputs and targets (the training set when there is no held-out set)
        :param resample: (E, N_train) each member's resample of the training set
        :param learned: (out_dim,) bool, the outputs in the loss
        :param best: the per-member best weights and early stopping, updated after each epoch
        :param max_epochs: epoch limit
        :param patience: epochs without improvement before stopping
        :param verbose: 1 prints one line per epoch
        :return: the number of epochs trained and each epoch's training NLL
        """
        train_nll: list[float] = []
        epoch = 0
        self.network.train()
        for epoch in range(1, max_epochs + 1):
            order = epoch_order(self.np_random, resample)
            train_nll.append(self._train_epoch(*train, order, learned, epoch))
            mse = self._holdout_mse(*holdout)
            best.update(mse, epoch)
            if verbose:
                print(f"epoch {epoch}: train NLL {train_nll[-1]:.4f}, held-out MSE {np.array2string(mse, precision=4)}")
            if best.epochs_since_update >= patience:
                break
        return epoch, train_nll

    def _standardise(
        self, obs: np.ndarray, act: np.ndarray, next_obs: np.ndarray, rew: np.ndarray
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        Set the standardisation to the mean / std of the given transitions and apply it.

        :param obs: (N, obs_dim)
        :param act: (N, action_dim), env units
        :param next_obs: (N, obs_dim)
        :param rew: (N,)
        :return: standardised inputs [obs, action] (N, in_dim) and targets [delta_obs, reward] (N, out_dim), float32
        """
        # The env clips (SB3) or clamps (MuJoCo) actions to the bounds: the statistics are of the actions that acted.
        act = np.clip(act, self.action_low, self.action_high)
        x_all = th.as_tensor(np.concatenate([obs, act], axis=1), device=self.device)
        y_all = th.as_tensor(np.concatenate([next_obs - obs, rew[:, None]], axis=1), device=self.device)
        with th.no_grad():
            # Statistics in float64; std floored so that constant dimensions (e.g. a fixed target) stay finite.
            self.input_mean = x_all.mean(0).float()
            self.input_std = x_all.std(0, correction=0).clamp_min(1e-6).float()
            self.target_mean = y_all.mean(0).float()
            self.target_std = y_all.std(0, correction=0).clamp_min(CONSTANT_STD).float()
            x_std = self._inputs(x_all[:, : self.state_dim], x_all[:, self.state_dim :])
            y_std = ((y_all - self.target_mean.double()) / self.target_std.double()).float()
        return x_std, y_std

    def _train_epoch(self, x_train: th.Tensor, y_train: th.Tensor, order: np.ndarray, learned: th.Tensor, epoch: int) -> float:
        """
        One pass of every member over its resample, in minibatches of ``batch_size`` (one Adam step each).

        :param x_train: (N_train, in_dim) standardised inputs
        :param y_train: (N_train, out_dim) standardised targets
        :param order: (E, N_train) this epoch's indices into the training transitions, per member
        :param learned: (out_dim,) bool, the outputs in the loss
        :param epoch: the epoch's number (for the error message)
        :return: the epoch's NLL, mean over members of each member's mean over its minibatches' transitions
        """
        n_train = order.shape[1]
        epoch_nll = np.zeros(self.n_members)
        for begin in range(0, n_train, self.batch_size):
            idx = th.as_tensor(order[:, begin : begin + self.batch_size], device=self.device)
            mean, logvar = self.network(x_train[idx], None)
            nll = gaussian_nll(mean, logvar, y_train[idx], learned)
            # Each member's loss is its own term: members share no parameters, so the sum trains them
            # independently; the penalty keeps the learned log-variance bounds tight (PETS).
            bounds = self.network.max_logvar.sum() - self.network.min_logvar.sum()
            loss = nll.sum() + self.logvar_penalty * bounds
            if not th.isfinite(loss):
                raise RuntimeError(f"Non-finite ensemble loss at epoch {epoch}: lower learning_rate or check the data's scale")
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            epoch_nll += nll.detach().cpu().numpy() * idx.shape[1]
        return float(np.mean(epoch_nll / n_train))

    @th.no_grad()
    def _holdout_mse(self, x: th.Tensor, y: th.Tensor, chunk: int = 10_000) -> np.ndarray:
        """
        :param x: (N, in_dim) standardised inputs
        :param y: (N, out_dim) standardised targets
        :param chunk: rows per forward pass
        :return: (E,) MSE of each member's mean on the standardised targets, over the learned outputs
        """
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

    replay_buffer_arrays = staticmethod(replay_buffer_arrays)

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
        """
        The elite-mean next observation, as ``predict``'s, without its rewards: anchored imagination calls this on
        every imagined step, where a ``reward_fn`` would be evaluated for nothing.

        :return: (B, obs_dim)
        """
        states, actions = self._check(states, actions)
        mean, _ = self._elite_outputs(states, actions)
        return states + mean.mean(axis=0)[:, : self.state_dim]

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

    @property
    def uses_reference_trajectory(self) -> bool:
        """Whether :meth:`imagine` needs each start's recorded continuation (``anchored_imagination``)."""
        return self.anchored_imagination

    def imagine(self, starts: ImaginationStarts, policy: RolloutPolicy, length: int) -> ImaginedRollouts:
        """
        Closed-loop rollouts of ``length`` steps: :meth:`step` from the start observations (MBPO's), or with
        ``anchored_imagination`` the recorded continuation plus the elite mean's predicted difference
        (:func:`~sb3_naf.dynamics.anchored.anchored_rollouts`; rewards from ``reward_fn`` where given, else the learned
        reward at (x, u)).

        :param starts: ``m`` start points (with ``anchored_imagination`` also their recorded continuations)
        :param policy: (obs, rollout indices) -> actions in env units
        :param length: l
        :return: the rollouts, arrays of shape (m, l, ...)
        """
        if not self.anchored_imagination:
            return super().imagine(starts, policy, length)
        self._require_fitted()

        def reward(states: np.ndarray, actions: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
            if self.reward_fn is not None:
                return np.asarray(self.reward_fn(states, actions, next_obs), dtype=np.float64)
            return self.predict(states, actions, deterministic=True)[1]

        return anchored_rollouts(
            starts,
            policy,
            length,
            self.mean_prediction,
            reward,
            lambda states, actions, next_obs: self.termination_fn(next_obs),
            self.action_low,
            self.action_high,
            "EnsembleModel(anchored_imagination=True)",
        )

    def reward(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
        """
        The elite-mean predicted reward of (x_t, u_t); the learned reward is a function of x_t and u_t, so
        ``next_states`` is not used.

        :return: (B,)
        """
        return self.predict(states, actions, deterministic=True)[1]

    # -----------------------------------------------------------------------------------------------------------------
    # Derivatives (of the elite-mean prediction, by autograd in float64: sb3_naf.dynamics.ensemble_derivatives)
    def _mean_function(self) -> MeanFunction:
        """:return: z = [x, u] (T, n + m) -> elite mean [next_obs, reward] (T, n + 1), in float64"""
        self._require_fitted()
        elites = th.as_tensor(self.elites, device=self.device)
        return elite_mean_function(
            self.network, elites, self._inputs, self.target_mean, self.target_std, self.learned_outputs, self.state_dim
        )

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
        return transition_jacobians(self._mean_function(), z, self.state_dim)

    def reward_expansion(self, states: np.ndarray, actions: np.ndarray) -> RewardExpansion:
        """
        Gradient and Hessian of the elite-mean predicted reward r(x, u) (autograd; exact second derivatives of the
        network, which need not be negative definite: iLQG's regularisation handles that).

        :param states: (T, obs_dim)
        :param actions: (T, action_dim)
        """
        z = self._z(states, actions)
        return reward_derivatives(self._mean_function(), z, self.state_dim)

    # -----------------------------------------------------------------------------------------------------------------
    # Persistence
    def save(self, path: str | Path) -> None:
        """
        Write weights, standardisation, elites, optimizer state and constructor arguments (``torch.save`` of plain
        data, loadable with ``weights_only=True``; the format: ``sb3_naf.dynamics.ensemble_io``). A custom
        ``termination_fn`` is not written: pass it to :meth:`load` again.

        :param path: file path
        """
        ensemble_io.write(self, path)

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
        data, observation_space, action_space, kwargs = ensemble_io.read(path, termination_fn, reward_fn)
        model = cls(observation_space, action_space, **kwargs, termination_fn=termination_fn, device=device)
        ensemble_io.restore(model, data)
        return model

    def __repr__(self) -> str:
        return (
            f"EnsembleModel(obs_dim={self.state_dim}, action_dim={self.action_dim}, n_members={self.n_members}, "
            f"n_elites={self.n_elites}, hidden_sizes={self.hidden_sizes}, fitted={self.fitted})"
        )
