"""
The Gaussian algebra of the TVLG fits: positive-definite repair, conditioning a joint Gaussian on its inputs, and the
Gaussian mixture (EM) behind the ``"gmm"`` prior.
"""

import numpy as np

#: Absolute guard of :func:`make_positive_definite`'s floor: only an all-zero matrix (and scale) ever meets it.
_FLOOR_GUARD = 1e-300


def make_positive_definite(covariance: np.ndarray, floor: float, scale: np.ndarray | float | None = None) -> np.ndarray:
    """
    Symmetrise and, where the smallest eigenvalue is below ``floor * s`` (s: the matrix's scale), add the difference
    to the diagonal. The floor is relative, so the result scales with the matrix: ``make_positive_definite(c * A,
    floor) == c * make_positive_definite(A, floor)`` for c > 0. (An absolute floor of 1e-6 swamped a covariance of
    scale 1e-8 and left one of scale 1e8 with a condition number of 1e14.) A matrix whose eigenvalues are all
    at least ``floor * s`` comes back symmetrised and otherwise unchanged.

    :param covariance: (..., d, d)
    :param floor: the smallest eigenvalue kept, relative to the scale, > 0
    :param scale: s, scalar or (...,): the scale the floor is relative to, e.g. the variance of the quantity whose
        residual covariance this is (:func:`condition_gaussian`); default the largest absolute eigenvalue of the
        matrix. A tiny absolute guard (1e-300) keeps an all-zero matrix of scale 0 positive definite.
    :return: (..., d, d) symmetric with eigenvalues >= floor * s + 1e-300 (up to rounding)
    """
    sym = 0.5 * (covariance + np.swapaxes(covariance, -1, -2))
    eigenvalues = np.linalg.eigvalsh(sym)
    reference = np.max(np.abs(eigenvalues), axis=-1) if scale is None else np.asarray(scale, np.float64)
    shift = np.maximum(floor * reference + _FLOOR_GUARD - eigenvalues[..., 0], 0.0)
    return sym + shift[..., None, None] * np.eye(sym.shape[-1])


