"""
:class:`TVLGModel`: the fitted time-varying linear-Gaussian model behind the :class:`~sb3_naf.dynamics.DynamicsModel`
interface: its construction, steps, derivatives and imagination on states [x, t] (its fit is in
:mod:`~sb3_naf.dynamics.tvlg.fit`, its save / load in :mod:`~sb3_naf.dynamics.tvlg.persistence`).
"""

import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from sb3_naf.common.env_util import registered_spec
from sb3_naf.dynamics.base import (
    ImaginationStarts,
    ImaginedRollouts,
    LearnedDynamicsModel,
    RewardExpansion,
    RolloutPolicy,
    StepResult,
    as_batch,
    reference_continuations,
)
from sb3_naf.dynamics.rewards import observation_reward_fn
from sb3_naf.dynamics.terminations import TERMINATION_KWARGS, observation_termination_fn
from sb3_naf.dynamics.tvlg import fit as fitting
from sb3_naf.dynamics.tvlg import persistence
from sb3_naf.dynamics.tvlg.persistence import SAVE_FORMAT  # noqa: F401  (stays importable from here)

#: (obs (B, obs_dim), actions (B, action_dim), next_obs (B, obs_dim)) -> rewards (B,)
ObservationRewardFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
#: (obs (B, obs_dim), actions (B, action_dim), next_obs (B, obs_dim)) -> terminated (B,) bool
ObservationTerminationFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]

PRIORS = ("global", "gmm", None)


def no_terminations(observations: np.ndarray, actions: np.ndarray, next_observations: np.ndarray) -> np.ndarray:
    """:return: (B,) False, the default termination rule of :class:`TVLGModel`"""
    return np.zeros(len(next_observations), dtype=bool)


