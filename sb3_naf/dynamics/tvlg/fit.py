"""
The fit of :class:`~sb3_naf.dynamics.TVLGModel`: (F_t, f_t, Sigma_t) on N time-aligned episodes with the
Normal-inverse-Wishart prior, the Gaussian of the first observations and the quadratic reward, into the model's
fitted arrays. The functions here are the model's methods (``TVLGModel.fit = fit``, ...) or steps of :func:`fit`:
``self`` is the model.
"""

import warnings
from typing import TYPE_CHECKING

import numpy as np

from sb3_naf.common.trajectories import TrajectoryStore
from sb3_naf.dynamics.tvlg.gaussian import _moments, condition_gaussian, fit_gaussian_mixture, make_positive_definite
from sb3_naf.dynamics.tvlg.reward_fit import fit_quadratic_reward

if TYPE_CHECKING:
    from sb3_naf.dynamics.tvlg.model import TVLGModel


def _check_data(
    self,
    observations: np.ndarray,
    actions: np.ndarray,
    rewards: np.ndarray | None,
    lengths: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """:return: observations, actions (clipped), rewards as float64 and the (N, T) mask of valid transitions"""
    dx, du = self.observation_dim, self.action_dim
    obs = np.asarray(observations, dtype=np.float64)
    act = np.asarray(actions, dtype=np.float64)
    if act.ndim != 3 or act.shape[2] != du or act.shape[0] < 1 or act.shape[1] < 1:
        raise ValueError(f"Expected actions of shape (N, T, {du}) with N, T >= 1, got {act.shape}")
    n, horizon = act.shape[:2]
    if obs.shape != (n, horizon + 1, dx):
        raise ValueError(f"Expected observations of shape (N, T + 1, dx) = ({n}, {horizon + 1}, {dx}), got {obs.shape}")
    rew = None
    if rewards is not None:
        rew = np.asarray(rewards, dtype=np.float64)
        if rew.shape != (n, horizon):
            raise ValueError(f"Expected rewards of shape (N, T) = ({n}, {horizon}), got {rew.shape}")
    steps = np.arange(horizon)
    if lengths is None:
        valid = np.ones((n, horizon), dtype=bool)
        hint = ": pass lengths for episodes of unequal length (NaN past each length)"
    else:
        raw = np.asarray(lengths)
        if raw.shape != (n,) or not np.all(np.isfinite(raw)) or np.any(raw != np.round(raw)):
            raise ValueError(f"Expected integer lengths of shape (N,) = ({n},), got {raw.shape} {raw.dtype}")
        length = raw.astype(np.int64)
        if np.any(length < 0) or np.any(length > horizon):
            raise ValueError(f"lengths must lie in [0, T] = [0, {horizon}], got {length.min()}..{length.max()}")
        valid = steps[None] < length[:, None]
        hint = " within the lengths"
    if not valid.any():
        raise ValueError("The episodes hold no transition (all lengths are 0)")
    # x_0..x_L of each episode must be finite, and u_t, r_t for t < L.
    obs_valid = np.concatenate([np.ones((n, 1), dtype=bool), valid], axis=1)
    if not np.all(np.isfinite(obs[obs_valid])) or not np.all(np.isfinite(act[valid])):
        raise ValueError(f"The observations or actions contain NaN or inf{hint}")
    if rew is not None and not np.all(np.isfinite(rew[valid])):
        raise ValueError(f"The rewards contain NaN or inf{hint}")
    act = np.clip(act, self.action_low, self.action_high)
    return obs, act, rew, valid


def fit(
    self,
    observations: np.ndarray,
    actions: np.ndarray,
    rewards: np.ndarray | None = None,
    lengths: np.ndarray | None = None,
) -> "TVLGModel":
    """
    Fit (F_t, f_t, Sigma_t) for t = 0..T-1 on N time-aligned episodes (replacing any earlier fit), the Gaussian of
    the first observations and, with ``rewards`` and no ``reward_fn`` (or ``expansion_reward="fit"``), the quadratic
    reward model.

    :param observations: (N, T + 1, dx) x_0..x_T of each episode (NaN allowed past an episode's length)
    :param actions: (N, T, du) in env units
    :param rewards: (N, T), optional
    :param lengths: (N,) int in [0, T], the valid transitions of each episode (episodes truncated or terminated
        early); entries past a length are ignored. None: every episode has T transitions (and no NaN)
    :return: self
    """
    obs, act, rew, valid = self._check_data(observations, actions, rewards, lengths)
    p = self.observation_dim + self.action_dim
    floor = max(self.ridge, 1e-10)

    # y = [x_t; u_t; x_{t+1}] per episode and time step, zeroed where invalid (so NaN padding never propagates).
    y = np.concatenate([obs[:, :-1], act, obs[:, 1:]], axis=2)
    y = np.where(valid[..., None], y, 0.0)
    counts = valid.sum(axis=0)
    if self.prior is None:
        self._warn_rank_deficient(counts)
    episodes, times = np.nonzero(valid)
    points = y[episodes, times]  # (M, dy) the pooled valid transitions

    # The pooled Gaussian: the global prior and the linear fit of the time steps without data.
    mu_global, sigma_global = _moments(points)
    global_fit = condition_gaussian(mu_global, sigma_global, p, self.ridge, floor)
    mu_hat, sigma = _posterior_moments(self, y, valid, counts, points, times, mu_global, sigma_global)
    F, f, cov = condition_gaussian(mu_hat, sigma, p, self.ridge, floor)
    empty = counts == 0
    F[empty], f[empty], cov[empty] = global_fit

    self._reset_fit()
    _set_dynamics(self, (F, f, cov), global_fit, counts)
    _set_input_gaussians(self, mu_hat, sigma, empty, mu_global, sigma_global)
    _fit_start(self, obs[:, 0], sigma_global, floor)
    if rew is not None and (self.reward_fn is None or self.expansion_reward == "fit"):
        c, g, h, rmse = fit_quadratic_reward(points[:, :p], rew[episodes, times], self.reward_ridge)
        self.reward_quadratic = True
        self.reward_c, self.reward_g, self.reward_H, self.reward_fit_rmse = c, g, np.ascontiguousarray(h), rmse
    self._chol = np.linalg.cholesky(self.covariance)
    self.is_fitted = True
    self.n_fits += 1
    return self


def _posterior_moments(
    self: "TVLGModel",
    y: np.ndarray,
    valid: np.ndarray,
    counts: np.ndarray,
    points: np.ndarray,
    times: np.ndarray,
    mu_global: np.ndarray,
    sigma_global: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """
    The Gaussian of y at each t: the empirical mean, and the NIW posterior covariance under the model's prior (the
    biased empirical covariance without one).

    :param y: (N, T, dy) [x_t; u_t; x_{t+1}], zero where invalid
    :param valid: (N, T) the valid transitions
    :param counts: (T,) episodes valid at each t
    :param points: (M, dy) the pooled valid transitions
    :param times: (M,) their time indices
    :param mu_global: (dy,) mean of the pooled transitions
    :param sigma_global: (dy, dy) their biased covariance
    :return: mu_hat (T, dy), Sigma (T, dy, dy)
    """
    # Empirical moments at each t over the episodes valid at t (biased, 1/N_t).
    n_t = np.maximum(counts, 1).astype(np.float64)
    mu_hat = y.sum(axis=0) / n_t[:, None]  # (T, dy)
    centred = np.where(valid[..., None], y - mu_hat[None], 0.0)
    per_t = np.ascontiguousarray(centred.transpose(1, 0, 2))  # (T, N, dy)
    s_hat = np.swapaxes(per_t, 1, 2) @ per_t / n_t[:, None, None]  # (T, dy, dy)
    if self.prior is None:
        return mu_hat, s_hat
    n0 = m = self.prior_strength
    if self.prior == "global":
        mu0 = np.broadcast_to(mu_global, mu_hat.shape)
        phi = n0 * np.broadcast_to(sigma_global, s_hat.shape)
    else:
        mu0, sigma0 = self._mixture_prior(points, times, counts)
        phi = n0 * sigma0
    # NIW posterior (Levine & Abbeel 2014): the prior's n0 pseudo-samples of covariance Phi / n0, and
    # the spread between the empirical mean and the prior mean, weighted N m / (N + m).
    nn = n_t[:, None, None]
    d = mu_hat - mu0
    return mu_hat, (nn * s_hat + phi + (nn * m / (nn + m)) * d[:, :, None] * d[:, None, :]) / (nn + n0)


def _set_dynamics(
    self: "TVLGModel",
    dynamics: tuple[np.ndarray, np.ndarray, np.ndarray],
    global_fit: tuple[np.ndarray, np.ndarray, np.ndarray],
    counts: np.ndarray,
) -> None:
    """
    Store the fitted (F_t, f_t, Sigma_t) and the pooled fit in the model.

    :param dynamics: F (T, dx, dx + du), f (T, dx), Sigma (T, dx, dx)
    :param global_fit: F (dx, dx + du), f (dx,), Sigma (dx, dx) of the pooled transitions
    :param counts: (T,) episodes valid at each t
    """
    F, f, cov = dynamics
    global_F, global_f, global_cov = global_fit
    self.horizon = len(counts)
    # C-contiguous, as load() gives them back: the batched products then sum in the same order (exact copies).
    self.F, self.f, self.covariance = np.ascontiguousarray(F), np.ascontiguousarray(f), np.ascontiguousarray(cov)
    self.counts = counts.astype(np.int64)
    self.global_F, self.global_f = np.ascontiguousarray(global_F), np.ascontiguousarray(global_f)
    self.global_covariance = np.ascontiguousarray(global_cov)


def _set_input_gaussians(
    self: "TVLGModel",
    mu_hat: np.ndarray,
    sigma: np.ndarray,
    empty: np.ndarray,
    mu_global: np.ndarray,
    sigma_global: np.ndarray,
) -> None:
    """
    Store the Gaussian of the fit's inputs z = [x_t; u_t] at each t (its mean and precision, the same posterior
    covariance and relative ridge the conditioning used; the pooled one where no episode is valid at t): what
    :meth:`~sb3_naf.dynamics.TVLGModel.disagreement` measures distances in.

    :param mu_hat: (T, dy) the means of y = [x_t; u_t; x_{t+1}]
    :param sigma: (T, dy, dy) their covariances (posterior under the prior)
    :param empty: (T,) the time steps without data
    :param mu_global: (dy,) the pooled mean
    :param sigma_global: (dy, dy) the pooled covariance
    """
    p = self.observation_dim + self.action_dim
    mean = mu_hat[:, :p].copy()
    cov = sigma[:, :p, :p].copy()
    mean[empty], cov[empty] = mu_global[:p], sigma_global[:p, :p]
    scale = np.diagonal(cov, axis1=-2, axis2=-1)
    scale = np.maximum(scale, 1e-6 * np.mean(scale, axis=-1, keepdims=True) + 1e-300)  # as condition_gaussian's ridge
    cov = make_positive_definite(cov + max(self.ridge, 1e-6) * scale[..., :, None] * np.eye(p), 1e-6)
    self.input_mean = np.ascontiguousarray(mean)
    self.input_precision = np.ascontiguousarray(np.linalg.inv(cov))


def _fit_start(self: "TVLGModel", first_observations: np.ndarray, sigma_global: np.ndarray, floor: float) -> None:
    """
    x_0 ~ N(mean, covariance), its eigenvalues floored relative to the spread of all observations: a fixed start
    (or one episode) gets floor x that scale.

    :param first_observations: (N, dx) x_0 of each episode
    :param sigma_global: (dy, dy) covariance of the pooled transitions (its [x; x] block gives the scale)
    :param floor: the relative eigenvalue floor
    """
    dx = self.observation_dim
    x0_mean, x0_cov = _moments(first_observations)
    obs_scale = np.max(np.abs(np.linalg.eigvalsh(sigma_global[:dx, :dx])))
    self.x0_mean = x0_mean
    self.x0_covariance = make_positive_definite(x0_cov, floor, obs_scale)


def _warn_rank_deficient(self, counts: np.ndarray) -> None:
    """
    ``prior=None``: warn about the time steps with too few episodes for a meaningful fit. With N_t <= dx + du
    episodes the [x; u] covariance is singular (F_t is the ridge's, shrunk to 0 off the data's span); with
    N_t = dx + du + 1 the fit interpolates the points exactly and Sigma_t has no residual left (it is the floor).
    Time steps without any episode use the pooled fit and are not reported.

    :param counts: (T,) episodes valid at each t
    """
    needed = self.observation_dim + self.action_dim + 2
    few = np.flatnonzero((counts > 0) & (counts < needed))
    if len(few) == 0:
        return
    # runs of consecutive time steps with the same count: "t=0..19: 2 episodes"
    runs: list[str] = []
    start = few[0]
    for i, t in enumerate(few):
        last = i + 1 == len(few) or few[i + 1] != t + 1 or counts[few[i + 1]] != counts[t]
        if last:
            span = f"t={start}" if start == t else f"t={start}..{t}"
            runs.append(f"{span}: {counts[t]}")
            if i + 1 < len(few):
                start = few[i + 1]
    shown = ", ".join(runs[:8]) + (f", ... ({len(runs) - 8} more)" if len(runs) > 8 else "")
    warnings.warn(
        f"TVLGModel(prior=None) fitted {len(few)} of {len(counts)} time steps on at most dx + du + 1 = {needed - 1} "
        f"episodes (episodes per step: {shown}): there F_t is not determined by the data (N_t <= dx + du) or "
        "Sigma_t is only the floor (N_t = dx + du + 1). Use a prior (prior='global' or 'gmm') or fit on at least "
        f"{needed} episodes",
        UserWarning,
        stacklevel=3,
    )


def _mixture_prior(self, points: np.ndarray, times: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    The ``"gmm"`` prior at each t: the mixture weighted by the mean responsibility of the points at t.

    :param points: (M, dy) pooled transitions
    :param times: (M,) their time indices
    :param counts: (T,) points per time index
    :return: mu0 (T, dy), Sigma0 (T, dy, dy) (including the spread of the component means)
    """
    dy = points.shape[1]
    components = max(1, min(self.gmm_components, len(points) // (2 * dy)))
    rng = np.random.default_rng(self._fit_seed)
    weights, means, covs, resp = fit_gaussian_mixture(points, components, rng)
    horizon = len(counts)
    mixture = np.zeros((horizon, len(weights)))
    np.add.at(mixture, times, resp)
    mixture = np.where(counts[:, None] > 0, mixture / np.maximum(counts, 1)[:, None], weights[None])
    mu0 = mixture @ means  # (T, dy)
    spread = means[None] - mu0[:, None]  # (T, K, dy)
    sigma0 = np.einsum("tk,kij->tij", mixture, covs) + np.einsum("tk,tki,tkj->tij", mixture, spread, spread)
    return mu0, sigma0


def fit_store(self, store: TrajectoryStore, recent: int | None = None) -> "TVLGModel":
    """
    :meth:`fit` on the episodes of a :class:`~sb3_naf.common.trajectories.TrajectoryStore` (with their rewards and
    lengths), T = the store's horizon.

    :param store: the store, with the model's dimensions
    :param recent: only the ``recent`` newest episodes; None: all held
    :return: self
    """
    if store.observation_dim != self.observation_dim or store.action_dim != self.action_dim:
        raise ValueError(
            f"The store's dimensions (obs {store.observation_dim}, action {store.action_dim}) do not match the "
            f"model's (obs {self.observation_dim}, action {self.action_dim})"
        )
    if len(store) == 0:
        raise ValueError("The trajectory store holds no episode")
    observations, actions, rewards, lengths = store.arrays() if recent is None else store.recent(recent)
    return self.fit(observations, actions, rewards, lengths)
