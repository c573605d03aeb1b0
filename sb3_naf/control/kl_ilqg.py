"""
KL-constrained iLQG step on time-varying linear-Gaussian dynamics (Levine & Abbeel 2014, "Learning Neural Network
Policies with Guided Policy Search under Unknown Dynamics", Sec. 3), the trajectory optimiser of Gu et al. 2016's
Algorithm 2 with learned models. Reward convention of :mod:`sb3_naf.control.ilqg`: rewards are *maximised*, a
well-posed Q_uu is negative definite.

Given dynamics x_{t+1} ~ N(F_t [x_t; u_t] + f_t, Sigma_t), x_0 ~ N(x0_mean, x0_covariance), a quadratic reward model
and the previous controller p_bar(u_t | x_t) (the appendix's Eq. (2)), one step solves

    max_p  E_p[sum_t r_t(x_t, u_t)]   s.t.   sum_t E_{x_t ~ p}[KL(p(u_t | x_t) || p_bar(u_t | x_t))] <= epsilon.

epsilon bounds the KL **summed over the T time steps**, i.e. the KL between the two trajectory distributions (they share
the dynamics and the initial state distribution, so KL(p(tau) || p_bar(tau)) is exactly that sum). Its Lagrangian,
divided by the multiplier eta > 0, is

    E_p[sum_t r_t] / eta + sum_t E_p[log p_bar(u_t | x_t)] + sum_t E_p[H(p(. | x_t))]   (+ epsilon, a constant),

a maximum-entropy LQR problem with the reward r~_t = r_t / eta + log p_bar(u_t | x_t). Its solution is linear-Gaussian,
p(u | x) proportional to p_bar(u | x) exp(Q(x, u) / eta): the appendix's Eq. (1) backward pass (f_xu = F_t) on r~ gives
K_t = -Q~_uu^{-1} Q~_ux, k_t = -Q~_uu^{-1} Q~_u and the covariance -Q~_uu^{-1} (Eq. (2) with c = 1). The dual search
on eta (secant on log KL against log eta inside a bracket, bisection as the fallback) makes the KL equal to epsilon
within ``kl_tolerance * epsilon``.

All expectations (state distributions, KL, expected rewards) are closed form for the linear-Gaussian system and the
quadratic reward model, so they are exact under the model. The controllers are unconstrained linear-Gaussian
controllers; action bounds, if given, only clip the actions the returned controller computes or samples
(``LinearGaussianController(..., clip=True)``), the optimisation and the closed-form evaluations ignore them.
States are plain vectors (deviations ``x - x_hat`` by subtraction).
"""

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from sb3_naf.control.ilqg import LinearGaussianController
from sb3_naf.dynamics.base import RewardExpansion

#: (x (T, dx), u (T, du)) -> quadratic expansion of r_t around each (x_t, u_t), arrays of shapes (T,), (T, dx),
#: (T, du), (T, dx, dx), (T, du, du), (T, du, dx)
RewardExpansionFn = Callable[[np.ndarray, np.ndarray], RewardExpansion]


def _sym(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + np.swapaxes(a, -1, -2))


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


class KLStepResult(NamedTuple):
    """
    Outcome of :meth:`KLConstrainedILQG.step`. Every field describes the returned ``controller`` (on failure the
    previous one, with ``kl`` 0 and ``expected_reward`` = ``previous_expected_reward``: the model's estimate of the
    unchanged controller, NaN when the dynamics, the initial state distribution or the reward expansion were not
    finite). A failed step changed nothing, so it gives :meth:`KLConstrainedILQG.adjust_epsilon` nothing to judge:
    skip the adjustment after it (as :class:`~sb3_naf.callbacks.LearnedILQGCallback` does); its predicted improvement
    is 0, which would shrink epsilon tenfold.
    """

    #: the new controller u ~ N(u_hat + k + K (x - x_hat), cov), around its own predicted mean trajectory
    #: (x_hat_t = E[x_t], u_hat_t = E[u_t], k = 0); the previous controller when ``failed``
    controller: LinearGaussianController
    #: the Lagrange multiplier eta of the accepted solution (the last one tried when ``failed``)
    eta: float
    #: sum_t E_{x_t ~ p}[KL(p(u | x_t) || p_bar(u | x_t))] under the new trajectory distribution
    kl: float
    #: the KL bound used
    epsilon: float
    #: E_p[sum_t r_t] of the new controller under the quadratic reward model and the linear-Gaussian dynamics
    expected_reward: float
    #: the same for the previous controller (the model's estimate of its return)
    previous_expected_reward: float
    #: (T + 1, dx) E[x_t] under the returned controller
    state_means: np.ndarray
    #: (T + 1, dx, dx) Cov[x_t]
    state_covariances: np.ndarray
    #: |kl - epsilon| <= kl_tolerance * epsilon, or kl <= epsilon at eta_min (the constraint is inactive)
    converged: bool
    #: no negative-definite Q~_uu up to eta_max, or non-finite inputs / results: the previous controller is returned
    failed: bool
    #: what happened
    message: str
    #: number of backward passes of the eta search
    n_eta_iterations: int