def condition_gaussian(
    mean: np.ndarray, covariance: np.ndarray, n_inputs: int, ridge: float, floor: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Condition a joint Gaussian over y = [z; x'] on its first ``n_inputs`` coordinates z: x' | z ~ N(F z + f, Sigma),
    F = Sigma_{x'z} (Sigma_zz + Lambda)^{-1}, f = mu_{x'} - F mu_z, Sigma = Sigma_{x'x'} - F (Sigma_zz + Lambda) F^T
    (Levine & Abbeel 2014; the ridge keeps a rank-deficient Sigma_zz invertible).

    The ridge is relative to each input's variance: Lambda = ridge diag(max(Sigma_zz,ii, 1e-6 mean_j Sigma_zz,jj)),
    which is scale-free, where an absolute ridge (cbfinn/gps adds 1e-6 I) biases F wherever the inputs vary little
    (tests/test_learned_models.py). Inputs that never vary (a fixed target in the observation) get the 1e-6
    mean-variance floor, which keeps the solve well posed and their columns of F at zero.

    :param mean: (..., d)
    :param covariance: (..., d, d)
    :param n_inputs: p, the size of z
    :param ridge: relative ridge on the diagonal of Sigma_zz (see above)
    :param floor: smallest eigenvalue of the conditional covariance scaled by the marginal variances of x'
        (D^-1/2 Sigma D^-1/2, D = diag Sigma_{x'x'}; see :func:`make_positive_definite`): scale-free per output, an
        output that never varies gets (almost) no noise, and meaningful where the residual is (numerically) zero,
        e.g. an exact fit through p + 1 points
    :return: F (..., d - p, p), f (..., d - p), Sigma (..., d - p, d - p)
    """
    p = n_inputs
    cov_zz = covariance[..., :p, :p]
    scale = np.diagonal(cov_zz, axis1=-2, axis2=-1)  # (..., p)
    scale = np.maximum(scale, 1e-6 * np.mean(scale, axis=-1, keepdims=True) + 1e-300)
    cov_zz = cov_zz + ridge * scale[..., :, None] * np.eye(p)
    cov_zx = covariance[..., :p, p:]
    try:
        # F^T = Sigma_zz^{-1} Sigma_zx: a solve, not an inverse.
        F = np.swapaxes(np.linalg.solve(cov_zz, cov_zx), -1, -2)
    except np.linalg.LinAlgError as error:
        raise ValueError(
            f"The [x; u] covariance is singular with ridge={ridge}: pass a larger ridge or use a prior"
        ) from error
    f = mean[..., p:] - np.einsum("...ij,...j->...i", F, mean[..., :p])
    marginal = covariance[..., p:, p:]
    sigma = marginal - F @ cov_zz @ np.swapaxes(F, -1, -2)
    # The floor relative to Sigma_{x'x'}, not to the residual itself: a residual that is zero up to rounding (an exact
    # fit) has a scale of rounding noise, which would make the model almost certain of its prediction. And relative to
    # each output's own variance (the floor applied to the correlation-scaled residual): one floor relative to the
    # largest variance gave an output that never varies (Reacher3FixedTarget-v0's target) a noise std of 0.0023 per
    # imagined step, where the real data hold none: sampled one-step predictions were 7e4 std units off, 0.10 after
    # (benchmarks/tvlg_fit.py; its results/tvlg_fit_Reacher3FixedTarget-v0.md now).
    variance = np.diagonal(marginal, axis1=-2, axis2=-1)
    variance = np.maximum(variance, 1e-12 * np.max(variance, axis=-1, keepdims=True) + 1e-300)
    std = np.sqrt(variance)
    outer = std[..., :, None] * std[..., None, :]
    return F, f, outer * make_positive_definite(sigma / outer, floor, 1.0)


def _moments(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:param points: (M, d), M >= 1 :return: the mean (d,) and the biased (1/M) covariance (d, d)"""
    mean = points.mean(axis=0)
    centred = points - mean
    return mean, centred.T @ centred / len(points)


def _logsumexp(values: np.ndarray, axis: int) -> np.ndarray:
    peak = np.max(values, axis=axis, keepdims=True)
    return np.squeeze(peak, axis=axis) + np.log(np.sum(np.exp(values - peak), axis=axis))


def _log_gaussian(points: np.ndarray, means: np.ndarray, covariances: np.ndarray) -> np.ndarray:
    """
    :param points: (M, d)
    :param means: (K, d)
    :param covariances: (K, d, d) positive definite
    :return: (M, K) log N(point | mean_k, covariance_k)
    """
    chol = np.linalg.cholesky(covariances)  # (K, d, d)
    inv_chol_t = np.swapaxes(np.linalg.inv(chol), 1, 2)  # L^{-T}: L is small and triangular
    # One 2-D product per component (BLAS; K is a handful): rows (x - mu)^T L^{-T}, the whitened deviations.
    mahalanobis = np.stack([np.sum(((points - mu) @ w) ** 2, axis=1) for mu, w in zip(means, inv_chol_t, strict=True)])
    log_det = 2.0 * np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)), axis=1)  # (K,)
    d = points.shape[1]
    return (-0.5 * (mahalanobis + d * np.log(2.0 * np.pi) + log_det[:, None])).T


def _kmeans_labels(s: np.ndarray, k: int, rng: np.random.Generator, iterations: int = 10) -> np.ndarray:
    """
    k-means++ seeding (each next centre drawn with probability proportional to its squared distance to the chosen
    ones) and a few Lloyd iterations.

    :param s: (M, d) standardised points
    :param k: the most clusters
    :param rng: the generator of the seeding
    :return: (M,) cluster labels in 0..k'-1
    """
    n = len(s)
    norms = np.sum(s**2, axis=1)

    def squared_distances(centres: np.ndarray) -> np.ndarray:  # (M, k) without an (M, k, d) temporary
        return np.maximum(norms[:, None] - 2.0 * s @ centres.T + np.sum(centres**2, axis=1)[None], 0.0)

    centres = s[[rng.integers(n)]]
    for _ in range(1, k):
        dist2 = np.min(squared_distances(centres), axis=1)
        if dist2.sum() <= 0.0:
            break
        centres = np.concatenate([centres, s[[rng.choice(n, p=dist2 / dist2.sum())]]])
    labels = np.zeros(n, dtype=np.int64)
    for _ in range(iterations):
        labels = np.argmin(squared_distances(centres), axis=1)
        used = np.unique(labels)
        centres = np.stack([s[labels == j].mean(axis=0) for j in used])
    return np.unique(labels, return_inverse=True)[1].reshape(n)


