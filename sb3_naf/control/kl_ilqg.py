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

from sb3_naf.control.kl_dual import EtaCandidate, closest_candidate, dual_search
from sb3_naf.control.linear_gaussian import (
    LinearGaussianController,
    LinearGaussianForward,
    _check_controller,
    _precisions,
    _sym,
    controller_kl,
    expected_reward,
    initial_controller,
    linear_gaussian_forward,
)
from sb3_naf.dynamics.base import RewardExpansion

# The closed-form linear-Gaussian functions live in sb3_naf.control.linear_gaussian; re-exported here, so that they
# are importable from this module too
__all__ = [
    "KLConstrainedILQG",
    "KLStepResult",
    "LinearGaussianForward",
    "RewardExpansionFn",
    "controller_kl",
    "expected_reward",
    "initial_controller",
    "linear_gaussian_forward",
]

#: (x (T, dx), u (T, du)) -> quadratic expansion of r_t around each (x_t, u_t), arrays of shapes (T,), (T, dx),
#: (T, du), (T, dx, dx), (T, du, du), (T, du, dx)
RewardExpansionFn = Callable[[np.ndarray, np.ndarray], RewardExpansion]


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


def _validated_inputs(
    F: np.ndarray,
    f: np.ndarray,
    covariance: np.ndarray,
    previous: LinearGaussianController,
    x0_mean: np.ndarray,
    x0_covariance: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """
    The arguments of :meth:`KLConstrainedILQG.step` as float64 arrays, ``ValueError`` for inconsistent shapes.

    :return: F (T, dx, dx + du), f (T, dx), covariance (T, dx, dx), (x0_mean (dx,), x0_covariance (dx, dx))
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
    return F, f, covariance, x0


def _reward_expansion_along(reward_expansion: RewardExpansionFn, x_bar: np.ndarray, u_bar: np.ndarray) -> RewardExpansion:
    """
    ``reward_expansion`` at (copies of) the mean trajectory, as float64 arrays; ``ValueError`` for wrong shapes.

    :param reward_expansion: see :meth:`KLConstrainedILQG.step`
    :param x_bar: (T, dx) mean states
    :param u_bar: (T, du) mean actions
    """
    (T, dx), du = x_bar.shape, u_bar.shape[1]
    expansion = RewardExpansion(*(np.asarray(a, np.float64) for a in reward_expansion(x_bar.copy(), u_bar.copy())))
    shapes = [(T,), (T, dx), (T, du), (T, dx, dx), (T, du, du), (T, du, dx)]
    if [a.shape for a in expansion] != shapes:
        raise ValueError(
            f"reward_expansion returned shapes {[a.shape for a in expansion]}, expected {shapes} (r, rx, ru, rxx, ruu, rux)"
        )
    return expansion


class KLConstrainedILQG:
    """
    KL-constrained iLQG step on time-varying linear-Gaussian dynamics (Levine & Abbeel 2014, Sec. 3).

    Where a default comes from: [cbfinn/gps] the value of Levine & Abbeel's released code (the setting named in
    brackets), or [sb3_naf] (our choice).

    :param epsilon: [sb3_naf] bound on the KL between the new and the previous trajectory distributions, **summed over
        the T time steps** (Levine & Abbeel's trajectory-level constraint; cbfinn/gps writes it as a per-step step
        size times T)
    :param eta_init: first multiplier tried (afterwards each search starts from the last accepted eta) [sb3_naf]
    :param eta_min: smallest eta; KL <= epsilon there means the constraint is inactive [cbfinn/gps: min_eta]
    :param eta_max: largest eta; no negative-definite Q~_uu there is a failure [cbfinn/gps: max_eta]
    :param kl_tolerance: accept ``|KL - epsilon| <= kl_tolerance * epsilon``, in (0, 1) [cbfinn/gps: its DGD
        convergence test, 0.1]
    :param max_eta_iterations: backward passes per search [cbfinn/gps: DGD_MAX_ITER]
    :param epsilon_min: lower bound of :meth:`adjust_epsilon` (``None``: epsilon / 100) [cbfinn/gps: min_step_mult
        0.01]
    :param epsilon_max: upper bound of :meth:`adjust_epsilon` (``None``: 10 epsilon; ``np.inf`` for none)
        [cbfinn/gps: max_step_mult 10]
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

        :param eta: the Lagrange multiplier, > 0
        :param F: (T, dx, dx + du) dynamics matrices [A_t, B_t]
        :param expansion: quadratic expansion of r_t along the previous controller's mean trajectory
        :param K_bar: (T, du, dx) the previous controller's gains
        :param P_bar: (T, du, du) the previous controller's precisions cov_t^{-1}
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
    ) -> EtaCandidate | None:
        """
        One backward pass at eta (:meth:`_backward`), the new controller's forward pass and its KL to ``previous``.

        :param eta: the Lagrange multiplier
        :param dynamics: (F (T, dx, dx + du), f (T, dx), Sigma (T, dx, dx))
        :param expansion: quadratic expansion of r_t along ``nominal``'s mean trajectory
        :param previous: p_bar
        :param nominal: ``previous``'s forward pass
        :param P_bar: (T, du, du) ``previous``'s precisions
        :param x0: (x0_mean (dx,), x0_covariance (dx, dx))
        :return: the solution at eta; ``None`` when infeasible (no negative-definite Q~_uu, a covariance that is not
            numerically positive definite, or a non-finite KL or state covariance)
        """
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
        return EtaCandidate(eta, controller, forward, kl)

    def _make_controller(
        self, x_hat: np.ndarray, u_hat: np.ndarray, k: np.ndarray, K: np.ndarray, cov: np.ndarray
    ) -> LinearGaussianController:
        """A controller with the solver's action bounds (clipping when any is given); arrays as in the controller."""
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
        c. forward pass of the new controller and its KL to p_bar, summed over t (:meth:`_evaluate`);
        d. dual search on eta until ``|KL - epsilon| <= kl_tolerance * epsilon``
           (:func:`~sb3_naf.control.kl_dual.dual_search`);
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
        F, f, covariance, x0 = _validated_inputs(F, f, covariance, previous, x0_mean, x0_covariance)
        T = F.shape[0]
        epsilon = self.epsilon

        # a. the previous controller's trajectory distribution and the reward model along its mean
        nominal = linear_gaussian_forward(F, f, covariance, previous, *x0)
        inputs = (F, f, covariance, *x0)
        if not all(np.all(np.isfinite(a)) for a in inputs) or not np.all(np.isfinite(nominal.state_covariances)):
            message = "non-finite dynamics, initial state distribution or state covariances"
            return self._failure(previous, nominal, epsilon, message, self.eta, 0)
        x_bar, u_bar = nominal.state_means[:T], nominal.action_means
        expansion = _reward_expansion_along(reward_expansion, x_bar, u_bar)
        if not all(np.all(np.isfinite(a)) for a in expansion):
            message = "non-finite reward expansion along the previous controller's mean trajectory"
            return self._failure(previous, nominal, epsilon, message, self.eta, 0)
        previous_reward = expected_reward(expansion, x_bar, u_bar, nominal)
        P_bar = _precisions(previous)

        # b.-d. dual search on eta
        def evaluate(eta: float) -> EtaCandidate | None:
            return self._evaluate(eta, (F, f, covariance), expansion, previous, nominal, P_bar, x0)

        search = dual_search(
            evaluate, epsilon, self.eta, self.eta_min, self.eta_max, self.kl_tolerance, self.max_eta_iterations
        )
        last_eta = float(np.exp(search.log_eta))
        if search.infeasible_at_eta_max:
            message = f"no negative-definite Q_uu up to eta_max={self.eta_max:g} ({search.n_iter} backward passes)"
            return self._failure(previous, nominal, epsilon, message, last_eta, search.n_iter, previous_reward)
        accepted, message = search.accepted, search.message
        if accepted is None:
            if not search.candidates:  # every eta tried was infeasible, eta_max never reached
                message = f"no negative-definite Q_uu found ({message})"
                return self._failure(previous, nominal, epsilon, message, last_eta, search.n_iter, previous_reward)
            accepted = closest_candidate(search.candidates, epsilon)
            message += f"; returning eta={accepted.eta:.4g} with KL {accepted.kl:.4g}"
        new_reward = expected_reward(expansion, x_bar, u_bar, accepted.forward)
        return self._success(accepted, epsilon, new_reward, previous_reward, search.converged, message, search.n_iter)

    def _success(
        self,
        accepted: EtaCandidate,
        epsilon: float,
        new_reward: float,
        previous_reward: float,
        converged: bool,
        message: str,
        n_iter: int,
    ) -> KLStepResult:
        """Count a step, store its eta as the next search's start (step e.) and return its result for ``accepted``."""
        self.eta = accepted.eta
        self.n_steps += 1
        result = KLStepResult(
            accepted.controller,
            accepted.eta,
            accepted.kl,
            epsilon,
            new_reward,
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

    def _failure(
        self,
        previous: LinearGaussianController,
        nominal: LinearGaussianForward,
        epsilon: float,
        message: str,
        eta: float,
        n_iter: int,
        previous_reward: float = np.nan,
    ) -> KLStepResult:
        """Count a failed step and return its result: the previous controller, KL 0, its own trajectory distribution."""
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
