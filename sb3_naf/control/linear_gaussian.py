"""
Time-varying linear-Gaussian controllers, the appendix's Eq. (2) (Gu et al. 2016), and their exact evaluation on
time-varying linear-Gaussian dynamics x_{t+1} ~ N(F_t [x_t; u_t] + f_t, Sigma_t): the closed-form state-action
distribution of a controller (:func:`linear_gaussian_forward`), the expected KL between two controllers
(:func:`controller_kl`), the expected return under a quadratic reward model (:func:`expected_reward`) and the wide
initial controller of the KL-constrained iterations (:func:`initial_controller`).

The controller is built by :meth:`LinearGaussianController.from_result` from iLQG (:mod:`sb3_naf.control.ilqg`), by
:class:`~sb3_naf.control.KLConstrainedILQG` (:mod:`sb3_naf.control.kl_ilqg`) or by
:func:`~sb3_naf.control.fit_linear_gaussian_controller`. The closed-form functions take plain vector states (deviations
``x - x_hat`` by subtraction).
"""

from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from sb3_naf.dynamics.base import RewardExpansion

if TYPE_CHECKING:
    from sb3_naf.control.ilqg import ILQGResult


def _sym(a: np.ndarray) -> np.ndarray:
    """Symmetric part 1/2 (a + a^T) of a (..., n, n) array."""
    return 0.5 * (a + np.swapaxes(a, -1, -2))