class TVLGModel(LearnedDynamicsModel):
    """
    Time-varying linear-Gaussian dynamics x_{t+1} ~ N(F_t [x_t; u_t] + f_t, Sigma_t) on flat observations, fitted by
    :meth:`fit` (or :meth:`fit_store`) on N time-aligned episodes with a Normal-inverse-Wishart prior (Sec. 5.3 of
    the paper; Levine & Abbeel 2014).

    **Fit at each t.** The episodes valid at t give the empirical mean mu_hat and biased covariance S_hat of
    y = [x_t; u_t; x_{t+1}]. With the NIW prior (mu0, Phi, m, n0) the covariance is the posterior's
    Sigma = (N S_hat + Phi + N m / (N + m) (mu_hat - mu0)(mu_hat - mu0)^T) / (N + n0), the mean mu_hat; ``ridge`` is
    added to the [x; u] block and the Gaussian is conditioned on [x; u] (:func:`condition_gaussian`).

    - ``prior="global"``: (mu0, Sigma0) of one Gaussian over all valid transitions pooled over t and episodes,
      Phi = n0 Sigma0, m = n0 = ``prior_strength`` (about one pseudo-sample, [Levine & Abbeel 2014]). A time-invariant
      system is then fitted well from a handful of episodes.
    - ``prior="gmm"``: a Gaussian mixture of up to ``gmm_components`` components (EM, :func:`fit_gaussian_mixture`,
      deterministic given the seed; one component per 2 (2 dx + du) pooled points at most) over the pooled points; at
      t, mu0 and Sigma0 are those of the mixture weighted by the mean responsibilities of the points at t (Sigma0 with
      the spread of the component means), Phi = n0 Sigma0, m = n0 = ``prior_strength``.
    - ``prior=None``: the empirical fit plus the ridge only; rank-deficient (F_t shrunk towards 0 along the directions
      the data do not span) whenever fewer than dx + du + 1 episodes are valid at t, and an exact fit (Sigma_t only
      the floor) with dx + du + 1; :meth:`fit` warns (``UserWarning``) naming such time steps.

    A time step at which no episode is valid (all shorter) gets the pooled global linear fit (the conditional of the
    pooled Gaussian, :attr:`global_F`, :attr:`global_f`, :attr:`global_covariance`). Each fit replaces the previous
    one entirely; the model keeps only the fitted arrays (T x d^2), never the data.

    **Rewards.** ``reward_fn(obs, actions, next_obs) -> (B,)`` when given (:meth:`from_env` gives the env's own
    reward on observations where the observation determines it, :func:`~sb3_naf.dynamics.rewards.observation_reward_fn`:
    Reacher-v5, CartpoleSwingup, Reacher3 and Peg); else, when :meth:`fit` gets rewards, a
    global quadratic model r(x, u) ~ c + g^T z + 1/2 z^T H z, z = [x; u], by ridge least squares over all valid
    transitions (:func:`fit_quadratic_reward`, RMSE in :attr:`reward_fit_rmse`); it ignores x_{t+1}. Without either,
    the model is dynamics-only: :meth:`transition` and :meth:`linearize` work, the methods that need rewards raise.

    **States** are [x, t] (``state_dim = obs_dim + 1``, see :meth:`states_from_observations`); the time entry selects
    (F_t, f_t, Sigma_t) and is rounded to the nearest integer. A time index at or past the horizon T uses the last
    fitted step T - 1 (the step still advances the time entry to t + 1); :meth:`imagine` instead stops a rollout at T.
    Actions are clipped to [action_low, action_high] before they enter the model (the env executes clipped actions),
    in :meth:`fit` too; :meth:`linearize` and :meth:`reward_expansion` give the derivatives of the unclipped model at
    the clipped point.

    :param observation_dim: dx, the size of the (flat) observations
    :param action_dim: du
    :param action_low: (du,) lower action bounds in env units (default: -inf)
    :param action_high: (du,) upper action bounds in env units (default: +inf)
    :param prior: ``"global"``, ``"gmm"`` or ``None`` (see above) [Levine & Abbeel 2014: GMM; sb3_naf: global, which
        needs no clustering and carries time-invariant structure]
    :param prior_strength: n0 = m, the prior's pseudo-samples [Levine & Abbeel 2014; cbfinn/gps: about 1]
    :param ridge: relative ridge on the [x; u] covariance before conditioning (times each input's variance, see
        :func:`condition_gaussian`), and the smallest eigenvalue of every fitted covariance relative to its scale
        (Sigma_t: the variance of x_{t+1}; the start covariance: that of all observations; see
        :func:`make_positive_definite`) [cbfinn/gps: 1e-6, absolute]
    :param reward_fn: (obs, actions, next_obs) -> (B,) rewards in numpy (vectorised); not saved: pass it to :meth:`load`
    :param reward_ridge: ridge of the quadratic reward fit, relative to the standardised features' scale
    :param expansion_reward: the reward that :meth:`reward_expansion` (KL-iLQG's quadratic expansion) expands:
        ``"reward_fn"`` (the ``reward_fn`` where given, by finite differences; else the quadratic fit) or ``"fit"``
        (the quadratic fit to the episodes' rewards, fitted also beside a ``reward_fn``: a smooth surrogate where the
        reward has steps, such as Peg's success bonus, whose finite differences are zero or huge; measured in
        benchmarks/results/learned_models_peg_reward.md). Imagined rewards always come from ``reward_fn`` where given
    :param termination_fn: (obs, actions, next_obs) -> (B,) bool; default: the rule of ``env_id`` when given, else no
        terminations. A custom function is not saved: pass it to :meth:`load`.
    :param env_id: a registered env id whose termination rule on observations is known
        (:func:`sb3_naf.dynamics.ensemble.observation_termination_fn`; :meth:`from_env` sets it)
    :param env_kwargs: the kwargs the env was made with (``env.spec.kwargs``), read by that rule
    :param imagination_noise: :meth:`imagine` samples x' ~ N(F_t z + f_t, Sigma_t); False: the mean
    :param anchored_imagination: :meth:`imagine` predicts the **deviation** from each start's real trajectory
        instead of the next observation: x_{t+k} = x^real_{t+k} + d_k, d_0 = 0, d_{k+1} = A_t d_k + B_t (u_k -
        u^real_{t+k}) with (A_t, B_t) the blocks of F_t, as iLQG uses the linear model around its nominal trajectory.
        The offset f_t, which the model predicts worst, then never enters, and the recorded trajectory carries the
        true noise (no Sigma_t sample is added). Measured on Peg's held-out episodes under changed actions: RMS error
        0.085 / 0.178 / 0.438 std at k = 1 / 3 / 10 against the free prediction's 0.159 / 0.299 / 0.640
        (benchmarks/results/tvlg_fit_Peg-v0.md). A rollout stops where the recorded continuation does (the episode's
        end, or steps not taken yet). Needs the starts' ``reference_observations`` and ``reference_actions``, which
        :class:`~sb3_naf.callbacks.ImaginationRolloutCallback` supplies for such a model (see
        :attr:`uses_reference_trajectory`) [sb3_naf: False, the paper's form]
    :param gmm_components: the most mixture components of ``prior="gmm"``
    :param seed: seed of :attr:`rng` (the samples of :meth:`imagine`) and of the mixture's seeding; ``None``: fresh
        entropy (a callback may then call :meth:`seed` with the algorithm's seed, see :attr:`user_seeded`)
    """

    #: observations are the model's states (with the time index appended): imagination records no simulator state
    records_simulator_state = False

    rng_attribute = "rng"

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        action_low: np.ndarray | None = None,
        action_high: np.ndarray | None = None,
        prior: str | None = "global",
        prior_strength: float = 1.0,
        ridge: float = 1e-6,
        reward_fn: ObservationRewardFn | None = None,
        reward_ridge: float = 1e-6,
        expansion_reward: str = "reward_fn",
        termination_fn: ObservationTerminationFn | None = None,
        env_id: str | None = None,
        env_kwargs: dict[str, Any] | None = None,
        imagination_noise: bool = True,
        anchored_imagination: bool = False,
        gmm_components: int = 5,
        seed: int | None = None,
    ) -> None:
        if int(observation_dim) != observation_dim or observation_dim < 1:
            raise ValueError(f"observation_dim must be a positive integer, got {observation_dim!r}")
        if int(action_dim) != action_dim or action_dim < 1:
            raise ValueError(f"action_dim must be a positive integer, got {action_dim!r}")
        if prior not in PRIORS:
            raise ValueError(f"prior must be one of {PRIORS}, got {prior!r}")
        if prior is not None and not prior_strength > 0:
            raise ValueError(f"prior_strength must be > 0 with a prior, got {prior_strength}")
        if not ridge >= 0 or not reward_ridge >= 0:
            raise ValueError(f"ridge and reward_ridge must be >= 0, got {ridge} and {reward_ridge}")
        if expansion_reward not in ("reward_fn", "fit"):
            raise ValueError(f"expansion_reward must be 'reward_fn' or 'fit', got {expansion_reward!r}")
        if int(gmm_components) != gmm_components or gmm_components < 1:
            raise ValueError(f"gmm_components must be a positive integer, got {gmm_components!r}")
        self.observation_dim = int(observation_dim)
        self.tangent_dim = self.observation_dim
        self.state_dim = self.observation_dim + 1
        self.action_dim = int(action_dim)
        self.action_low = self._bounds(action_low, -np.inf, "action_low")
        self.action_high = self._bounds(action_high, np.inf, "action_high")
        if np.any(self.action_low > self.action_high):
            raise ValueError(f"action_low {self.action_low} exceeds action_high {self.action_high}")
        self.prior = prior
        self.prior_strength = float(prior_strength)
        self.ridge = float(ridge)
        self.reward_ridge = float(reward_ridge)
        self.expansion_reward = expansion_reward
        self.imagination_noise = bool(imagination_noise)
        self.anchored_imagination = bool(anchored_imagination)
        self.gmm_components = int(gmm_components)
        self.reward_fn = reward_fn
        #: set by :meth:`from_env` when ``reward_fn`` is the env's built-in observation reward (rebuilt by :meth:`load`)
        self.reward_env: dict[str, Any] | None = None
        self.custom_termination = termination_fn is not None
        self.env_id = env_id
        self.env_kwargs = (
            {k: env_kwargs[k] for k in TERMINATION_KWARGS.get(env_id or "", {}) if k in env_kwargs} if env_kwargs else {}
        )
        if termination_fn is None and env_id is not None:
            rule = observation_termination_fn(env_id, self.env_kwargs)
            if rule is None:
                raise ValueError(
                    f"No observation-space termination rule is known for env_id={env_id!r}: pass "
                    "termination_fn(obs, actions, next_obs) -> (B,) bool, or leave env_id out for no terminations"
                )

            def env_termination(observations: np.ndarray, actions: np.ndarray, next_observations: np.ndarray) -> np.ndarray:
                return rule(next_observations)

            termination_fn = env_termination
        self.termination_fn: ObservationTerminationFn = termination_fn or no_terminations
        #: whether the seed came from the user (the constructor); an unseeded model may be seeded by the algorithm
        self.user_seeded = seed is not None
        self.seed(seed)
        self._reset_fit()
        #: fits done so far
        self.n_fits = 0

    def _bounds(self, value: np.ndarray | None, default: float, name: str) -> np.ndarray:
        """:return: (action_dim,) float64 bounds, ``default`` where None"""
        if value is None:
            return np.full(self.action_dim, default)
        bounds = np.asarray(value, dtype=np.float64).reshape(-1)
        if bounds.size == 1:
            bounds = np.full(self.action_dim, float(bounds[0]))
        if bounds.shape != (self.action_dim,) or np.any(np.isnan(bounds)):
            raise ValueError(f"Expected {name} of shape ({self.action_dim},) without NaN, got {np.shape(value)}")
        return bounds

    def _reset_fit(self) -> None:
        dx, du = self.observation_dim, self.action_dim
        #: T, the fitted horizon (0 before a fit)
        self.horizon = 0
        #: (T, dx, dx + du) F_t
        self.F = np.zeros((0, dx, dx + du))
        #: (T, dx) f_t
        self.f = np.zeros((0, dx))
        #: (T, dx, dx) Sigma_t, symmetric positive definite
        self.covariance = np.zeros((0, dx, dx))
        #: (T,) episodes valid at each t
        self.counts = np.zeros(0, dtype=np.int64)
        #: (T, dx + du) and (T, dx + du, dx + du): mean and precision of the fit's inputs [x_t; u_t] at each t (the
        #: posterior covariance, ridged), the Gaussian :meth:`disagreement` measures distances in
        self.input_mean = np.zeros((0, dx + du))
        self.input_precision = np.zeros((0, dx + du, dx + du))
        #: (dx,) and (dx, dx): the Gaussian of the first observations (biased covariance, eigenvalues floored)
        self.x0_mean = np.zeros(dx)
        self.x0_covariance = np.eye(dx)
        #: the pooled linear fit over all valid transitions, used at time steps without data
        self.global_F = np.zeros((dx, dx + du))
        self.global_f = np.zeros(dx)
        self.global_covariance = np.eye(dx)
        #: the quadratic reward model r(x, u) = c + g^T z + 1/2 z^T H z (``reward_quadratic`` False: none fitted)
        self.reward_quadratic = False
        self.reward_c = 0.0
        self.reward_g = np.zeros(dx + du)
        self.reward_H = np.zeros((dx + du, dx + du))
        #: RMSE of the quadratic reward fit on its data (None: no quadratic reward fitted)
        self.reward_fit_rmse: float | None = None
        self.is_fitted = False
        #: (T, dx, dx) Cholesky factors of the covariances (the imagined samples)
        self._chol: np.ndarray = np.zeros((0, dx, dx))

    @classmethod
    def from_env(cls, env: gym.Env | VecEnv, **kwargs: Any) -> "TVLGModel":
        """
        A model with the env's dimensions (flattened observations) and action bounds and, unless ``termination_fn``
        is given, the env's termination rule on observations where one is known
        (:func:`~sb3_naf.dynamics.ensemble.observation_termination_fn`); otherwise it predicts no terminations (with a
        warning). An env whose observation wrappers change the observation space gets no built-in rule.

        :param env: a Gymnasium env or an SB3 VecEnv with Box observation and action spaces
        :param kwargs: the constructor's other arguments
        """
        obs_space, action_space = env.observation_space, env.action_space
        if not isinstance(obs_space, spaces.Box) or not isinstance(action_space, spaces.Box) or len(action_space.shape) != 1:
            raise ValueError(
                f"TVLGModel needs a Box observation space and a flat Box action space, got {obs_space} and {action_space}"
            )
        if "termination_fn" not in kwargs and "env_id" not in kwargs:
            # As EnsembleModel.from_env: the spec of a gym.Env or of the first env of a (wrapped) DummyVecEnv, else
            # of the VecEnv's first env (whose observation wrappers cannot be seen from here).
            spec, wrapped = registered_spec(env)
            if spec is not None and not wrapped and observation_termination_fn(spec.id, dict(spec.kwargs)) is not None:
                kwargs["env_id"] = spec.id
                kwargs["env_kwargs"] = dict(spec.kwargs)
            else:
                warnings.warn(
                    f"No termination rule on observations is known for {getattr(spec, 'id', env)}: the TVLGModel "
                    "predicts no terminations; pass termination_fn(obs, actions, next_obs) -> (B,) bool if the task has some"
                )
        # the env's own reward on observations where the observation determines it (no quadratic fit needed)
        reward_env = None
        if "reward_fn" not in kwargs:
            spec, wrapped = registered_spec(env)
            rule = observation_reward_fn(spec.id, dict(spec.kwargs)) if spec is not None and not wrapped else None
            if rule is not None:
                kwargs["reward_fn"] = rule
                reward_env = {"env_id": spec.id, "env_kwargs": persistence._jsonable(dict(spec.kwargs))}  # type: ignore[union-attr]
        model = cls(
            int(np.prod(obs_space.shape)),
            int(action_space.shape[0]),
            action_low=action_space.low,
            action_high=action_space.high,
            **kwargs,
        )
        #: the registered env whose built-in observation reward is ``reward_fn`` (rebuilt by :meth:`load`), or None
        model.reward_env = reward_env
        return model

    def seed(self, seed: int | None = None) -> None:
        """
        Re-seed :attr:`rng` (the samples of :meth:`imagine`) and the seeding of the ``"gmm"`` prior's mixture; the
        fitted arrays stay as they are.

        :param seed: ``None``: fresh entropy
        """
        rng_seed, fit_seed = np.random.SeedSequence(seed).generate_state(2, dtype=np.uint32)
        self._seed = seed
        #: the generator of the imagined samples
        self.rng = np.random.default_rng(int(rng_seed))
        self._fit_seed = int(fit_seed)

    # -----------------------------------------------------------------------------------------------------------------
    # Fitting (the methods are in sb3_naf.dynamics.tvlg.fit)
    _check_data = fitting._check_data
    fit = fitting.fit
    _warn_rank_deficient = fitting._warn_rank_deficient
    _mixture_prior = fitting._mixture_prior
    fit_store = fitting.fit_store

    # -----------------------------------------------------------------------------------------------------------------
    # The DynamicsModel view: states [x, t]
    def states_from_observations(self, observations: np.ndarray, time_steps: np.ndarray) -> np.ndarray:
        """
        :param observations: (B, obs_dim) (or ``(B, *obs_shape)``, flattened)
        :param time_steps: (B,) each observation's step index in its episode
        :return: (B, obs_dim + 1) states [x, t]
        """
        obs = np.asarray(observations, dtype=np.float64)
        obs = obs.reshape(len(obs), -1)
        time = np.asarray(time_steps, dtype=np.float64).reshape(-1)
        if obs.shape[1] != self.observation_dim or len(time) != len(obs):
            raise ValueError(
                f"Expected observations (B, {self.observation_dim}) and time_steps (B,), got {obs.shape} and {time.shape}"
            )
        return np.concatenate([obs, time[:, None]], axis=1)

    def state_difference(self, states: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """
        :param states: (B, obs_dim + 1)
        :param reference: (B, obs_dim + 1) or (obs_dim + 1,)
        :return: (B, obs_dim), the time entries ignored
        """
        dx = self.observation_dim
        return np.asarray(states)[..., :dx] - np.asarray(reference)[..., :dx]

    def _require_fitted(self) -> None:
        if not self.is_fitted:
            raise RuntimeError("The TVLGModel has not been fitted: call fit() or fit_store() first")

    def _require_reward(self) -> None:
        if self.reward_fn is None and not self.reward_quadratic:
            raise RuntimeError(
                "The TVLGModel has no reward model (a dynamics-only fit): pass rewards to fit() / fit_store(), or "
                "reward_fn(obs, actions, next_obs) to the constructor"
            )

    def _split(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        :param states: (B, obs_dim + 1)
        :param actions: (B, action_dim)
        :return: observations (B, dx), clipped actions (B, du), time indices (B,) and their fitted steps (B,) in [0, T-1]
        """
        self._require_fitted()
        states, actions = as_batch(states, actions, self.state_dim, self.action_dim)  # states [x, t]: obs_dim + 1
        time = self._time_indices(states[:, -1])
        return states[:, :-1], np.clip(actions, self.action_low, self.action_high), time, np.minimum(time, self.horizon - 1)

    @staticmethod
    def _time_indices(values: np.ndarray) -> np.ndarray:
        time = np.rint(np.asarray(values, dtype=np.float64))
        if not np.all(np.isfinite(time)) or np.any(time < 0):
            raise ValueError(f"Time indices must be finite and >= 0, got {values}")
        return time.astype(np.int64)

    def _mean_next(self, observations: np.ndarray, actions: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """:return: (B, dx) F_t [x; u] + f_t with each row's t = ``steps``"""
        z = np.concatenate([observations, actions], axis=1)
        return np.einsum("bij,bj->bi", self.F[steps], z) + self.f[steps]

    def _rewards(self, observations: np.ndarray, actions: np.ndarray, next_observations: np.ndarray) -> np.ndarray:
        """:return: (B,) the reward model at (x, u, x') (actions already clipped)"""
        self._require_reward()
        if self.reward_fn is not None:
            return np.asarray(self.reward_fn(observations, actions, next_observations), dtype=np.float64).reshape(-1)
        z = np.concatenate([observations, actions], axis=1)
        return self.reward_c + z @ self.reward_g + 0.5 * np.einsum("bi,ij,bj->b", z, self.reward_H, z)

    def _terminations(self, observations: np.ndarray, actions: np.ndarray, next_observations: np.ndarray) -> np.ndarray:
        return np.asarray(self.termination_fn(observations, actions, next_observations), dtype=bool).reshape(-1)

    def transition(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """
        The mean next states [F_t z + f_t, t + 1] (works without a reward model).

        :param states: (B, obs_dim + 1)
        :param actions: (B, action_dim), env units
        :return: (B, obs_dim + 1)
        """
        obs, act, time, steps = self._split(states, actions)
        return np.concatenate([self._mean_next(obs, act, steps), (time + 1.0)[:, None]], axis=1)

    def step(self, states: np.ndarray, actions: np.ndarray) -> StepResult:
        """
        The mean transition (deterministic) with the reward model's rewards at (x, u, x') and the terminations.
        Rows may have different t; t >= T uses the last fitted step T - 1.

        :param states: (B, obs_dim + 1) [x, t]
        :param actions: (B, action_dim), env units (clipped to the bounds)
        :return: next states (B, obs_dim + 1) [x', t + 1], rewards (B,), terminated (B,)
        """
        obs, act, time, steps = self._split(states, actions)
        next_obs = self._mean_next(obs, act, steps)
        rewards = self._rewards(obs, act, next_obs)
        next_states = np.concatenate([next_obs, (time + 1.0)[:, None]], axis=1)
        return StepResult(next_states, rewards, self._terminations(obs, act, next_obs))

    def reward(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
        """
        The reward model at (x, u, x') in one batched call (the quadratic model ignores x').

        :param states: (B, obs_dim + 1)
        :param actions: (B, action_dim)
        :param next_states: (B, obs_dim + 1)
        :return: (B,)
        """
        obs, act, _, _ = self._split(states, actions)
        next_obs = np.atleast_2d(np.asarray(next_states, dtype=np.float64))[:, : self.observation_dim]
        return self._rewards(obs, act, next_obs)

    def disagreement(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:  # type: ignore[override]
        """
        How far each (x, u) lies from the data the linear fit at its t was made on: the Mahalanobis distance of
        z = [x; u] under the Gaussian of the fit's inputs at t (:attr:`input_mean`, :attr:`input_precision`), per
        input dimension, sqrt(d^2 / (dx + du)). About 1 for points like the fitted ones, growing where the fit
        extrapolates. It is the TVLG counterpart of an ensemble's spread for
        :class:`~sb3_naf.callbacks.ImaginationRolloutCallback`'s ``max_disagreement``: on plain NAF's Peg-v0 episodes
        the one-step error of the held-out steps with the lowest tenth of distances is 0.10 of the std, of the highest
        tenth 0.22
        (``benchmarks/results/tvlg_fit_Peg-v0.md``).

        :param states: (B, obs_dim + 1) [x, t] (t past the horizon uses the last fitted step)
        :param actions: (B, action_dim), env units (clipped to the bounds)
        :return: (B,) non-negative
        """
        obs, act, _, steps = self._split(states, actions)
        if len(self.input_mean) != self.horizon:
            raise RuntimeError("This TVLGModel was saved before it kept the Gaussians of its inputs: refit it first")
        z = np.concatenate([obs, act], axis=1) - self.input_mean[steps]
        d2 = np.einsum("bi,bij,bj->b", z, self.input_precision[steps], z)
        return np.sqrt(np.maximum(d2, 0.0) / z.shape[1])

    def linearize(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        A_t = F_t[:, :dx], B_t = F_t[:, dx:] with t from each state's time entry (clamped to T - 1).

        :param states: (T', obs_dim + 1)
        :param actions: (T', action_dim)
        :return: A (T', dx, dx), B (T', dx, du)
        """
        _, _, _, steps = self._split(states, actions)
        F = self.F[steps]
        dx = self.observation_dim
        return F[:, :, :dx].copy(), F[:, :, dx:].copy()

    def reward_expansion(self, states: np.ndarray, actions: np.ndarray) -> RewardExpansion:
        """
        Quadratic expansion of r_t(x, u) = r(x, u, F_t z + f_t) (the mean transition): exact for the quadratic reward
        model; for a ``reward_fn``, central finite differences with steps ``1e-4 max(1, |z_i|)``, batched (1 + 2 p^2
        evaluations per point, p = dx + du, in calls of at most about 65536 rows).

        :param states: (T', obs_dim + 1)
        :param actions: (T', action_dim)
        """
        obs, act, _, steps = self._split(states, actions)
        self._require_reward()
        dx = self.observation_dim
        z = np.concatenate([obs, act], axis=1)
        horizon, p = z.shape
        if self.reward_fn is None or self.expansion_reward == "fit":
            if not self.reward_quadratic:
                raise RuntimeError(
                    "TVLGModel(expansion_reward='fit') expands the quadratic reward fit: pass rewards to fit() / fit_store()"
                )
            grad = self.reward_g + z @ self.reward_H  # H symmetric
            r = self.reward_c + z @ self.reward_g + 0.5 * np.einsum("bi,ij,bj->b", z, self.reward_H, z)
            h = np.broadcast_to(self.reward_H, (horizon, p, p))
            return RewardExpansion(
                r, grad[:, :dx], grad[:, dx:], h[:, :dx, :dx].copy(), h[:, dx:, dx:].copy(), h[:, dx:, :dx].copy()
            )
        # Perturbation patterns (in units of each coordinate's step): 0, +-e_i, and +-e_i +-e_j for i < j.
        eye = np.eye(p)
        rows, cols = np.triu_indices(p, k=1)
        pairs = [sa * eye[rows] + sb * eye[cols] for sa, sb in ((1, 1), (1, -1), (-1, 1), (-1, -1))]
        patterns = np.concatenate([np.zeros((1, p)), eye, -eye, *pairs])  # (1 + 2p + 4 p (p - 1) / 2, p)
        step = 1e-4 * np.maximum(1.0, np.abs(z))  # (T', p)
        values = np.empty((horizon, len(patterns)))
        chunk = max(1, 65_536 // len(patterns))  # rows per reward_fn call: bounds the memory of the perturbed points
        for begin in range(0, horizon, chunk):
            part = slice(begin, begin + chunk)
            flat = (z[part, None, :] + patterns[None] * step[part, None, :]).reshape(-1, p)  # (rows x P, p)
            next_obs = self._mean_next(flat[:, :dx], flat[:, dx:], np.repeat(steps[part], len(patterns)))
            values[part] = self._rewards(flat[:, :dx], flat[:, dx:], next_obs).reshape(-1, len(patterns))
        r = values[:, 0]
        plus, minus = values[:, 1 : 1 + p], values[:, 1 + p : 1 + 2 * p]
        grad = (plus - minus) / (2.0 * step)
        hess = np.zeros((horizon, p, p))
        idx = np.arange(p)
        hess[:, idx, idx] = (plus - 2.0 * r[:, None] + minus) / step**2
        n_pairs = len(rows)
        pp, pm, mp, mm = (values[:, 1 + 2 * p + k * n_pairs : 1 + 2 * p + (k + 1) * n_pairs] for k in range(4))
        off = (pp - pm - mp + mm) / (4.0 * step[:, rows] * step[:, cols])
        hess[:, rows, cols] = off
        hess[:, cols, rows] = off
        return RewardExpansion(r, grad[:, :dx], grad[:, dx:], hess[:, :dx, :dx], hess[:, dx:, dx:], hess[:, dx:, :dx])

    # -----------------------------------------------------------------------------------------------------------------
    # Imagination
    @property
    def uses_reference_trajectory(self) -> bool:
        """Whether :meth:`imagine` needs the starts' recorded continuations (``anchored_imagination``)."""
        return self.anchored_imagination

    def imagine(self, starts: ImaginationStarts, policy: RolloutPolicy, length: int) -> ImaginedRollouts:
        """
        Closed-loop rollouts of ``length`` steps under ``policy`` from each start's observation at its time index
        ``starts.time_steps``. Each step samples x' ~ N(F_t z + f_t, Sigma_t) with :attr:`rng` (the mean without
        ``imagination_noise``); rewards are the reward model's at (x, u, x'). A rollout stops after its first predicted
        termination, and at the horizon: once its time reaches T its remaining steps are ``valid=False`` and
        ``terminated=False`` (a truncation; a start at t >= T has no valid step). With ``anchored_imagination``, each
        step is the real trajectory plus the linear model's deviation (see the class), and a rollout also stops (a
        truncation) where its recorded continuation ends.

        :param starts: ``m`` start points (observations and time_steps are used; with ``anchored_imagination`` also
            ``reference_observations`` and ``reference_actions``, at least ``length`` steps)
        :param policy: (obs ``(k, *obs_shape)``, rollout indices (k,)) -> actions (k, action_dim) in env units
        :param length: l, the rollout length
        :return: the rollouts, arrays of shape (m, l, ...)
        """
        self._require_fitted()
        self._require_reward()
        obs0 = np.array(starts.observations, dtype=np.float64)
        m = len(obs0)
        obs_shape = obs0.shape[1:]
        x = obs0.reshape(m, -1)
        if x.shape[1] != self.observation_dim:
            raise ValueError(f"Expected start observations with {self.observation_dim} entries, got shape {obs0.shape}")
        time = self._time_indices(np.asarray(starts.time_steps).reshape(-1))
        if len(time) != m:
            raise ValueError(f"Expected time_steps of shape ({m},), got {np.shape(starts.time_steps)}")
        out = ImaginedRollouts(
            np.zeros((m, length, *obs_shape)),
            np.zeros((m, length, self.action_dim)),
            np.zeros((m, length)),
            np.zeros((m, length, *obs_shape)),
            np.zeros((m, length), dtype=bool),
            np.zeros((m, length), dtype=bool),
        )
        alive = time < self.horizon
        dx = self.observation_dim
        reference = (
            reference_continuations(starts, length, dx, self.action_dim, "TVLGModel(anchored_imagination=True)")
            if self.anchored_imagination
            else None
        )
        for k in range(length):
            if reference is not None:  # the recorded continuation must reach x_{t+k+1}
                alive &= reference[2][:, k]
            idx = np.flatnonzero(alive)
            if len(idx) == 0:
                break
            obs_view = x[idx].reshape(len(idx), *obs_shape)
            actions = np.asarray(policy(obs_view, idx), dtype=np.float64).reshape(len(idx), -1)
            u = np.clip(actions, self.action_low, self.action_high)
            steps = time[idx]  # < T for running rollouts
            if reference is not None:
                # x_{t+k+1} = x^real_{t+k+1} + A_t d_k + B_t (u - u^real), d_k = x - x^real_{t+k} (0 at the start)
                real_obs, real_actions, _ = reference
                deviation = x[idx] - real_obs[idx, k]
                du = u - np.clip(real_actions[idx, k], self.action_low, self.action_high)
                F = self.F[steps]
                next_x = (
                    real_obs[idx, k + 1]
                    + np.einsum("bij,bj->bi", F[:, :, :dx], deviation)
                    + np.einsum("bij,bj->bi", F[:, :, dx:], du)
                )
            else:
                next_x = self._mean_next(x[idx], u, steps)
            if self.imagination_noise and reference is None:
                noise = self.rng.standard_normal(next_x.shape)
                next_x = next_x + np.einsum("bij,bj->bi", self._chol[steps], noise)
            terminated = self._terminations(x[idx], u, next_x)
            out.observations[idx, k] = obs_view
            out.actions[idx, k] = actions
            out.rewards[idx, k] = self._rewards(x[idx], u, next_x)
            out.next_observations[idx, k] = next_x.reshape(len(idx), *obs_shape)
            out.terminated[idx, k] = terminated
            out.valid[idx, k] = True
            x[idx] = next_x
            time[idx] += 1
            alive[idx] = ~terminated & (time[idx] < self.horizon)
        return out

    # -----------------------------------------------------------------------------------------------------------------
    # Persistence (the methods are in sb3_naf.dynamics.tvlg.persistence)
    _config = persistence._config
    save = persistence.save
    load = classmethod(persistence.load)

    def __repr__(self) -> str:
        return (
            f"TVLGModel(obs_dim={self.observation_dim}, action_dim={self.action_dim}, prior={self.prior!r}, "
            f"horizon={self.horizon}, fitted={self.is_fitted})"
        )
