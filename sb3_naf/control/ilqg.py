"""
iLQG trajectory optimisation (Tassa et al. 2012, 2014) over any :class:`~sb3_naf.dynamics.DynamicsModel`, in the
paper's reward convention (Gu et al. 2016, appendix 1.1): Q and V are sums of rewards, which are *maximised*, so a
well-posed Q_uu is negative definite.

One iteration:

1. derivatives along the nominal trajectory (x_hat, u_hat): ``model.linearize`` (f_x, f_u),
   ``model.reward_expansion`` (r_x, r_u, r_xx, r_uu, r_ux) and ``model.final_reward_expansion`` at x_T;
2. backward pass of the appendix's Eq. (1), Gauss-Newton (no second derivatives of the dynamics), with
   Levenberg-Marquardt regularisation **on Q_uu**: the gains use Q_uu - mu I (reward form; Tassa 2012's
   ``regType = 1``); the pass is retried with a larger mu whenever Q_uu - mu I is not negative definite;
3. feed-forward k_t from Tassa 2014's box-constrained QP (projected Newton) over the action bounds, feedback K_t
   with the rows of clamped action dimensions zeroed;
4. forward pass: u = u_hat + alpha k + K (x - x_hat), clamped to the bounds, for all line-search step sizes alpha at
   once (one batched ``model.step`` call per time step); the best alpha with actual / expected improvement above
   ``min_improvement_ratio`` (and actual improvement > 0) is accepted, so the total reward never decreases.

Terminations reported by ``model.step`` are ignored: the horizon is fixed, every rollout runs T steps.
"""

import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from sb3_naf.dynamics.base import DynamicsModel


class ILQGResult(NamedTuple):
    """
    Outcome of :meth:`ILQG.solve`. ``states``/``actions`` are the best plan found (the initial plan, clamped to the
    bounds, when nothing improved it). ``k``, ``K``, ``Quu`` come from one more backward pass at that plan (with
    regularisation ``gains_mu``), so that they define the appendix's Eq. (2) controller around it:
    u_t ~ N(actions_t + k_t + K_t (x_t - states_t), -c Quu_t^{-1}).
    ``k`` is therefore the full (alpha = 1) feed-forward correction of a further iLQG step from the returned plan:
    about zero at convergence, not the step that produced the plan.
    """

    #: (T + 1, state_dim) nominal states x_hat_0..x_hat_T
    states: np.ndarray
    #: (T, m) nominal actions u_hat_t, within the model's bounds
    actions: np.ndarray
    #: (T, m) feed-forward term k_t of Eq. (2) at the returned plan (zeros when ``failed_backward``)
    k: np.ndarray
    #: (T, m, n) feedback gains K_t of Eq. (2), n = the model's tangent_dim (they act on model.state_difference(x, x_hat));
    #: rows of actions clamped by the box-QP are zero
    K: np.ndarray
    #: (T, m, m) regularised Q_uu,t - gains_mu I used for k, K; negative definite unless ``failed_backward``
    #: (then: the unregularised Q_uu of the last failed attempt, zeros for the time steps it did not reach)
    Quu: np.ndarray
    #: sum of the T step rewards of ``model.step`` plus the final reward r_T(x_T)
    total_reward: float
    #: (iterations + 1,) total reward of the nominal plan: entry 0 the initial plan, then one per iteration
    reward_history: np.ndarray
    #: number of iterations run (backward pass + line search; a rejected line search counts)
    iterations: int
    #: a convergence test passed (small improvement or small gradient)
    converged: bool
    #: the backward pass found no negative-definite Q_uu - mu I for mu <= mu_max, or could not run: the initial
    #: rollout or the derivatives along the plan are not finite (``message`` says which)
    failed_backward: bool
    #: the solver's regularisation at exit (can warm-start the next :meth:`ILQG.solve` call, e.g. in MPC)
    mu: float
    #: why the solver stopped
    message: str
    #: regularisation of the final backward pass that produced ``k``, ``K``, ``Quu``
    gains_mu: float = 0.0
    #: wall-clock seconds of the solve
    solve_time: float = 0.0


class _BackwardPass(NamedTuple):
    k: np.ndarray  # (T, m)
    K: np.ndarray  # (T, m, n)
    Quu_reg: np.ndarray  # (T, m, m)
    dV: np.ndarray  # (2,) expected improvement = alpha dV[0] + alpha^2 dV[1]


