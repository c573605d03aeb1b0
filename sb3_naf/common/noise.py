"""
NAF-P exploration (Gu et al. 2016, appendix 1.2, Eq. 3): Ornstein-Uhlenbeck noise whose innovations are drawn
from ``N(0, c P(x)^-1)``, the Gaussian that ``exp(Q(x, .))`` defines around ``mu(x)``.
"""

import warnings

import numpy as np
from stable_baselines3.common.noise import ActionNoise


class PrecisionOUNoise(ActionNoise):
    """
    Ornstein-Uhlenbeck noise with innovations ``N(0, c P^-1)`` from NAF's precision ``P(x) = L(x) L(x)^T``.

    The process (SB3's OU discretisation): ``x_{t+1} = x_t - theta x_t dt + sqrt(dt) e_t`` with

    - before ``precision_start`` noise calls, or while no precision is set: ``e_t ~ N(0, sigma^2 I)``
      (plain OU noise, the same statistics as SB3's ``OrnsteinUhlenbeckActionNoise(0, sigma, theta, dt)``);
    - afterwards: ``e_t = sqrt(c_t) L^-T z_t``, ``z_t ~ N(0, I)``, so ``Cov(e_t) = c_t P^-1``: narrow along directions
      where the advantage is steep, wide where it is flat, correlated as the advantage is.

    **Adaptive scale** (the paper's "heuristic adaptive-scaling trick", made explicit): the scale of ``P`` follows
    the reward scale and drifts during learning, so ``c`` normalises it away:
    ``c_t = sigma^2 / v_t`` where ``v_t`` is an exponential moving average (weight ``scale_smoothing``, the first
    precision sets it directly) of the mean variance ``tr(P^-1) / n`` of the precisions received. The innovation
    variance averaged over recent states is then ``sigma^2``, plain OU's, whatever the scale of ``P``; and states
    with a steeper advantage still get less noise than states with a flatter one (a state-by-state
    normalisation would erase that difference).

    ``L^-1`` comes from forward substitution (triangular solves with ``L``); ``tr(P^-1) = ||L^-1||_F^2`` and
    ``e_t = sqrt(c) (L^-1)^T z_t`` follow from it: ``P`` is never formed or inverted.

    **Guards**: :meth:`set_precision` raises on a wrong shape. A precision with non-finite entries, a non-positive
    diagonal of ``L`` or a condition number of ``P`` above ``max_condition`` is not used: that step falls back to
    the isotropic innovation, and ``n_fallbacks`` counts it (NAF logs it as ``exploration/fallbacks``).

    ``__call__()`` takes no argument, so SB3's ``VectorizedActionNoise`` and rl-zoo work unchanged; NAF hands each
    env's noise its own ``L`` before each exploratory action.

    :param action_dim: dimension ``n`` of the action space
    :param sigma: exploration size, the target standard deviation of the innovations in the scaled ``[-1, 1]``
        action space (as ``sigma`` of SB3's OU noise)
    :param theta: rate of mean reversion
    :param dt: time step of the OU discretisation
    :param initial_noise: initial OU state (zeros by default), shape ``n``
    :param precision_start: number of noise draws (env steps of this env) of plain OU noise before the precision
        is used (the paper switched it on after 200 episodes)
    :param scale_smoothing: weight in ``(0, 1]`` of the newest precision in the moving average ``v`` that sets ``c``
    :param max_condition: largest accepted condition number of ``P``
    :param seed: seed of this noise's random generator; NAF keeps its stream (for the first env; env i > 0 of a
        ``VectorizedActionNoise`` gets the stream (seed, i)). None: NAF seeds it from the model's seed
    :param dtype: dtype of the returned noise
    """

    def __init__(
        self,
        action_dim: int,
        sigma: float = 0.3,
        theta: float = 0.15,
        dt: float = 1e-2,
        initial_noise: np.ndarray | None = None,
        precision_start: int = 0,
        scale_smoothing: float = 0.01,
        max_condition: float = 1e8,
        seed: int | None = None,
        dtype: type = np.float32,
    ) -> None:
        super().__init__()
        if action_dim < 1:
            raise ValueError(f"action_dim must be >= 1, got {action_dim}")
        if sigma <= 0 or theta < 0 or dt <= 0:
            raise ValueError(f"need sigma > 0, theta >= 0, dt > 0; got sigma={sigma}, theta={theta}, dt={dt}")
        if not 0 < scale_smoothing <= 1:
            raise ValueError(f"scale_smoothing must be in (0, 1], got {scale_smoothing}")
        if precision_start < 0:
            raise ValueError(f"precision_start must be >= 0, got {precision_start}")
        self.action_dim = int(action_dim)
        self.sigma = float(sigma)
        self.theta = float(theta)
        self.dt = float(dt)
        self.precision_start = int(precision_start)
        self.scale_smoothing = float(scale_smoothing)
        self.max_condition = float(max_condition)
        self.dtype = dtype
        self.initial_noise = (
            np.zeros(self.action_dim) if initial_noise is None else np.asarray(initial_noise, dtype=np.float64).copy()
        )
        if self.initial_noise.shape != (self.action_dim,):
            raise ValueError(f"initial_noise must have shape ({self.action_dim},), got {self.initial_noise.shape}")
        self.rng = np.random.default_rng(seed)
        #: the seed the user gave (None: NAF seeds this noise from the model's seed); kept across NAF's re-seeding
        self.user_seed = seed
        self.scale: float | None = None  # c, set by the first accepted precision
        self._mean_variance: float | None = None  # v, moving average of tr(P^-1) / n
        self.n_calls = 0
        self.n_fallbacks = 0
        self.last_innovation_std = self.sigma
        self.precision_used = False  # whether the last draw used the precision
        self._chol: np.ndarray | None = None
        self.noise_prev = self.initial_noise.copy()

    def seed(self, seed: int | None) -> None:
        """Re-seed the random generator.

        :param seed: the seed
        """
        self.rng = np.random.default_rng(seed)

    @property
    def precision_active(self) -> bool:
        """Whether the warm-up is over (the precision is used once one is set)."""
        return self.n_calls >= self.precision_start

    def set_precision(self, precision: np.ndarray | None = None, cholesky: np.ndarray | None = None) -> None:
        """
        Set the precision of the current observation, for the next draw.

        :param precision: ``P``, shape ``n x n`` (symmetric positive definite); factorised here
        :param cholesky: or directly its lower-triangular factor ``L`` (``P = L L^T``), shape ``n x n``
        """
        if (precision is None) == (cholesky is None):
            raise ValueError("pass exactly one of `precision` (P) or `cholesky` (L, P = L L^T)")
        matrix: np.ndarray = np.asarray(precision if precision is not None else cholesky, dtype=np.float64)
        if matrix.shape != (self.action_dim, self.action_dim):
            raise ValueError(
                f"PrecisionOUNoise has action_dim={self.action_dim} but got a {matrix.shape} matrix: "
                "the noise dimension does not match the action space"
            )
        if precision is not None:
            try:
                matrix = np.linalg.cholesky(0.5 * (matrix + matrix.T)) if np.all(np.isfinite(matrix)) else matrix
            except np.linalg.LinAlgError:
                matrix = np.full_like(matrix, np.nan)  # not positive definite: rejected by `_usable` below
        self._chol = np.tril(matrix)

    def _usable(self, chol: np.ndarray) -> bool:
        diag = np.diag(chol)
        if not (np.all(np.isfinite(chol)) and np.all(diag > 0)):
            return False
        # cond(P) <= cond(L)^2 and cond(L) >= max|L_ii| / min|L_ii|: a cheap necessary check first, then the exact one
        if (diag.max() / diag.min()) ** 2 > self.max_condition:
            return False
        singular_values = np.linalg.svd(chol, compute_uv=False)
        return bool((singular_values[0] / singular_values[-1]) ** 2 <= self.max_condition)

    def _innovation(self) -> np.ndarray:
        z = self.rng.standard_normal(self.action_dim)
        chol = self._chol
        self.precision_used = False
        if self.precision_active and chol is not None:
            if self._usable(chol):
                identity = np.eye(self.action_dim)
                inv_chol = _solve_lower(chol, identity)  # L^-1, for tr(P^-1) = ||L^-1||_F^2
                mean_variance = float(np.sum(inv_chol**2)) / self.action_dim  # tr(P^-1) / n
                if self._mean_variance is None:
                    self._mean_variance = mean_variance
                else:
                    self._mean_variance += self.scale_smoothing * (mean_variance - self._mean_variance)
                self.scale = self.sigma**2 / self._mean_variance
                # e = sqrt(c) L^-T z  =>  Cov(e) = c L^-T L^-1 = c (L L^T)^-1 = c P^-1
                innovation = np.sqrt(self.scale) * (inv_chol.T @ z)
                if np.all(np.isfinite(innovation)):
                    self.precision_used = True
                    self.last_innovation_std = float(np.sqrt(self.scale * mean_variance))  # sqrt(tr(c P^-1) / n)
                    return innovation
            self.n_fallbacks += 1
            if self.n_fallbacks in (1, 10, 100, 1000):
                warnings.warn(
                    f"PrecisionOUNoise: unusable precision (non-finite, not positive definite or condition number "
                    f"> {self.max_condition:g}); isotropic noise used instead ({self.n_fallbacks} times so far)"
                )
        self.last_innovation_std = self.sigma
        return self.sigma * z

    def __call__(self) -> np.ndarray:
        innovation = self._innovation()
        self.n_calls += 1
        noise = self.noise_prev - self.theta * self.noise_prev * self.dt + np.sqrt(self.dt) * innovation
        self.noise_prev = noise
        return noise.astype(self.dtype)

    def reset(self) -> None:
        """Reset the OU state to ``initial_noise`` (SB3 calls this at the end of each episode of this env)."""
        self.noise_prev = self.initial_noise.copy()

    def __repr__(self) -> str:
        return (
            f"PrecisionOUNoise(action_dim={self.action_dim}, sigma={self.sigma}, theta={self.theta}, dt={self.dt}, "
            f"precision_start={self.precision_start}, scale_smoothing={self.scale_smoothing})"
        )


def _solve_lower(chol: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Forward substitution ``L X = rhs`` for a lower-triangular ``L`` (n is small: a few actions)."""
    n = chol.shape[0]
    out = np.zeros_like(rhs, dtype=np.float64)
    for i in range(n):
        out[i] = (rhs[i] - chol[i, :i] @ out[:i]) / chol[i, i]
    return out
