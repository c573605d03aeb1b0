"""
Fitting a time-varying linear-Gaussian controller to recorded behaviour: the starting point p_bar of the
KL-constrained iLQG step (Levine & Abbeel 2014) when the data came from another policy (NAF's mu + noise).
"""

import numpy as np

from sb3_naf.control.ilqg import LinearGaussianController


def fit_linear_gaussian_controller(
    observations: np.ndarray,
    actions: np.ndarray,
    lengths: np.ndarray | None = None,
    prior_strength: float = 1.0,
    ridge: float = 1e-6,
    min_variance: float = 1e-4,
    action_low: np.ndarray | None = None,
    action_high: np.ndarray | None = None,
) -> LinearGaussianController:
    """
    u_t ~ N(u_bar_t + K_t (x_t - x_bar_t), S_t) fitted per time step t to recorded episodes by conditioning a joint
    Gaussian over [x_t; u_t], with a Normal-inverse-Wishart prior from all time steps pooled (``prior_strength``
    pseudo-episodes), so that fewer episodes than dimensions still give a well-posed fit (the same construction as
    :class:`~sb3_naf.dynamics.TVLGModel`'s dynamics fit). The action covariance is the residual one, floored at
    ``min_variance`` times the squared half-range of the actions (or ``min_variance`` without bounds): the
    behaviour's exploration noise, which the KL trust region then measures against.

    :param observations: (N, T + 1, dx) or (N, T, dx) episodes' observations (only the first T are used)
    :param actions: (N, T, du) in the env's units
    :param lengths: (N,) valid steps of each episode (None: all T)
    :param prior_strength: weight of the pooled prior in pseudo-episodes
    :param ridge: added to the diagonal of the state block before conditioning
    :param min_variance: floor of the action variances, relative to the squared half-range of the bounds
    :param action_low: (du,) bounds (for the floor and the controller's clipping)
    :param action_high: (du,)
    :return: the controller (x_hat = the mean states, u_hat = the mean actions, k = 0)
    """
    obs = np.asarray(observations, np.float64)
    act = np.asarray(actions, np.float64)
    n, horizon, du = act.shape
    if obs.ndim != 3 or len(obs) != n or obs.shape[1] < horizon:
        raise ValueError(f"observations must be (N, T + 1, dx) or (N, T, dx) for actions {act.shape}, got {obs.shape}")
    dx = obs.shape[2]
    lengths = np.full(n, horizon) if lengths is None else np.asarray(lengths, int)
    valid = np.arange(horizon)[None, :] < lengths[:, None]  # (N, T)
    if not valid.any():
        raise ValueError("no valid step to fit a controller to")
    points = np.concatenate([obs[:, :horizon], act], axis=2)  # (N, T, dx + du)
    pooled = points[valid]
    mu0 = pooled.mean(axis=0)
    sigma0 = np.cov(pooled.T, bias=True).reshape(dx + du, dx + du)
    if action_low is not None and action_high is not None and np.all(np.isfinite(action_low) & np.isfinite(action_high)):
        floor = min_variance * (0.5 * (np.asarray(action_high) - np.asarray(action_low))) ** 2
    else:
        floor = np.full(du, min_variance)
    x_hat = np.zeros((horizon, dx))
    u_hat = np.zeros((horizon, du))
    gains = np.zeros((horizon, du, dx))
    cov = np.zeros((horizon, du, du))
    for t in range(horizon):
        rows = points[valid[:, t], t]
        count = len(rows)
        mean = rows.mean(axis=0) if count else mu0
        empirical = (rows - mean).T @ (rows - mean) if count else np.zeros_like(sigma0)
        # NIW posterior: (N S + Phi + N m / (N + m) (mean - mu0)(mean - mu0)^T) / (N + n0), Phi = n0 sigma0, m = n0
        m = n0 = prior_strength
        diff = (mean - mu0)[:, None]
        joint = (empirical + n0 * sigma0 + (count * m / (count + m)) * (diff @ diff.T)) / (count + n0)
        joint = 0.5 * (joint + joint.T)
        sxx = joint[:dx, :dx] + ridge * np.eye(dx)
        sux = joint[dx:, :dx]
        K = np.linalg.solve(sxx, sux.T).T  # Sigma_ux Sigma_xx^-1
        residual = joint[dx:, dx:] - K @ sxx @ K.T
        residual = 0.5 * (residual + residual.T)
        # floor the variances (eigenvalues) so that the controller is a proper Gaussian
        values, vectors = np.linalg.eigh(residual)
        residual = (vectors * np.maximum(values, floor.min())) @ vectors.T
        residual += np.diag(np.maximum(floor - np.diag(residual), 0.0))
        x_hat[t], u_hat[t], gains[t], cov[t] = mean[:dx], mean[dx:], K, residual
    return LinearGaussianController(
        x_hat,
        u_hat,
        np.zeros((horizon, du)),
        gains,
        cov,
        action_low=action_low,
        action_high=action_high,
        clip=action_low is not None and action_high is not None,
    )