class _Candidate(NamedTuple):
    eta: float
    controller: LinearGaussianController
    forward: LinearGaussianForward
    kl: float


class KLConstrainedILQG:
    """
    KL-constrained iLQG step on time-varying linear-Gaussian dynamics (Levine & Abbeel 2014, Sec. 3).

    :param epsilon: [sb3_naf] bound on the KL between the new and the previous trajectory distributions, **summed over
        the T time steps** (Levine & Abbeel's trajectory-level constraint; cbfinn/gps writes it as a per-step step
        size times T)
    :param eta_init: first multiplier tried (afterwards each search starts from the last accepted eta)
    :param eta_min: smallest eta; KL <= epsilon there means the constraint is inactive
    :param eta_max: largest eta; no negative-definite Q~_uu there is a failure
    :param kl_tolerance: accept ``|KL - epsilon| <= kl_tolerance * epsilon``, in (0, 1)
    :param max_eta_iterations: backward passes per search
    :param epsilon_min: lower bound of :meth:`adjust_epsilon` (``None``: epsilon / 100)
    :param epsilon_max: upper bound of :meth:`adjust_epsilon` (``None``: 10 epsilon; ``np.inf`` for none)
    :param action_low: (du,) or scalar: the returned controllers clip their actions (the optimisation ignores bounds)
    :param action_high: (du,) or scalar
    """

    def __init__(
        self,
        epsilon: float = 1.0,
        eta_init: float = 1.0,
        eta_min: float = 1e-8,
        eta_max: float = 1e16,
        kl_tolerance: float = 0.1,
        max_eta_iterations: int = 50,
        epsilon_min: float | None = None,
        epsilon_max: float | None = None,
        action_low: np.ndarray | float | None = None,
        action_high: np.ndarray | float | None = None,
    ) -> None:
        if not (np.isfinite(epsilon) and epsilon > 0):
            raise ValueError(f"epsilon must be positive and finite, got {epsilon}")
        if not (0 < eta_min < eta_max < np.inf):
            raise ValueError(f"need 0 < eta_min < eta_max < inf, got eta_min={eta_min}, eta_max={eta_max}")
        if not (eta_min <= eta_init <= eta_max):
            raise ValueError(f"eta_init must lie in [eta_min, eta_max] = [{eta_min}, {eta_max}], got {eta_init}")
        if not (0 < kl_tolerance < 1):
            raise ValueError(f"kl_tolerance must lie in (0, 1), got {kl_tolerance}")
        if max_eta_iterations < 1:
            raise ValueError(f"max_eta_iterations must be >= 1, got {max_eta_iterations}")
        eps_min = epsilon / 100.0 if epsilon_min is None else float(epsilon_min)
        eps_max = 10.0 * epsilon if epsilon_max is None else float(epsilon_max)
        if not (0 < eps_min <= epsilon <= eps_max):
            raise ValueError(
                f"need 0 < epsilon_min <= epsilon <= epsilon_max, got {eps_min}, {epsilon}, {eps_max} (None gives "
                "epsilon / 100 and 10 epsilon)"
            )
        low = None if action_low is None else np.atleast_1d(np.asarray(action_low, np.float64))
        high = None if action_high is None else np.atleast_1d(np.asarray(action_high, np.float64))
        if low is not None and high is not None and np.any(np.broadcast_arrays(low, high)[0] > high):
            raise ValueError(f"action_low must be <= action_high, got {action_low} and {action_high}")
        self.epsilon = float(epsilon)
        self.eta_init = float(eta_init)
        self.eta_min = float(eta_min)
        self.eta_max = float(eta_max)
        self.kl_tolerance = float(kl_tolerance)
        self.max_eta_iterations = int(max_eta_iterations)
        self.epsilon_min = eps_min
        self.epsilon_max = eps_max
        self.action_low = low
        self.action_high = high
        #: multiplier the next search starts from (the last accepted one)
        self.eta = float(eta_init)
        #: calls of :meth:`step`
        self.n_steps = 0
        #: calls of :meth:`step` that failed (the previous controller was returned)
        self.n_failures = 0
        self.last_result: KLStepResult | None = None

    # ----------------------------------------------------------------------------------------------------------------
    def _backward(
        self,
        eta: float,
        F: np.ndarray,
        expansion: RewardExpansion,
        K_bar: np.ndarray,
        P_bar: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """
        Backward pass (the appendix's Eq. (1), f_xu = F_t) of r~_t = r_t / eta + log p_bar(u_t | x_t) in deviations
        (dx, du) from the previous controller's mean trajectory, along which the dynamics are exactly
        dx_{t+1} = A_t dx_t + B_t du_t + noise and p_bar(du | dx) = N(K_bar_t dx, P_bar_t^{-1}). The constant f_t and the
        noise only enter the value's constant, which no gain depends on. No reward after the last action: V_T = 0.

        :return: k (T, du), K (T, du, dx), cov (T, du, du) = -Q~_uu^{-1}; ``None`` when some Q~_uu is not negative
            definite (or not finite)
        """
        T, dx, dxu = F.shape
        du = dxu - dx
        k = np.zeros((T, du))
        K = np.zeros((T, du, dx))
        cov = np.zeros((T, du, du))
        Vx = np.zeros(dx)
        Vxx = np.zeros((dx, dx))
        for t in range(T - 1, -1, -1):
            A, B = F[t, :, :dx], F[t, :, dx:]
            Pk = P_bar[t] @ K_bar[t]
            # r~ = r / eta + log p_bar: log p_bar = -1/2 (du - K_bar dx)^T P_bar (du - K_bar dx) + const adds
            # -K_bar^T P_bar K_bar to r_xx, -P_bar to r_uu and P_bar K_bar to r_ux (no linear terms at dx = du = 0)
            rxx = expansion.rxx[t] / eta - K_bar[t].T @ Pk
            ruu = expansion.ruu[t] / eta - P_bar[t]
            rux = expansion.rux[t] / eta + Pk
            # Eq. (1): Q_{xu,xu} = r~_{xu,xu} + f_xu^T V_{x,x t+1} f_xu, Q_xu = r~_xu + f_xu^T V_{x t+1}
            Qx = expansion.rx[t] / eta + A.T @ Vx
            Qu = expansion.ru[t] / eta + B.T @ Vx
            VA = Vxx @ A
            Qxx = rxx + A.T @ VA
            Quu = _sym(ruu + B.T @ Vxx @ B)
            Qux = rux + B.T @ VA
            if not np.isfinite(Quu.sum() + Qu.sum() + Qux.sum() + Qxx.sum()):
                return None
            H = -Quu
            try:
                L = np.linalg.cholesky(H)
            except np.linalg.LinAlgError:
                return None
            inv_L = np.linalg.solve(L, np.eye(du))
            H_inv = inv_L.T @ inv_L
            # K = -Q~_uu^{-1} Q~_ux, k = -Q~_uu^{-1} Q~_u, cov = -Q~_uu^{-1}: p(u | x) ~ p_bar(u | x) exp(Q(x, u) / eta)
            k[t] = H_inv @ Qu
            K[t] = H_inv @ Qux
            cov[t] = _sym(H_inv)
            # exact value update for the chosen (k, K) (Tassa et al. 2012); the soft maximum over u only adds a
            # constant 1/2 log det(2 pi cov) to the value, which does not depend on x
            Vxx = _sym(Qxx + K[t].T @ Quu @ K[t] + K[t].T @ Qux + Qux.T @ K[t])
            Vx = Qx + K[t].T @ Quu @ k[t] + K[t].T @ Qu + Qux.T @ k[t]
        return k, K, cov

    def _evaluate(
        self,
        eta: float,
        dynamics: tuple[np.ndarray, np.ndarray, np.ndarray],
        expansion: RewardExpansion,
        previous: LinearGaussianController,
        nominal: LinearGaussianForward,
        P_bar: np.ndarray,
        x0: tuple[np.ndarray, np.ndarray],
    ) -> _Candidate | None:
        """One backward pass at eta, the new controller's forward pass and its KL; ``None`` when infeasible."""
        F = dynamics[0]
        T = F.shape[0]
        solution = self._backward(eta, F, expansion, previous.K, P_bar)
        if solution is None:
            return None
        k, K, cov = solution
        x_bar, u_bar = nominal.state_means[:T], nominal.action_means
        try:
            # the mean action function u = u_bar + k + K (x - x_bar) ...
            around_nominal = LinearGaussianController(x_bar, u_bar, k, K, cov)
            forward = linear_gaussian_forward(*dynamics, around_nominal, *x0)
            # ... written around its own predicted mean trajectory: u_hat = E[u_t] = u_bar + k + K (E[x_t] - x_bar)
            controller = self._make_controller(forward.state_means[:T], forward.action_means, np.zeros_like(k), K, cov)
        except ValueError:  # a covariance that is not numerically positive definite
            return None
        kl = float(np.sum(controller_kl(controller, previous, forward.state_means, forward.state_covariances)))
        if not np.isfinite(kl) or not np.all(np.isfinite(forward.state_covariances)):
            return None
        return _Candidate(eta, controller, forward, kl)

    def _make_controller(
        self, x_hat: np.ndarray, u_hat: np.ndarray, k: np.ndarray, K: np.ndarray, cov: np.ndarray
    ) -> LinearGaussianController:
        clip = self.action_low is not None or self.action_high is not None
        return LinearGaussianController(x_hat, u_hat, k, K, cov, self.action_low, self.action_high, clip=clip)

    # ----------------------------------------------------------------------------------------------------------------
    def step(
        self,
        F: np.ndarray,
        f: np.ndarray,
        covariance: np.ndarray,
        reward_expansion: RewardExpansionFn,
        previous: LinearGaussianController,
        x0_mean: np.ndarray,
        x0_covariance: np.ndarray,
    ) -> KLStepResult:
        """
        One KL-constrained update of ``previous`` (Levine & Abbeel 2014, Sec. 3):

        a. forward pass of p_bar = ``previous`` through the dynamics (closed form) gives its mean trajectory
           (x_bar_t, u_bar_t), where ``reward_expansion`` is evaluated once;
        b. for a given eta, the maximum-entropy backward pass on r~ = r / eta + log p_bar (:meth:`_backward`);
           Q~_uu not negative definite at some t means eta is too small;
        c. forward pass of the new controller and its KL to p_bar, summed over t;
        d. dual search on eta until ``|KL - epsilon| <= kl_tolerance * epsilon`` (KL decreases with eta): a secant step on
           log KL against log eta through the last two feasible points (one point: the large-eta model KL ~ eta^-2),
           kept inside the bracket [eta too small, eta too large] with a geometric bisection as the fallback; an
           infeasible eta is multiplied by 10 until a bracket exists;
        e. the accepted eta is stored in ``self.eta`` and starts the next search.

        For a ``TVLGModel`` (whose states are [x, t] rows) pass
        ``reward_expansion=lambda x, u: model.reward_expansion(model.states_from_observations(x, np.arange(T)), u)``
        together with ``model.F, model.f, model.covariance, model.x0_mean, model.x0_covariance``.

        :param F: (T, dx, dx + du) dynamics matrices: x_{t+1} ~ N(F_t [x_t; u_t] + f_t, Sigma_t)
        :param f: (T, dx)
        :param covariance: (T, dx, dx) Sigma_t
        :param reward_expansion: (x (T, dx), u (T, du)) -> quadratic expansion of r_t around each (x_t, u_t)
        :param previous: p_bar, horizon T, gains (T, du, dx), plain-vector states
        :param x0_mean: (dx,)
        :param x0_covariance: (dx, dx)
        :return: the new controller and its diagnostics; on failure (also counted in ``n_failures``) the previous
            controller
        """
        F = np.asarray(F, np.float64)
        f = np.asarray(f, np.float64)
        covariance = np.asarray(covariance, np.float64)
        if F.ndim != 3:
            raise ValueError(f"F must be (T, dx, dx + du), got {F.shape}")
        T, dx, dxu = F.shape
        du = dxu - dx
        if du < 1 or f.shape != (T, dx) or covariance.shape != (T, dx, dx):
            raise ValueError(f"inconsistent dynamics shapes: F {F.shape}, f {f.shape}, covariance {covariance.shape}")
        _check_controller(previous, T, dx, du)
        x0 = (np.asarray(x0_mean, np.float64), np.asarray(x0_covariance, np.float64))
        if x0[0].shape != (dx,) or x0[1].shape != (dx, dx):
            raise ValueError(f"x0_mean must be ({dx},) and x0_covariance ({dx}, {dx}), got {x0[0].shape}, {x0[1].shape}")
        epsilon = self.epsilon
        dynamics = (F, f, covariance)

        # a. the previous controller's trajectory distribution and the reward model along its mean
        nominal = linear_gaussian_forward(F, f, covariance, previous, *x0)

        def fail(message: str, eta: float, n_iter: int, previous_reward: float = np.nan) -> KLStepResult:
            self.n_steps += 1
            self.n_failures += 1
            result = KLStepResult(
                previous,
                eta,
                0.0,
                epsilon,
                previous_reward,
                previous_reward,
                nominal.state_means,
                nominal.state_covariances,
                False,
                True,
                message,
                n_iter,
            )
            self.last_result = result
            return result

        inputs = (F, f, covariance, *x0)
        if not all(np.all(np.isfinite(a)) for a in inputs) or not np.all(np.isfinite(nominal.state_covariances)):
            return fail("non-finite dynamics, initial state distribution or state covariances", self.eta, 0)
        x_bar, u_bar = nominal.state_means[:T], nominal.action_means
        expansion = RewardExpansion(*(np.asarray(a, np.float64) for a in reward_expansion(x_bar.copy(), u_bar.copy())))
        shapes = [(T,), (T, dx), (T, du), (T, dx, dx), (T, du, du), (T, du, dx)]
        if [a.shape for a in expansion] != shapes:
            raise ValueError(
                f"reward_expansion returned shapes {[a.shape for a in expansion]}, expected {shapes} (r, rx, ru, rxx, "
                "ruu, rux)"
            )
        if not all(np.all(np.isfinite(a)) for a in expansion):
            return fail("non-finite reward expansion along the previous controller's mean trajectory", self.eta, 0)
        previous_reward = expected_reward(expansion, x_bar, u_bar, nominal)
        P_bar = _precisions(previous)

        # d. dual search on eta in log space
        log_min, log_max = np.log(self.eta_min), np.log(self.eta_max)
        log_eta = float(np.clip(np.log(self.eta), log_min, log_max))
        lo: float | None = None  # largest log eta known to be too small (KL > epsilon, or no PD solution)
        hi: float | None = None  # smallest log eta known to be too large (KL < epsilon)
        points: list[tuple[float, float]] = []  # feasible (log eta, log KL - log epsilon)
        candidates: list[_Candidate] = []
        accepted: _Candidate | None = None
        converged = False
        message = ""
        n_iter = 0
        while n_iter < self.max_eta_iterations:
            n_iter += 1
            eta = float(np.exp(log_eta))
            candidate = self._evaluate(eta, dynamics, expansion, previous, nominal, P_bar, x0)
            if candidate is None:
                if log_eta >= log_max:
                    return fail(
                        f"no negative-definite Q_uu up to eta_max={self.eta_max:g} ({n_iter} backward passes)",
                        eta,
                        n_iter,
                        previous_reward,
                    )
                lo = log_eta if lo is None else max(lo, log_eta)
                proposal = log_eta + np.log(10.0) if hi is None else 0.5 * (lo + hi)
            else:
                candidates.append(candidate)
                kl = candidate.kl
                if abs(kl - epsilon) <= self.kl_tolerance * epsilon:
                    accepted, converged = candidate, True
                    message = f"KL {kl:.4g} within {self.kl_tolerance:g} epsilon of epsilon={epsilon:.4g}"
                    break
                if kl < epsilon and log_eta <= log_min:
                    accepted, converged = candidate, True
                    message = f"constraint inactive: KL {kl:.4g} < epsilon={epsilon:.4g} at eta_min={self.eta_min:g}"
                    break
                if kl > epsilon and log_eta >= log_max:
                    message = f"KL {kl:.4g} > epsilon={epsilon:.4g} even at eta_max={self.eta_max:g}"
                    break
                g = np.log(max(kl, 1e-300)) - np.log(epsilon)
                if kl > epsilon:
                    lo = log_eta if lo is None else max(lo, log_eta)
                else:
                    hi = log_eta if hi is None else min(hi, log_eta)
                points.append((log_eta, float(g)))
                # KL ~ eta^-2 for large eta (the new controller deviates from p_bar by O(1 / eta)): slope -2 by default
                slope = -2.0
                if len(points) >= 2:
                    (l0, g0), (l1, g1) = points[-2], points[-1]
                    if l1 != l0 and (g1 - g0) / (l1 - l0) < 0:
                        slope = (g1 - g0) / (l1 - l0)
                proposal = log_eta - float(np.clip(g / slope, -np.log(1e6), np.log(1e6)))
            # keep the proposal inside the bracket (geometric bisection otherwise)
            if lo is not None and hi is not None:
                width = hi - lo
                if not (lo + 0.01 * width < proposal < hi - 0.01 * width):
                    proposal = 0.5 * (lo + hi)
            elif lo is not None and proposal <= lo:
                proposal = lo + np.log(10.0)
            elif hi is not None and proposal >= hi:
                proposal = hi - np.log(10.0)
            log_eta = float(np.clip(proposal, log_min, log_max))
        else:
            message = f"no eta with KL within {self.kl_tolerance:g} epsilon of epsilon in {n_iter} backward passes"

        if accepted is None:
            if not candidates:  # every eta tried was infeasible, eta_max never reached
                return fail(f"no negative-definite Q_uu found ({message})", float(np.exp(log_eta)), n_iter, previous_reward)
            # the largest KL within the bound, else the smallest KL above it; reported as not converged
            inside = [c for c in candidates if c.kl <= epsilon]
            accepted = max(inside, key=lambda c: c.kl) if inside else min(candidates, key=lambda c: c.kl)
            message += f"; returning eta={accepted.eta:.4g} with KL {accepted.kl:.4g}"
        # e. warm start of the next search
        self.eta = accepted.eta
        self.n_steps += 1
        result = KLStepResult(
            accepted.controller,
            accepted.eta,
            accepted.kl,
            epsilon,
            expected_reward(expansion, x_bar, u_bar, accepted.forward),
            previous_reward,
            accepted.forward.state_means,
            accepted.forward.state_covariances,
            converged,
            False,
            message,
            n_iter,
        )
        self.last_result = result
        return result

    # ----------------------------------------------------------------------------------------------------------------
    def adjust_epsilon(
        self,
        previous_actual: float,
        predicted_new: float,
        actual_new: float,
        previous_predicted: float | None = None,
    ) -> float:
        """
        Adaptive step size from predicted and actual improvement (Levine & Abbeel 2014; rewards are maximised)::

            predicted = predicted_new - previous_predicted     (the model's estimate, e.g. ``result.expected_reward -
                                                                result.previous_expected_reward``)
            actual    = actual_new - previous_actual            (measured returns of the new and the previous controller)
            epsilon  <- epsilon * clip(predicted / (2 max(1e-4, predicted - actual)), 0.1, 10),

        then clipped to [epsilon_min, epsilon_max]. ``previous_predicted=None`` uses ``previous_actual`` as the
        baseline of the prediction. Edge cases: actual >= predicted (the model was pessimistic or exact) hits the 1e-4
        floor (in reward units), so epsilon grows (up to 10x for predicted > 2e-3); actual = predicted / 2 keeps it;
        a negative actual improvement with positive prediction shrinks it below 1/2; a prediction <= 0 gives a
        multiplier <= 0, clipped to 0.1 (shrink).

        Call it only after a successful step (``not result.failed``): a failed step returned the previous controller,
        so there is no improvement to measure (and its expected returns may be NaN).

        :param previous_actual: actual return of the previous controller
        :param predicted_new: the model's expected return of the new controller
        :param actual_new: actual return of the new controller
        :param previous_predicted: the model's expected return of the previous controller
        :return: the new epsilon (also stored in ``self.epsilon``)
        """
        baseline = previous_actual if previous_predicted is None else previous_predicted
        values = (previous_actual, predicted_new, actual_new, baseline)
        if not all(np.isfinite(v) for v in values):
            raise ValueError(
                f"adjust_epsilon needs finite returns, got {values}: after a failed step (KLStepResult.failed, whose "
                "expected rewards are NaN for non-finite models) skip the adjustment, the controller did not change"
            )
        predicted = float(predicted_new - baseline)
        actual = float(actual_new - previous_actual)
        multiplier = float(np.clip(predicted / (2.0 * max(1e-4, predicted - actual)), 0.1, 10.0))
        self.epsilon = float(np.clip(self.epsilon * multiplier, self.epsilon_min, self.epsilon_max))
        return self.epsilon
