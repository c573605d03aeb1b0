"""
The quadratic reward model of the TVLG fits: r(x, u) ~ c + g^T z + 1/2 z^T H z on z = [x; u], by ridge least squares.
"""

import numpy as np


def _quadratic_features(s: np.ndarray) -> np.ndarray:
    """:param s: (M, p) :return: (M, 1 + p + p (p + 1) / 2) = [1, s, s_i s_j for i <= j]"""
    rows, cols = np.triu_indices(s.shape[1])
    return np.concatenate([np.ones((len(s), 1)), s, s[:, rows] * s[:, cols]], axis=1)


def fit_quadratic_reward(inputs: np.ndarray, rewards: np.ndarray, ridge: float) -> tuple[float, np.ndarray, np.ndarray, float]:
    """
    Ridge least squares of r(z) ~ c + g^T z + 1/2 z^T H z on z = [x; u]. The solve runs on standardised inputs (unit
    variance per coordinate, so ``ridge`` is relative to the features' scale; the intercept is not penalised), and the
    result is expressed in the original units.

    :param inputs: (M, p) z
    :param rewards: (M,)
    :param ridge: lambda of (Phi^T Phi / M + lambda I) w = Phi^T r / M
    :return: c, g (p,), H (p, p) symmetric, the RMSE of the fit on the data
    """
    m, p = inputs.shape
    centre = inputs.mean(axis=0)
    scale = inputs.std(axis=0)
    scale = np.where(scale > 1e-12 * np.maximum(1.0, np.abs(centre)), scale, 1.0)
    s = (inputs - centre) / scale
    phi = _quadratic_features(s)
    penalty = np.full(phi.shape[1], ridge)
    penalty[0] = 0.0
    w = np.linalg.solve(phi.T @ phi / m + np.diag(penalty), phi.T @ rewards / m)
    rmse = float(np.sqrt(np.mean((phi @ w - rewards) ** 2)))
    # Standardised coefficients: c_s + g_s^T s + 1/2 s^T H_s s, H_s[i, j] = w_ij (i < j), H_s[i, i] = 2 w_ii.
    rows, cols = np.triu_indices(p)
    h_s = np.zeros((p, p))
    h_s[rows, cols] = w[1 + p :]
    h_s = h_s + h_s.T  # off-diagonal w_ij on both sides, the diagonal doubled
    c_s, g_s = w[0], w[1 : 1 + p]
    # s = D^{-1} (z - mu): H = D^{-1} H_s D^{-1}, g = D^{-1} g_s - H mu, c = c_s - (D^{-1} g_s)^T mu + 1/2 mu^T H mu.
    h = h_s / np.outer(scale, scale)
    g_unscaled = g_s / scale
    g = g_unscaled - h @ centre
    c = float(c_s - g_unscaled @ centre + 0.5 * centre @ h @ centre)
    return c, g, h, rmse