def fit_gaussian_mixture(
    points: np.ndarray,
    n_components: int,
    rng: np.random.Generator,
    n_init: int = 3,
    max_iterations: int = 100,
    tolerance: float = 1e-6,
    regularisation: float = 1e-6,
    min_points: float | None = None,
    max_points: int = 5000,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    A Gaussian mixture by EM (deterministic given ``rng``), the prior of the TVLG fits with ``prior="gmm"`` (as the
    GMM prior of Levine & Abbeel 2014). EM runs on standardised coordinates from ``n_init`` k-means initialisations
    and keeps the one of highest likelihood; each component's covariance gets ``regularisation`` (in standardised
    units) on its diagonal, and a component whose weight falls below ``min_points`` points is dropped (its covariance
    would be rank-deficient and make a degenerate prior), its points going to the others at the next E step.

    :param points: (M, d)
    :param n_components: K, the most components (fewer when components empty out)
    :param rng: the generator of the initialisations
    :param n_init: k-means initialisations tried
    :param max_iterations: EM iterations at most
    :param tolerance: stop when the mean log-likelihood improves by less
    :param regularisation: added to each component covariance's diagonal, in standardised units
    :param min_points: the least weight (in points) a component keeps; default d + 1
    :param max_points: EM runs on a random subset of this many points when there are more (the responsibilities
        returned are those of all points), which bounds its cost
    :return: weights (K',), means (K', d), covariances (K', d, d) in the points' units, responsibilities (M, K')
    """
    d = points.shape[1]
    min_points = d + 1.0 if min_points is None else float(min_points)
    centre = points.mean(axis=0)
    spread = points.std(axis=0)
    varies = spread > 1e-12 * np.maximum(1.0, np.abs(centre))
    scale = np.where(varies, spread, 1.0)
    s_all = (points - centre) / scale
    s = s_all if len(s_all) <= max_points else s_all[np.sort(rng.choice(len(s_all), max_points, replace=False))]
    best: tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
    for _ in range(n_init):
        labels = _kmeans_labels(s, n_components, rng)
        resp = np.eye(labels.max() + 1)[labels]
        previous = -np.inf
        for _ in range(max_iterations):
            # M step over the components that keep enough weight (the largest one at least).
            nk = resp.sum(axis=0)
            keep = (nk >= min_points) | (nk == nk.max())
            resp, nk = resp[:, keep], nk[keep]
            weights = nk / nk.sum()
            means = resp.T @ s / nk[:, None]
            covs = np.stack([((s - mu) * r[:, None]).T @ (s - mu) for mu, r in zip(means, resp.T, strict=True)])
            covs = covs / nk[:, None, None] + regularisation * np.eye(d)
            # E step
            log_joint = _log_gaussian(s, means, covs) + np.log(weights)
            log_likelihood = _logsumexp(log_joint, axis=1)
            resp = np.exp(log_joint - log_likelihood[:, None])
            mean_ll = float(log_likelihood.mean())
            if mean_ll - previous < tolerance:
                break
            previous = mean_ll
        if best is None or mean_ll > best[0]:
            best = (mean_ll, weights, means, covs, resp)
    assert best is not None
    _, weights, means, covs, resp = best
    if len(s) < len(s_all):
        log_joint = _log_gaussian(s_all, means, covs) + np.log(weights)
        resp = np.exp(log_joint - _logsumexp(log_joint, axis=1)[:, None])
    # A coordinate that never varies keeps no variance: the regularisation there (1e-6 in absolute units, its scale
    # being 1) gave a fixed target in the observation imagined noise (sampled one-step predictions of the GMM-prior fit
    # 7e4 std units off on Reacher3FixedTarget-v0, 0.11 after: benchmarks/tvlg_fit.py).
    back = np.where(varies, scale, 0.0)
    return weights, centre + means * scale, covs * np.outer(back, back), resp
