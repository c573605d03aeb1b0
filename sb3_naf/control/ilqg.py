"""
iLQG trajectory optimisation (Tassa et al. 2012, 2014) over any :class:`~sb3_naf.dynamics.DynamicsModel`, in the
paper's reward convention (Gu et al. 2016, appendix 1.1): Q and V are sums of rewards, which are *maximised*, so a
well-posed Q_uu is negative definite.

One iteration (:meth:`ILQG._iterate`):

1. derivatives along the nominal trajectory (x_hat, u_hat): ``model.linearize`` (f_x, f_u),
   ``model.reward_expansion`` (r_x, r_u, r_xx, r_uu, r_ux) and ``model.final_reward_expansion`` at x_T;
2. backward pass of the appendix's Eq. (1), Gauss-Newton (no second derivatives of the dynamics), with
   Levenberg-Marquardt regularisation **on Q_uu**: the gains use Q_uu - mu I (reward form; Tassa 2012's
   ``regType = 1``); the pass is retried with a larger mu whenever Q_uu - mu I is not negative definite
   (:meth:`ILQG._backward`, :meth:`ILQG._regularised_backward`);
3. feed-forward k_t from Tassa 2014's box-constrained QP (projected Newton) over the action bounds, feedback K_t
   with the rows of clamped action dimensions zeroed;
4. forward pass: u = u_hat + alpha k + K (x - x_hat), clamped to the bounds, for all line-search step sizes alpha at
   once (one batched ``model.transition`` call per time step, one ``model.reward`` call for all steps); the best
   alpha with actual / expected improvement above ``min_improvement_ratio`` (and actual improvement > 0) is
   accepted, so the total reward never decreases (:meth:`ILQG._forward`, :meth:`ILQG._line_search`).

After the last iteration one more backward pass at the returned plan gives the Eq. (2) gains
(:meth:`ILQG._final_gains`).

Terminations reported by ``model.step`` are ignored: the horizon is fixed, every rollout runs T steps.
"""

import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from sb3_naf.control.boxqp import box_qp
from sb3_naf.control.linear_gaussian import LinearGaussianController
from sb3_naf.dynamics.base import DynamicsModel

# box_qp and LinearGaussianController live in sb3_naf.control.boxqp and sb3_naf.control.linear_gaussian; re-exported
# here, so that they are importable from this module too (and for pickles that name the controller's class)
__all__ = ["ILQG", "ILQGResult", "LinearGaussianController", "box_qp"]