class LinearGaussianController:
    """
    Time-varying linear-Gaussian controller, the appendix's Eq. (2):

        pi_t(u | x) = N(u_hat_t + k_t + K_t (x - x_hat_t), cov_t),   cov_t = -c Q_uu,t^{-1} from iLQG.

    A plain container of arrays, so that it does not depend on how ``k``, ``K`` and ``cov`` were computed (by iLQG on
    a :class:`~sb3_naf.dynamics.DynamicsModel` with :meth:`from_result`, by the KL-constrained step on learned
    time-varying linear-Gaussian dynamics, :class:`~sb3_naf.control.KLConstrainedILQG`, or fitted to recorded
    behaviour, :func:`~sb3_naf.control.fit_linear_gaussian_controller`); ``cov`` can be any (T, m, m) symmetric
    positive-definite array.

    :param x_hat: (T, state_dim) nominal states (x_hat_T is not needed)
    :param u_hat: (T, m) nominal actions
    :param k: (T, m) feed-forward terms
    :param K: (T, m, n) feedback gains on the deviation x - x_hat (n = tangent_dim)
    :param cov: (T, m, m) action covariances
    :param action_low: (m,) lower bounds for the optional clipping
    :param action_high: (m,) upper bounds
    :param clip: clip means and samples to [action_low, action_high]
    :param state_difference: (B, state_dim), (state_dim,) -> (B, n) deviation x - x_hat (e.g. a model's
        ``state_difference`` for quaternion states); default: plain subtraction
    """

    def __init__(
        self,
        x_hat: np.ndarray,
        u_hat: np.ndarray,
        k: np.ndarray,
        K: np.ndarray,
        cov: np.ndarray,
        action_low: np.ndarray | None = None,
        action_high: np.ndarray | None = None,
        clip: bool = False,
        state_difference: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    ) -> None:
        self.x_hat = np.asarray(x_hat, np.float64)
        self.u_hat = np.asarray(u_hat, np.float64)
        self.k = np.asarray(k, np.float64)
        self.K = np.asarray(K, np.float64)
        self.cov = 0.5 * (np.asarray(cov, np.float64) + np.swapaxes(np.asarray(cov, np.float64), -1, -2))
        T, m = self.u_hat.shape
        n = self.K.shape[-1]
        if (
            self.x_hat.ndim != 2
            or len(self.x_hat) != T
            or self.k.shape != (T, m)
            or self.K.shape != (T, m, n)
            or self.cov.shape != (T, m, m)
        ):
            raise ValueError(
                f"inconsistent shapes: x_hat {self.x_hat.shape}, u_hat {self.u_hat.shape}, k {self.k.shape}, "
                f"K {self.K.shape}, cov {self.cov.shape}"
            )
        try:
            #: (T, m, m) lower Cholesky factors of cov
            self.chol = np.linalg.cholesky(self.cov)
        except np.linalg.LinAlgError as err:
            raise ValueError("cov must be positive definite at every time step") from err
        self.action_low = None if action_low is None else np.asarray(action_low, np.float64)
        self.action_high = None if action_high is None else np.asarray(action_high, np.float64)
        self.clip = clip
        self.state_difference = state_difference

    @classmethod
    def from_result(
        cls,
        result: "ILQGResult",
        c: float = 1.0,
        action_low: np.ndarray | None = None,
        action_high: np.ndarray | None = None,
        clip: bool = False,
        state_difference: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    ) -> "LinearGaussianController":
        """
        Eq. (2) around an :class:`ILQGResult`'s plan: cov_t = -c Quu_t^{-1}.

        :param result: output of :meth:`ILQG.solve` (its ``Quu`` must be negative definite)
        :param c: positive scalar for the reward scale
        :param action_low: (m,) bounds for ``clip``
        :param action_high: (m,)
        :param clip: clip means and samples to the bounds
        :param state_difference: see the class docstring (pass ``model.state_difference`` for non-vector states)
        """
        if c <= 0:
            raise ValueError(f"c must be positive, got {c}")
        if result.failed_backward:
            raise ValueError(f"the iLQG backward pass failed, no Eq. (2) controller: {result.message}")
        cov = -c * np.linalg.inv(result.Quu)
        return cls(
            result.states[:-1], result.actions, result.k, result.K, cov, action_low, action_high, clip, state_difference
        )

    @property
    def horizon(self) -> int:
        """T, the number of time steps."""
        return self.u_hat.shape[0]

    def _clip(self, u: np.ndarray) -> np.ndarray:
        if not self.clip:
            return u
        low = -np.inf if self.action_low is None else self.action_low
        high = np.inf if self.action_high is None else self.action_high
        return np.clip(u, low, high)

    def _unclipped_mean(self, t: int, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, np.float64)
        if self.state_difference is None:
            dx = x - self.x_hat[t]
        else:
            dx = np.asarray(self.state_difference(np.atleast_2d(x), self.x_hat[t])).reshape(*x.shape[:-1], -1)
        # Eq. (2): u_hat_t + k_t + K_t (x - x_hat_t)
        return self.u_hat[t] + self.k[t] + dx @ self.K[t].T

    def mean(self, t: int, x: np.ndarray) -> np.ndarray:
        """
        u_hat_t + k_t + K_t (x - x_hat_t) (clipped if ``clip``).

        :param t: time step in [0, T)
        :param x: (n,) or (B, n) states
        :return: (m,) or (B, m)
        """
        return self._clip(self._unclipped_mean(t, x))

    def covariance(self, t: int) -> np.ndarray:
        """
        :param t: time step
        :return: (m, m) cov_t
        """
        return self.cov[t]

    def precision(self, t: int) -> np.ndarray:
        """
        :param t: time step
        :return: (m, m) cov_t^{-1} (= -Q_uu,t / c for an iLQG controller)
        """
        return np.linalg.inv(self.cov[t])

    def sample(self, t: int, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """
        u ~ N(mean(t, x), cov_t) (the unclipped mean; the sample is clipped if ``clip``).

        :param t: time step
        :param x: (n,) or (B, n) states
        :param rng: random generator
        :return: (m,) or (B, m)
        """
        mean = self._unclipped_mean(t, x)
        noise = rng.standard_normal(mean.shape) @ self.chol[t].T
        return self._clip(mean + noise)


class LinearGaussianForward(NamedTuple):
    """Closed-form distribution of a linear-Gaussian controller run on linear-Gaussian dynamics."""

    #: (T + 1, dx) E[x_t]
    state_means: np.ndarray
    #: (T + 1, dx, dx) Cov[x_t]
    state_covariances: np.ndarray
    #: (T, du) E[u_t] (unclipped)
    action_means: np.ndarray
    #: (T, dx + du, dx + du) Cov[[x_t; u_t]]
    joint_covariances: np.ndarray


def _check_controller(controller: LinearGaussianController, T: int, dx: int, du: int) -> None:
    """Raise ``ValueError`` unless ``controller`` has horizon T, gains (T, du, dx) and acts on plain vector states."""
    if controller.horizon != T or controller.K.shape != (T, du, dx) or controller.x_hat.shape != (T, dx):
        raise ValueError(
            f"the controller (x_hat {controller.x_hat.shape}, K {controller.K.shape}) does not match T={T}, dx={dx}, "
            f"du={du}"
        )
    if controller.state_difference is not None:
        raise ValueError("linear-Gaussian controllers here act on plain vector states: pass state_difference=None")


def linear_gaussian_forward(
    F: np.ndarray,
    f: np.ndarray,
    covariance: np.ndarray,
    controller: LinearGaussianController,
    x0_mean: np.ndarray,
    x0_covariance: np.ndarray,
) -> LinearGaussianForward:
    """
    Exact forward pass of ``controller`` (unclipped) through x_{t+1} ~ N(F_t [x_t; u_t] + f_t, Sigma_t):
    E[u_t] = u_hat_t + k_t + K_t (E[x_t] - x_hat_t), Cov[[x; u]] = [[S, S K^T], [K S, K S K^T + cov_t]],
    E[x_{t+1}] = F_t [E[x_t]; E[u_t]] + f_t, S_{t+1} = F_t Cov[[x; u]] F_t^T + Sigma_t.

    :param F: (T, dx, dx + du)
    :param f: (T, dx)
    :param covariance: (T, dx, dx) dynamics noise Sigma_t
    :param controller: horizon T, gains (T, du, dx)
    :param x0_mean: (dx,)
    :param x0_covariance: (dx, dx)
    :return: state means (T + 1, dx) and covariances, action means (T, du), joint covariances (T, dx + du, dx + du)
    """
    F = np.asarray(F, np.float64)
    f = np.asarray(f, np.float64)
    noise = np.asarray(covariance, np.float64)
    T, dx, dxu = F.shape
    du = dxu - dx
    if du < 1 or f.shape != (T, dx) or noise.shape != (T, dx, dx):
        raise ValueError(f"inconsistent dynamics shapes: F {F.shape}, f {f.shape}, covariance {noise.shape}")
    _check_controller(controller, T, dx, du)
    mu = np.empty((T + 1, dx))
    S = np.empty((T + 1, dx, dx))
    a = np.empty((T, du))
    J = np.empty((T, dxu, dxu))
    mu[0] = np.asarray(x0_mean, np.float64).reshape(dx)
    S[0] = _sym(np.asarray(x0_covariance, np.float64).reshape(dx, dx))
    for t in range(T):
        K = controller.K[t]
        a[t] = controller.u_hat[t] + controller.k[t] + K @ (mu[t] - controller.x_hat[t])
        SK = S[t] @ K.T
        J[t, :dx, :dx] = S[t]
        J[t, :dx, dx:] = SK
        J[t, dx:, :dx] = SK.T
        J[t, dx:, dx:] = K @ SK + controller.cov[t]
        mu[t + 1] = F[t] @ np.concatenate([mu[t], a[t]]) + f[t]
        S[t + 1] = _sym(F[t] @ J[t] @ F[t].T + noise[t])
    return LinearGaussianForward(mu, S, a, J)


def _log_det_cov(controller: LinearGaussianController) -> np.ndarray:
    """(T,) log det cov_t from the controller's Cholesky factors."""
    return 2.0 * np.sum(np.log(np.diagonal(controller.chol, axis1=-2, axis2=-1)), axis=-1)


def _precisions(controller: LinearGaussianController) -> np.ndarray:
    """(T, du, du) cov_t^{-1} from the Cholesky factors."""
    eye = np.broadcast_to(np.eye(controller.cov.shape[-1]), controller.cov.shape)
    inv_chol = np.linalg.solve(controller.chol, eye)
    return _sym(np.swapaxes(inv_chol, -1, -2) @ inv_chol)


def controller_kl(
    new: LinearGaussianController,
    old: LinearGaussianController,
    state_means: np.ndarray,
    state_covariances: np.ndarray,
) -> np.ndarray:
    """
    Per-step expected KL E_{x_t ~ N(state_means_t, state_covariances_t)}[KL(new(u | x_t) || old(u | x_t))], closed form:
    with the old precision P = cov_old^{-1} and the mean difference dm(x) = c_t + D_t (x - mu_t), D_t = K_new - K_old,

        1/2 [tr(P cov_new) + c^T P c + tr(D^T P D S_t) - du + log det cov_old - log det cov_new].

    Sum it over t for the trajectory KL when the state distribution is the new controller's (its forward pass).

    :param new: controller p, horizon T, gains (T, du, dx)
    :param old: controller p_bar, same shapes
    :param state_means: (T, dx) or (T + 1, dx) (only the first T are used)
    :param state_covariances: (T, dx, dx) or (T + 1, dx, dx)
    :return: (T,) non-negative KL per time step
    """
    T, du, dx = new.K.shape
    _check_controller(new, T, dx, du)
    _check_controller(old, T, dx, du)
    mu = np.asarray(state_means, np.float64)[:T]
    S = np.asarray(state_covariances, np.float64)[:T]
    P = _precisions(old)
    mean_new = new.u_hat + new.k + np.einsum("tij,tj->ti", new.K, mu - new.x_hat)
    mean_old = old.u_hat + old.k + np.einsum("tij,tj->ti", old.K, mu - old.x_hat)
    c = mean_new - mean_old
    D = new.K - old.K
    trace_cov = np.einsum("tij,tji->t", P, new.cov)
    mahalanobis = np.einsum("ti,tij,tj->t", c, P, c)
    trace_gain = np.einsum("tij,tjk,tkl,tli->t", np.swapaxes(D, -1, -2), P, D, S)
    kl = 0.5 * (trace_cov + mahalanobis + trace_gain - du + _log_det_cov(old) - _log_det_cov(new))
    return np.maximum(kl, 0.0)


def expected_reward(
    expansion: RewardExpansion,
    states: np.ndarray,
    actions: np.ndarray,
    forward: LinearGaussianForward,
) -> float:
    """
    E[sum_t r_t] of the quadratic reward model under a forward pass, exact (covariance terms included): with
    z = [x; u], the expansion point z_bar_t = [states_t; actions_t], d = E[z_t] - z_bar_t, g = [r_x; r_u] and
    H = [[r_xx, r_ux^T], [r_ux, r_uu]], E[r_t] = r + g^T d + 1/2 d^T H d + 1/2 tr(H Cov[z_t]).

    :param expansion: quadratic expansion of r_t around (states_t, actions_t), T entries
    :param states: (T, dx) or (T + 1, dx) expansion states (only the first T are used)
    :param actions: (T, du) expansion actions
    :param forward: the distribution to evaluate (:func:`linear_gaussian_forward`)
    :return: expected total reward over the T steps
    """
    T = len(actions)
    H, g = _stack_expansion(expansion)
    d = np.concatenate([forward.state_means[:T] - np.asarray(states)[:T], forward.action_means - actions], axis=1)
    step = (
        expansion.r
        + np.einsum("ti,ti->t", g, d)
        + 0.5 * np.einsum("ti,tij,tj->t", d, H, d)
        + 0.5 * np.einsum("tij,tji->t", H, forward.joint_covariances)
    )
    return float(np.sum(step))


def _stack_expansion(expansion: RewardExpansion) -> tuple[np.ndarray, np.ndarray]:
    """Hessian (T, dx + du, dx + du) and gradient (T, dx + du) of r_t in z = [x; u]."""
    rux = np.asarray(expansion.rux, np.float64)
    H = np.concatenate(
        [
            np.concatenate([_sym(np.asarray(expansion.rxx, np.float64)), np.swapaxes(rux, -1, -2)], axis=2),
            np.concatenate([rux, _sym(np.asarray(expansion.ruu, np.float64))], axis=2),
        ],
        axis=1,
    )
    g = np.concatenate([np.asarray(expansion.rx, np.float64), np.asarray(expansion.ru, np.float64)], axis=1)
    return H, g


def initial_controller(
    T: int,
    dx: int,
    du: int,
    u_hat: float | np.ndarray = 0.0,
    K: float | np.ndarray = 0.0,
    variance: float | np.ndarray = 1.0,
    x_hat: float | np.ndarray = 0.0,
    action_low: np.ndarray | None = None,
    action_high: np.ndarray | None = None,
) -> LinearGaussianController:
    """
    A wide Gaussian controller to start the KL-constrained iterations from: u_t ~ N(u_hat + K (x - x_hat), variance I)
    (k = 0).

    :param T: horizon
    :param dx: state size
    :param du: action size
    :param u_hat: scalar, (du,) or (T, du) mean action
    :param K: scalar (the value of every entry; 0: no feedback), (du, dx) or (T, du, dx) gains
    :param variance: scalar, (du,) (a diagonal) or (T, du) per-step diagonal action variances, positive
    :param x_hat: scalar, (dx,) or (T, dx) nominal states
    :param action_low: (du,) bounds: the controller clips its actions when any bound is given
    :param action_high: (du,)
    :return: the controller
    """
    var = np.broadcast_to(np.asarray(variance, np.float64), (T, du))
    if not np.all(var > 0) or not np.all(np.isfinite(var)):
        raise ValueError(f"variance must be positive and finite, got {variance}")
    gains = np.asarray(K, np.float64)
    gains = np.zeros((T, du, dx)) + (gains if gains.ndim else gains * np.ones((du, dx)))
    cov = np.einsum("ti,ij->tij", var, np.eye(du))
    clip = action_low is not None or action_high is not None
    return LinearGaussianController(
        np.broadcast_to(np.asarray(x_hat, np.float64), (T, dx)).copy(),
        np.broadcast_to(np.asarray(u_hat, np.float64), (T, du)).copy(),
        np.zeros((T, du)),
        gains,
        cov,
        action_low,
        action_high,
        clip=clip,
    )