def _all_finite(derivs: tuple) -> bool:
    """Whether every array of a :meth:`ILQG._derivatives` tuple (f_x, f_u, reward expansion, r_T,x, r_T,xx) is finite."""
    fx, fu, exp, rTx, rTxx = derivs
    return all(np.all(np.isfinite(a)) for a in (fx, fu, *exp, rTx, rTxx))


def box_qp(
    H: np.ndarray,
    g: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    x0: np.ndarray,
    max_iter: int = 100,
    min_grad: float = 1e-8,
    min_rel_improve: float = 1e-8,
    step_dec: float = 0.6,
    min_step: float = 1e-22,
    armijo: float = 0.1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """
    Projected-Newton solver of min_x 1/2 x^T H x + g^T x s.t. lower <= x <= upper (Tassa et al. 2014, ``boxQP.m``),
    in cost form (H positive definite).

    :param H: (m, m) symmetric positive definite
    :param g: (m,)
    :param lower: (m,) may contain -inf
    :param upper: (m,) may contain +inf
    :param x0: (m,) warm start (clamped to the box)
    :return: x (m,), free (m,) bool mask of the dimensions not clamped at the solution, and the Cholesky factor
        (n_free, n_free) of H[free][:, free] (``None`` when it is not positive definite: the QP failed)
    """
    x = np.clip(x0, lower, upper)
    value = float(x @ g + 0.5 * x @ H @ x)
    for iteration in range(max_iter):
        grad = g + H @ x
        clamped = ((x <= lower) & (grad > 0)) | ((x >= upper) & (grad < 0))
        free = ~clamped
        if not free.any():
            break
        H_ff = H[np.ix_(free, free)]
        try:
            np.linalg.cholesky(H_ff)
        except np.linalg.LinAlgError:
            return x, free, None
        if np.linalg.norm(grad[free]) < min_grad:
            break
        # Newton step on the free dimensions, the clamped ones held fixed
        grad_clamped = g + H @ (x * clamped)
        search = np.zeros_like(x)
        search[free] = -np.linalg.solve(H_ff, grad_clamped[free]) - x[free]
        sdotg = float(search @ grad)
        if sdotg >= 0:  # no descent direction left (only at the solution, up to round-off)
            break
        # Armijo line search along the projected path
        step = 1.0
        x_new = np.clip(x + step * search, lower, upper)
        value_new = float(x_new @ g + 0.5 * x_new @ H @ x_new)
        while (value_new - value) / (step * sdotg) < armijo:
            step *= step_dec
            if step < min_step:
                break
            x_new = np.clip(x + step * search, lower, upper)
            value_new = float(x_new @ g + 0.5 * x_new @ H @ x_new)
        if step < min_step:
            break
        improvement = value - value_new
        x, value = x_new, value_new
        if iteration > 0 and improvement < min_rel_improve * abs(value):
            break
    # free set and factor at the returned point
    grad = g + H @ x
    free = ~(((x <= lower) & (grad > 0)) | ((x >= upper) & (grad < 0)))
    if not free.any():
        return x, free, np.zeros((0, 0))
    try:
        chol = np.linalg.cholesky(H[np.ix_(free, free)])
    except np.linalg.LinAlgError:
        return x, free, None
    return x, free, chol


class ILQG:
    """
    iLQG (Tassa et al. 2012) with box-constrained controls (Tassa et al. 2014) on a :class:`DynamicsModel`,
    maximising sum_{t<T} r(x_t, u_t) + r_T(x_T) (numpy, float64).

    :param model: dynamics, reward expansion and action bounds (``model.action_low/high``, env units)
    :param horizon: T, the number of actions
    :param max_iterations: default iteration limit of :meth:`solve`
    :param mu_init: initial Levenberg-Marquardt regularisation mu (subtracted from Q_uu: Q_uu - mu I)
    :param mu_factor: base factor Delta_0 of Tassa 2012's schedule: on increase Delta <- max(Delta_0, Delta Delta_0),
        mu <- max(mu_min, mu Delta); on decrease Delta <- min(1 / Delta_0, Delta / Delta_0), mu <- mu Delta (0 below
        mu_min)
    :param mu_min: smallest non-zero mu
    :param mu_max: above it the backward pass (or line search) gives up
    :param alphas: (B,) line-search step sizes, all rolled out in one batch
    :param tol_improvement: converged when an accepted improvement is below ``tol_improvement * max(1, |total reward|)``
    :param tol_gradient: converged when ``mean_t max_i |k_t,i| / (|u_t,i| + 1) < tol_gradient`` (with mu < 1e-5)
    :param min_improvement_ratio: a step is acceptable when actual / expected improvement exceeds this (and actual > 0)
    :param final_mu: regularisation of the final backward pass that gives the returned k, K, Quu (raised by the
        schedule while Q_uu - mu I is not negative definite); ``None``: the solver's mu at exit
    :param verbose: print one line per iteration
    """

    def __init__(
        self,
        model: DynamicsModel,
        horizon: int,
        max_iterations: int = 100,
        mu_init: float = 1.0,
        mu_factor: float = 1.6,
        mu_min: float = 1e-6,
        mu_max: float = 1e10,
        alphas: np.ndarray | None = None,
        tol_improvement: float = 1e-7,
        tol_gradient: float = 1e-4,
        min_improvement_ratio: float = 0.0,
        final_mu: float | None = 0.0,
        verbose: bool = False,
    ) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        if mu_factor <= 1.0:
            raise ValueError(f"mu_factor must be > 1, got {mu_factor}")
        self.model = model
        self.horizon = int(horizon)
        self.max_iterations = int(max_iterations)
        self.mu_init = float(mu_init)
        self.mu_factor = float(mu_factor)
        self.mu_min = float(mu_min)
        self.mu_max = float(mu_max)
        self.alphas = np.asarray(10 ** np.linspace(0, -3, 11) if alphas is None else alphas, dtype=np.float64)
        self.tol_improvement = float(tol_improvement)
        self.tol_gradient = float(tol_gradient)
        self.min_improvement_ratio = float(min_improvement_ratio)
        self.final_mu = final_mu
        self.verbose = verbose
        # deviations x - x_hat live in the model's tangent coordinates (model.state_difference), of size n
        n, m = int(getattr(model, "tangent_dim", model.state_dim)), model.action_dim
        low = getattr(model, "action_low", None)
        high = getattr(model, "action_high", None)
        self.action_low = np.full(m, -np.inf) if low is None else np.broadcast_to(np.asarray(low, np.float64), (m,))
        self.action_high = np.full(m, np.inf) if high is None else np.broadcast_to(np.asarray(high, np.float64), (m,))
        self._n, self._m = n, m

    # ----------------------------------------------------------------------------------------------------------------
    # regularisation schedule (Tassa et al. 2012, Sec. II-F)
    def _increase(self, mu: float, delta: float) -> tuple[float, float]:
        delta = max(self.mu_factor, delta * self.mu_factor)
        return max(self.mu_min, mu * delta), delta

    def _decrease(self, mu: float, delta: float) -> tuple[float, float]:
        delta = min(1.0 / self.mu_factor, delta / self.mu_factor)
        mu = mu * delta
        return (mu if mu > self.mu_min else 0.0), delta

    # ----------------------------------------------------------------------------------------------------------------
    def _rollout_open_loop(self, x0: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, float]:
        states, rewards, _ = self.model.rollout(x0[None], actions[None])
        total = float(np.sum(rewards[0])) + float(self.model.final_reward_expansion(states[0, -1])[0])
        return states[0].astype(np.float64), total

    def _derivatives(self, states: np.ndarray, actions: np.ndarray) -> tuple:
        fx, fu = self.model.linearize(states[:-1], actions)
        exp = self.model.reward_expansion(states[:-1], actions)
        _, rTx, rTxx = self.model.final_reward_expansion(states[-1])
        return (
            np.asarray(fx, np.float64),
            np.asarray(fu, np.float64),
            exp,
            np.asarray(rTx, np.float64),
            np.asarray(rTxx, np.float64),
        )

    def _backward(
        self, derivs: tuple, actions: np.ndarray, mu: float, k_warm: np.ndarray
    ) -> tuple[_BackwardPass | None, np.ndarray]:
        """
        Eq. (1) of the appendix (Gauss-Newton), from t = T-1 down to 0, with Q_uu regularised to Q_uu - mu I for the
        gains. Returns ``(pass, Quu)`` with the unregularised Q_uu (T, m, m); ``pass`` is ``None`` when at some t
        Q_uu - mu I is not negative definite (or the box-QP fails; Q_uu is then zero for the steps not reached).

        :param derivs: output of :meth:`_derivatives`
        :param actions: (T, m) nominal actions (for the bounds of the box-QP on k)
        :param mu: regularisation
        :param k_warm: (T, m) warm start of the box-QP
        """
        fx, fu, exp, Vx, Vxx = derivs
        T, m, n = self.horizon, self._m, self._n
        k = np.zeros((T, m))
        K = np.zeros((T, m, n))
        Quu_reg_all = np.zeros((T, m, m))
        quu_raw = np.zeros((T, m, m))  # unregularised Q_uu, reported when the pass fails
        dV = np.zeros(2)
        bounded = bool(np.isfinite(self.action_low).any() or np.isfinite(self.action_high).any())
        eye = np.eye(m)
        # V_{x,x T} = r_{x,x T}: last line of Eq. (1)
        for t in range(T - 1, -1, -1):
            A, B = fx[t], fu[t]
            # Eq. (1): Q_{xu,xu t} = r_{xu,xu t} + f_{xu t}^T V_{x,x t+1} f_{xu t};  Q_{xu t} = r_{xu t} + f_{xu t}^T V_{x t+1}
            Qx = exp.rx[t] + A.T @ Vx
            Qu = exp.ru[t] + B.T @ Vx
            VxxA = Vxx @ A
            Qxx = exp.rxx[t] + A.T @ VxxA
            Qux = exp.rux[t] + B.T @ VxxA
            Quu = exp.ruu[t] + B.T @ Vxx @ B
            Quu = 0.5 * (Quu + Quu.T)
            # Levenberg-Marquardt on Q_uu (reward form: subtract mu I to push it towards negative definite)
            Quu_reg = Quu - mu * eye
            # One reduction for the finiteness of all three (a NaN or inf anywhere makes the sum non-finite).
            if not np.isfinite(Quu_reg.sum() + Qu.sum() + Qux.sum()):
                quu_raw[t] = np.where(np.isfinite(Quu), Quu, 0.0)
                return None, quu_raw
            H = -Quu_reg  # cost-form Hessian, must be positive definite
            try:
                np.linalg.cholesky(H)
            except np.linalg.LinAlgError:
                quu_raw[t] = Quu
                return None, quu_raw
            # k_t = -Q_uu^{-1} Q_u, K_t = -Q_uu^{-1} Q_ux (appendix), i.e. H^{-1} Q_u and H^{-1} Q_ux
            gains = np.linalg.solve(H, np.concatenate([Qu[:, None], Qux], axis=1))
            k_t, K_t = gains[:, 0], gains[:, 1:]
            if bounded:
                lower = self.action_low - actions[t]
                upper = self.action_high - actions[t]
                if np.any(k_t < lower) or np.any(k_t > upper):
                    # Tassa 2014: box-QP max 1/2 k^T Quu k + Qu^T k over the bounds; no feedback on clamped dims
                    k_t, free, chol = box_qp(H, -Qu, lower, upper, k_warm[t])
                    if chol is None:
                        quu_raw[t] = Quu
                        return None, quu_raw
                    K_t = np.zeros((m, n))
                    if free.any():
                        K_t[free] = np.linalg.solve(H[np.ix_(free, free)], Qux[free])
            k[t], K[t], Quu_reg_all[t], quu_raw[t] = k_t, K_t, Quu_reg, Quu
            # expected improvement of the quadratic model: alpha k^T Q_u + alpha^2 / 2 k^T Q_uu k
            dV += np.array([k_t @ Qu, 0.5 * k_t @ Quu @ k_t])
            # value update of Tassa 2012 (Eq. 11), valid for any k, K; with mu = 0 and no clamping it equals
            # Eq. (1): V_x = Q_x - Q_ux^T Q_uu^{-1} Q_u, V_xx = Q_xx - Q_ux^T Q_uu^{-1} Q_ux
            Vx = Qx + K_t.T @ (Quu @ k_t) + K_t.T @ Qu + Qux.T @ k_t
            Vxx = Qxx + K_t.T @ Quu @ K_t + K_t.T @ Qux + Qux.T @ K_t
            Vxx = 0.5 * (Vxx + Vxx.T)
        return _BackwardPass(k, K, Quu_reg_all, dV), quu_raw

    def _forward(
        self, x0: np.ndarray, states: np.ndarray, actions: np.ndarray, k: np.ndarray, K: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Closed-loop rollouts u = u_hat + alpha k + K (x - x_hat), clamped, for every alpha in one batch.

        :return: states (B, T + 1, n), actions (B, T, m), total rewards (B,) (-inf where not finite)
        """
        alphas = self.alphas
        B, T = len(alphas), self.horizon
        X = np.empty((B, T + 1, self.model.state_dim))
        U = np.empty((B, T, self._m))
        rewards = np.zeros(B)
        X[:, 0] = x0
        for t in range(T):
            dx = self.model.state_difference(X[:, t], states[t])
            u = actions[t] + alphas[:, None] * k[t] + dx @ K[t].T
            U[:, t] = np.clip(u, self.action_low, self.action_high)
            X[:, t + 1] = self.model.transition(X[:, t], U[:, t])  # terminations ignored (fixed horizon)
        # The rewards of all B x T transitions in one call (a per-step call costs more than the kinematics it runs).
        flat = (B * T, self.model.state_dim)
        step_rewards = self.model.reward(X[:, :-1].reshape(flat), U.reshape(B * T, self._m), X[:, 1:].reshape(flat))
        rewards += np.asarray(step_rewards, np.float64).reshape(B, T).sum(axis=1)
        for b in range(B):
            if np.isfinite(rewards[b]) and np.all(np.isfinite(X[b])):
                rewards[b] += float(self.model.final_reward_expansion(X[b, -1])[0])
        rewards[~np.isfinite(rewards)] = -np.inf
        return X, U, rewards

    # ----------------------------------------------------------------------------------------------------------------
    def solve(
        self,
        x0: np.ndarray,
        u_init: np.ndarray,
        max_iterations: int | None = None,
        mu: float | None = None,
        compute_gains: bool = True,
    ) -> ILQGResult:
        """
        Optimise the actions from x0.

        :param x0: (state_dim,) initial state
        :param u_init: (T, m) initial actions (clamped to the bounds)
        :param max_iterations: iteration limit (default: the constructor's)
        :param mu: initial regularisation (default: ``mu_init``), e.g. the previous result's ``mu`` in MPC
        :param compute_gains: run the final backward pass at the returned plan for the Eq. (2) gains; MPC, which
            replans at every step and applies only the first action, skips it (half the derivative work per step)
            and gets the k, K, Quu of the last backward pass instead (around the plan before the last accepted step)
        :return: the best plan found and the Eq. (2) gains around it
        """
        start = time.perf_counter()
        T, n, m = self.horizon, self._n, self._m
        x0 = np.asarray(x0, np.float64).reshape(self.model.state_dim)
        u_init = np.asarray(u_init, np.float64)
        if u_init.shape != (T, m):
            raise ValueError(f"u_init must have shape {(T, m)}, got {u_init.shape}")
        max_iterations = self.max_iterations if max_iterations is None else int(max_iterations)
        mu = self.mu_init if mu is None else float(mu)
        delta = 1.0

        actions = np.clip(u_init, self.action_low, self.action_high)
        states, total = self._rollout_open_loop(x0, actions)
        zeros_k, zeros_K = np.zeros((T, m)), np.zeros((T, m, n))
        # A non-finite nominal rollout (a model returning NaN / inf) has no backward pass: report a failed one, so that
        # callers (MPCController's fallback) keep their last good plan rather than take this one, whose Q_uu is zero
        # (not negative definite: Eq. (2)'s sampler has no Cholesky factor of it).
        if not (np.isfinite(total) and np.all(np.isfinite(states))):
            return ILQGResult(
                states, actions, zeros_k, zeros_K, np.zeros((T, m, m)), total, np.array([total]), 0,
                False, True, mu, "backward pass failed: initial rollout is not finite", 0.0, time.perf_counter() - start,
            )  # fmt: skip
        history = [total]
        converged = failed_backward = False
        message = "maximum number of iterations reached"
        k_warm = zeros_k
        last_quu = np.zeros((T, m, m))
        derivs: tuple | None = self._derivatives(states, actions)
        bp: _BackwardPass | None = None
        iteration = 0
        while iteration < max_iterations:
            iteration += 1
            # backward pass, more regularisation until Q_uu - mu I is negative definite
            assert derivs is not None
            if not _all_finite(derivs):
                # no regularisation makes NaN / inf derivatives usable: fail now, not after ~60 backward passes
                failed_backward = True
                message = "backward pass failed: derivatives along the nominal trajectory are not finite"
                history.append(total)
                break
            while True:
                bp, quu_t = self._backward(derivs, actions, mu, k_warm)
                if bp is not None:
                    break
                last_quu = quu_t
                mu, delta = self._increase(mu, delta)
                if mu > self.mu_max:
                    break
            if bp is None:
                failed_backward = True
                message = f"backward pass failed: Q_uu - mu I not negative definite for mu <= mu_max = {self.mu_max:g}"
                history.append(total)
                break
            k_warm = bp.k
            # gradient test (Tassa 2012): relative size of the feed-forward step
            g_norm = float(np.mean(np.max(np.abs(bp.k) / (np.abs(actions) + 1.0), axis=1)))
            if g_norm < self.tol_gradient and mu < 1e-5:
                mu, delta = self._decrease(mu, delta)
                converged, message = True, f"gradient norm {g_norm:.3g} < tol_gradient"
                history.append(total)
                break
            # forward pass: line search over all alphas at once
            X, U, totals = self._forward(x0, states, actions, bp.k, bp.K)
            expected = self.alphas * bp.dV[0] + self.alphas**2 * bp.dV[1]
            actual = totals - total
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(expected > 0, actual / expected, np.sign(actual))
            ok = np.isfinite(totals) & (actual > 0) & (ratio > self.min_improvement_ratio)
            tol = self.tol_improvement * max(1.0, abs(total))
            if ok.any():
                best = int(np.argmax(np.where(ok, totals, -np.inf)))
                improvement = float(actual[best])
                states, actions, total = X[best], U[best], float(totals[best])
                history.append(total)
                mu, delta = self._decrease(mu, delta)
                if self.verbose:
                    print(f"iLQG {iteration:3d}: reward {total:.6g} (+{improvement:.3g}) alpha {self.alphas[best]:.3g}")
                derivs = None
                if improvement < tol:
                    converged, message = True, f"improvement {improvement:.3g} < tolerance {tol:.3g}"
                    break
                if iteration < max_iterations:  # derivatives at the new plan only if another iteration uses them
                    derivs = self._derivatives(states, actions)
            else:
                history.append(total)
                if expected[0] < tol:
                    converged, message = True, f"expected improvement {expected[0]:.3g} < tolerance {tol:.3g}"
                    break
                mu, delta = self._increase(mu, delta)
                if self.verbose:
                    print(f"iLQG {iteration:3d}: line search failed, mu -> {mu:.3g}")
                if mu > self.mu_max:
                    message = f"line search failed with mu > mu_max = {self.mu_max:g}"
                    break

        # Eq. (2) gains around the returned plan: one more backward pass at its nominal
        gains_mu = 0.0
        k, K, Quu = zeros_k, zeros_K, last_quu
        if not compute_gains and not failed_backward and bp is not None:
            k, K, Quu, gains_mu = bp.k, bp.K, bp.Quu_reg, mu
        elif not failed_backward:
            if derivs is None:
                derivs = self._derivatives(states, actions)
            gains_mu = mu if self.final_mu is None else float(self.final_mu)
            g_delta = 1.0
            finite = _all_finite(derivs)
            if not finite:  # no regularisation makes NaN / inf derivatives usable
                failed_backward = True
                message += "; final backward pass failed: derivatives are not finite"
            while finite:
                bp, quu_t = self._backward(derivs, actions, gains_mu, k_warm)
                if bp is not None:
                    k, K, Quu = bp.k, bp.K, bp.Quu_reg
                    break
                gains_mu, g_delta = self._increase(gains_mu, g_delta)
                if gains_mu > self.mu_max:
                    failed_backward = True
                    message += "; final backward pass failed"
                    Quu = quu_t
                    break
        return ILQGResult(
            states=states,
            actions=actions,
            k=k,
            K=K,
            Quu=Quu,
            total_reward=float(total),
            reward_history=np.asarray(history),
            iterations=iteration,
            converged=converged,
            failed_backward=failed_backward,
            mu=float(mu),
            message=message,
            gains_mu=float(gains_mu),
            solve_time=time.perf_counter() - start,
        )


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
        result: ILQGResult,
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