class ILQGResult(NamedTuple):
    """
    Outcome of :meth:`ILQG.solve`. ``states``/``actions`` are the best plan found (the initial plan, clamped to the
    bounds, when nothing improved it). ``k``, ``K``, ``Quu`` come from one more backward pass at that plan (with
    regularisation ``gains_mu``; without ``compute_gains`` from the last backward pass of the iterations), so that
    they define the appendix's Eq. (2) controller around it: u_t ~ N(actions_t + k_t + K_t (x_t - states_t),
    -c Quu_t^{-1}). ``k`` is therefore the full (alpha = 1) feed-forward correction of a further iLQG step from the
    returned plan: about zero at convergence, not the step that produced the plan.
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
    """Gains and expected improvement of one successful :meth:`ILQG._backward`."""

    k: np.ndarray  # (T, m)
    K: np.ndarray  # (T, m, n)
    Quu_reg: np.ndarray  # (T, m, m)
    dV: np.ndarray  # (2,) expected improvement = alpha dV[0] + alpha^2 dV[1]


@dataclass
class _SolveState:
    """The iterate of :meth:`ILQG.solve`: the current plan, the regularisation schedule and the outcome so far."""

    #: (T + 1, state_dim) nominal states
    states: np.ndarray
    #: (T, m) nominal actions
    actions: np.ndarray
    #: total reward of the nominal plan
    total: float
    #: Levenberg-Marquardt regularisation
    mu: float
    #: factor Delta of Tassa 2012's schedule (:meth:`ILQG._increase`, :meth:`ILQG._decrease`)
    delta: float
    #: (T, m) warm start of the box-QP (the last backward pass's k)
    k_warm: np.ndarray
    #: (T, m, m) unregularised Q_uu of the last failed backward pass (reported when the solver fails)
    last_quu: np.ndarray
    #: total reward of the nominal plan, entry 0 the initial plan, then one per iteration
    history: list[float]
    #: :meth:`ILQG._derivatives` at the nominal plan; ``None`` once the plan changed and no iteration needs them
    derivs: tuple | None = None
    #: the last backward pass of the iterations (``None`` when it failed or none ran)
    bp: _BackwardPass | None = None
    #: iterations run
    iteration: int = 0
    converged: bool = False
    failed_backward: bool = False
    #: why the solver stopped
    message: str = "maximum number of iterations reached"


def _all_finite(derivs: tuple) -> bool:
    """Whether every array of a :meth:`ILQG._derivatives` tuple (f_x, f_u, reward expansion, r_T,x, r_T,xx) is finite."""
    fx, fu, exp, rTx, rTxx = derivs
    return all(np.all(np.isfinite(a)) for a in (fx, fu, *exp, rTx, rTxx))


class ILQG:
    """
    iLQG (Tassa et al. 2012) with box-constrained controls (Tassa et al. 2014) on a :class:`DynamicsModel`,
    maximising sum_{t<T} r(x_t, u_t) + r_T(x_T) (numpy, float64).

    Where a default comes from: [iLQG.m] the option of Tassa et al.'s MATLAB reference implementation (``iLQG.m``,
    released with Tassa 2014) named in brackets, or [sb3_naf] (our choice).

    :param model: dynamics, reward expansion and action bounds (``model.action_low/high``, env units)
    :param horizon: T, the number of actions
    :param max_iterations: default iteration limit of :meth:`solve` [sb3_naf; iLQG.m: maxIter = 500]
    :param mu_init: initial Levenberg-Marquardt regularisation mu (subtracted from Q_uu: Q_uu - mu I) [iLQG.m: lambda]
    :param mu_factor: base factor Delta_0 of Tassa 2012's schedule: on increase Delta <- max(Delta_0, Delta Delta_0),
        mu <- max(mu_min, mu Delta); on decrease Delta <- min(1 / Delta_0, Delta / Delta_0), mu <- mu Delta (0 below
        mu_min) [iLQG.m: lambdaFactor]
    :param mu_min: smallest non-zero mu [iLQG.m: lambdaMin]
    :param mu_max: above it the backward pass (or line search) gives up [iLQG.m: lambdaMax]
    :param alphas: (B,) line-search step sizes, all rolled out in one batch; ``None``: ``10 ** np.linspace(0, -3, 11)``
        [iLQG.m: Alpha]
    :param tol_improvement: converged when an accepted improvement is below ``tol_improvement * max(1, |total reward|)``
        [iLQG.m: tolFun]
    :param tol_gradient: converged when ``mean_t max_i |k_t,i| / (|u_t,i| + 1) < tol_gradient`` (with mu < 1e-5)
        [iLQG.m: tolGrad]
    :param min_improvement_ratio: a step is acceptable when actual / expected improvement exceeds this (and actual > 0)
        [iLQG.m: zMin]
    :param final_mu: regularisation of the final backward pass that gives the returned k, K, Quu (raised by the
        schedule while Q_uu - mu I is not negative definite); ``None``: the solver's mu at exit [sb3_naf: 0, the
        unregularised Q_uu for Eq. (2)'s covariance]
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
        """More regularisation: Delta <- max(Delta_0, Delta Delta_0), mu <- max(mu_min, mu Delta); returns (mu, Delta)."""
        delta = max(self.mu_factor, delta * self.mu_factor)
        return max(self.mu_min, mu * delta), delta

    def _decrease(self, mu: float, delta: float) -> tuple[float, float]:
        """Less regularisation: Delta <- min(1 / Delta_0, Delta / Delta_0), mu <- mu Delta (0 below mu_min)."""
        delta = min(1.0 / self.mu_factor, delta / self.mu_factor)
        mu = mu * delta
        return (mu if mu > self.mu_min else 0.0), delta

    # ----------------------------------------------------------------------------------------------------------------
    def _rollout_open_loop(self, x0: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, float]:
        """States (T + 1, state_dim) of ``actions`` (T, m) from x0 and their total reward (final reward included)."""
        states, rewards, _ = self.model.rollout(x0[None], actions[None])
        total = float(np.sum(rewards[0])) + float(self.model.final_reward_expansion(states[0, -1])[0])
        return states[0].astype(np.float64), total

    def _derivatives(self, states: np.ndarray, actions: np.ndarray) -> tuple:
        """(f_x (T, n, n), f_u (T, n, m), reward expansion, r_T,x (n,), r_T,xx (n, n)) along the plan (float64)."""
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
        Optimise the actions from x0: the initial rollout, then iterations of :meth:`_iterate` (backward pass, gradient
        test, line search) until a convergence test passes, the solver fails or ``max_iterations`` is reached, then
        the Eq. (2) gains around the returned plan (:meth:`_final_gains`).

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

        actions = np.clip(u_init, self.action_low, self.action_high)
        states, total = self._rollout_open_loop(x0, actions)
        # A non-finite nominal rollout (a model returning NaN / inf) has no backward pass: report a failed one, so that
        # callers (MPCController's fallback) keep their last good plan rather than take this one, whose Q_uu is zero
        # (not negative definite: Eq. (2)'s sampler has no Cholesky factor of it).
        if not (np.isfinite(total) and np.all(np.isfinite(states))):
            return ILQGResult(
                states, actions, np.zeros((T, m)), np.zeros((T, m, n)), np.zeros((T, m, m)), total, np.array([total]), 0,
                False, True, mu, "backward pass failed: initial rollout is not finite", 0.0, time.perf_counter() - start,
            )  # fmt: skip
        s = _SolveState(
            states, actions, total, mu, delta=1.0, k_warm=np.zeros((T, m)), last_quu=np.zeros((T, m, m)), history=[total]
        )
        s.derivs = self._derivatives(states, actions)
        while s.iteration < max_iterations:
            s.iteration += 1
            if self._iterate(x0, s, max_iterations):
                break
        k, K, Quu, gains_mu = self._final_gains(s, compute_gains)
        return ILQGResult(
            states=s.states,
            actions=s.actions,
            k=k,
            K=K,
            Quu=Quu,
            total_reward=float(s.total),
            reward_history=np.asarray(s.history),
            iterations=s.iteration,
            converged=s.converged,
            failed_backward=s.failed_backward,
            mu=float(s.mu),
            message=s.message,
            gains_mu=float(gains_mu),
            solve_time=time.perf_counter() - start,
        )

    def _iterate(self, x0: np.ndarray, s: _SolveState, max_iterations: int) -> bool:
        """
        One iteration from the plan in ``s`` (updated in place): the backward pass with more regularisation until it
        succeeds (:meth:`_regularised_backward`), the gradient test (Tassa 2012) and the line search
        (:meth:`_line_search`).

        :param x0: (state_dim,) initial state
        :param s: the solver's state, ``s.iteration`` already counting this iteration
        :param max_iterations: the iteration limit (no derivatives at a new plan in the last iteration)
        :return: whether the solver stops (converged or failed)
        """
        derivs = s.derivs
        assert derivs is not None
        if not _all_finite(derivs):
            # no regularisation makes NaN / inf derivatives usable: fail now, not after ~60 backward passes
            s.failed_backward = True
            s.message = "backward pass failed: derivatives along the nominal trajectory are not finite"
            s.history.append(s.total)
            return True
        s.bp = bp = self._regularised_backward(derivs, s)
        if bp is None:
            s.failed_backward = True
            s.message = f"backward pass failed: Q_uu - mu I not negative definite for mu <= mu_max = {self.mu_max:g}"
            s.history.append(s.total)
            return True
        s.k_warm = bp.k
        # gradient test (Tassa 2012): relative size of the feed-forward step
        g_norm = float(np.mean(np.max(np.abs(bp.k) / (np.abs(s.actions) + 1.0), axis=1)))
        if g_norm < self.tol_gradient and s.mu < 1e-5:
            s.mu, s.delta = self._decrease(s.mu, s.delta)
            s.converged, s.message = True, f"gradient norm {g_norm:.3g} < tol_gradient"
            s.history.append(s.total)
            return True
        return self._line_search(x0, s, bp, max_iterations)

    def _regularised_backward(self, derivs: tuple, s: _SolveState) -> _BackwardPass | None:
        """
        :meth:`_backward` at ``s.mu``, raising mu by the schedule (:meth:`_increase`) until Q_uu - mu I is negative
        definite at every t. Updates ``s.mu``, ``s.delta`` and, after each failed pass, ``s.last_quu``.

        :param derivs: output of :meth:`_derivatives` at the plan in ``s``
        :param s: the solver's state
        :return: the backward pass, ``None`` when mu exceeded ``mu_max``
        """
        while True:
            bp, quu_t = self._backward(derivs, s.actions, s.mu, s.k_warm)
            if bp is not None:
                return bp
            s.last_quu = quu_t
            s.mu, s.delta = self._increase(s.mu, s.delta)
            if s.mu > self.mu_max:
                return None

    def _line_search(self, x0: np.ndarray, s: _SolveState, bp: _BackwardPass, max_iterations: int) -> bool:
        """
        Forward passes for all step sizes at once (:meth:`_forward`); accept the best alpha with actual > 0 and
        actual / expected improvement above ``min_improvement_ratio`` (then decrease mu, and stop when the improvement
        is below ``tol_improvement * max(1, |total reward|)``), else keep the plan and increase mu (stop when the
        expected improvement is below that tolerance, or mu exceeds ``mu_max``). Updates ``s`` in place.

        :param x0: (state_dim,) initial state
        :param s: the solver's state
        :param bp: the backward pass at the plan in ``s``
        :param max_iterations: the iteration limit (no derivatives at a new plan in the last iteration)
        :return: whether the solver stops
        """
        X, U, totals = self._forward(x0, s.states, s.actions, bp.k, bp.K)
        expected = self.alphas * bp.dV[0] + self.alphas**2 * bp.dV[1]
        actual = totals - s.total
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(expected > 0, actual / expected, np.sign(actual))
        ok = np.isfinite(totals) & (actual > 0) & (ratio > self.min_improvement_ratio)
        tol = self.tol_improvement * max(1.0, abs(s.total))
        if not ok.any():
            s.history.append(s.total)
            if expected[0] < tol:
                s.converged, s.message = True, f"expected improvement {expected[0]:.3g} < tolerance {tol:.3g}"
                return True
            s.mu, s.delta = self._increase(s.mu, s.delta)
            if self.verbose:
                print(f"iLQG {s.iteration:3d}: line search failed, mu -> {s.mu:.3g}")
            if s.mu > self.mu_max:
                s.message = f"line search failed with mu > mu_max = {self.mu_max:g}"
                return True
            return False
        best = int(np.argmax(np.where(ok, totals, -np.inf)))
        improvement = float(actual[best])
        s.states, s.actions, s.total = X[best], U[best], float(totals[best])
        s.history.append(s.total)
        s.mu, s.delta = self._decrease(s.mu, s.delta)
        if self.verbose:
            print(f"iLQG {s.iteration:3d}: reward {s.total:.6g} (+{improvement:.3g}) alpha {self.alphas[best]:.3g}")
        s.derivs = None
        if improvement < tol:
            s.converged, s.message = True, f"improvement {improvement:.3g} < tolerance {tol:.3g}"
            return True
        if s.iteration < max_iterations:  # derivatives at the new plan only if another iteration uses them
            s.derivs = self._derivatives(s.states, s.actions)
        return False

    def _final_gains(self, s: _SolveState, compute_gains: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """
        The Eq. (2) gains around the returned plan: one more backward pass at its nominal, from regularisation
        ``final_mu`` (``None``: ``s.mu``) raised by the schedule until it succeeds. Without ``compute_gains`` (and
        after a successful last backward pass) the gains of that last pass. A failure is recorded in
        ``s.failed_backward`` and ``s.message``.

        :param s: the solver's state after the iterations
        :param compute_gains: see :meth:`solve`
        :return: k (T, m), K (T, m, n), Quu (T, m, m) and the regularisation they were computed with (zeros, the last
            failed pass's unregularised Q_uu and 0 when the solver failed)
        """
        if not compute_gains and not s.failed_backward and s.bp is not None:
            return s.bp.k, s.bp.K, s.bp.Quu_reg, s.mu
        k, K = np.zeros((self.horizon, self._m)), np.zeros((self.horizon, self._m, self._n))
        if s.failed_backward:
            return k, K, s.last_quu, 0.0
        if s.derivs is None:
            s.derivs = self._derivatives(s.states, s.actions)
        gains_mu = s.mu if self.final_mu is None else float(self.final_mu)
        g_delta = 1.0
        if not _all_finite(s.derivs):  # no regularisation makes NaN / inf derivatives usable
            s.failed_backward = True
            s.message += "; final backward pass failed: derivatives are not finite"
            return k, K, s.last_quu, gains_mu
        while True:
            bp, quu_t = self._backward(s.derivs, s.actions, gains_mu, s.k_warm)
            if bp is not None:
                return bp.k, bp.K, bp.Quu_reg, gains_mu
            gains_mu, g_delta = self._increase(gains_mu, g_delta)
            if gains_mu > self.mu_max:
                s.failed_backward = True
                s.message += "; final backward pass failed"
                return k, K, quu_t, gains_mu
