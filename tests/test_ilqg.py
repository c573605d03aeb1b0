"""
iLQG (appendix 1.1, Eq. 1) and the linear-Gaussian controller (Eq. 2) of :mod:`sb3_naf.control`, on small numpy
models written here: a linear-quadratic model (where one iLQG iteration must give the finite-horizon LQR solution),
a torque-limited pendulum swing-up (nonlinear, bounded controls) and a model whose reward is convex in u (the
backward pass must fail cleanly).
"""

import numpy as np
import pytest

from sb3_naf.control import ILQG, ILQGResult, LinearGaussianController
from sb3_naf.control.ilqg import box_qp
from sb3_naf.dynamics import DynamicsModel, RewardExpansion, StepResult


class LinearQuadraticModel(DynamicsModel):
    """
    x' = A x + B u + c, reward -1/2 (x^T Q x + u^T R u + 2 u^T S x) per step, -1/2 x_T^T Qf x_T at the end.
    """

    def __init__(self, A, B, c, Q, R, S, Qf, low=None, high=None):
        self.A, self.B, self.c, self.Q, self.R, self.S, self.Qf = A, B, c, Q, R, S, Qf
        self.state_dim, self.action_dim = B.shape
        self.tangent_dim = self.state_dim
        self.action_low = np.full(self.action_dim, -np.inf) if low is None else low
        self.action_high = np.full(self.action_dim, np.inf) if high is None else high
        self.step_batches: list[int] = []

    def _reward(self, x, u):
        return -0.5 * (
            np.einsum("bi,ij,bj->b", x, self.Q, x)
            + np.einsum("bi,ij,bj->b", u, self.R, u)
            + 2 * np.einsum("bi,ij,bj->b", u, self.S, x)
        )

    def step(self, states, actions):
        self.step_batches.append(len(states))
        next_states = states @ self.A.T + actions @ self.B.T + self.c
        return StepResult(next_states, self._reward(states, actions), np.zeros(len(states), dtype=bool))

    def linearize(self, states, actions):
        T = len(states)
        return np.broadcast_to(self.A, (T, *self.A.shape)).copy(), np.broadcast_to(self.B, (T, *self.B.shape)).copy()

    def reward_expansion(self, states, actions):
        T, n, m = len(states), self.state_dim, self.action_dim
        return RewardExpansion(
            r=self._reward(states, actions),
            rx=-(states @ self.Q + actions @ self.S),
            ru=-(actions @ self.R + states @ self.S.T),
            rxx=np.broadcast_to(-self.Q, (T, n, n)).copy(),
            ruu=np.broadcast_to(-self.R, (T, m, m)).copy(),
            rux=np.broadcast_to(-self.S, (T, m, n)).copy(),
        )

    def final_reward_expansion(self, state):
        return -0.5 * state @ self.Qf @ state, -self.Qf @ state, -self.Qf


def make_lq_model(n: int = 4, m: int = 2, seed: int = 0, **kwargs) -> LinearQuadraticModel:
    rng = np.random.default_rng(seed)
    A = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    c = 0.1 * rng.standard_normal(n)
    L = rng.standard_normal((n, n))
    Q = L @ L.T / n + 0.1 * np.eye(n)
    R = np.eye(m) * 0.5
    S = 0.05 * rng.standard_normal((m, n))
    Qf = 2 * Q
    return LinearQuadraticModel(A, B, c, Q, R, S, Qf, **kwargs)


def riccati(model: LinearQuadraticModel, T: int) -> tuple[np.ndarray, np.ndarray]:
    """Finite-horizon affine LQR in cost form: u_t = K_t x_t + kff_t minimises 1/2 sum (x'Qx + u'Ru + 2u'Sx) + 1/2 x'Qf x."""
    A, B, c, Q, R, S = model.A, model.B, model.c, model.Q, model.R, model.S
    P, p = model.Qf, np.zeros(model.state_dim)
    Ks, kffs = [], []
    for _ in range(T):
        Huu = R + B.T @ P @ B
        Hux = S + B.T @ P @ A
        hu = B.T @ (P @ c + p)
        K = -np.linalg.solve(Huu, Hux)
        kff = -np.linalg.solve(Huu, hu)
        # V_t(x) = 1/2 x' P x + p' x: substitute u = K x + kff
        p = A.T @ (P @ c + p) + K.T @ (Huu @ kff + hu) + Hux.T @ kff
        P = Q + A.T @ P @ A + K.T @ Huu @ K + K.T @ Hux + Hux.T @ K
        P = 0.5 * (P + P.T)
        Ks.append(K)
        kffs.append(kff)
    return np.array(Ks[::-1]), np.array(kffs[::-1])


def batch_lq_solution(model: LinearQuadraticModel, x0: np.ndarray, T: int) -> tuple[np.ndarray, np.ndarray]:
    """The optimal open-loop plan as one least-squares problem in the stacked actions (independent of Riccati)."""
    n, m = model.state_dim, model.action_dim
    # stacked states X = G U + h
    G = np.zeros(((T + 1) * n, T * m))
    h = np.zeros((T + 1) * n)
    h[:n] = x0
    for t in range(T):
        G[(t + 1) * n : (t + 2) * n] = model.A @ G[t * n : (t + 1) * n]
        G[(t + 1) * n : (t + 2) * n, t * m : (t + 1) * m] += model.B
        h[(t + 1) * n : (t + 2) * n] = model.A @ h[t * n : (t + 1) * n] + model.c
    # cost 1/2 z' W z, z = [X; U]
    N = (T + 1) * n + T * m
    W = np.zeros((N, N))
    for t in range(T):
        xs, us = slice(t * n, (t + 1) * n), slice((T + 1) * n + t * m, (T + 1) * n + (t + 1) * m)
        W[xs, xs] = model.Q
        W[us, us] = model.R
        W[us, xs] = model.S
        W[xs, us] = model.S.T
    W[T * n : (T + 1) * n, T * n : (T + 1) * n] = model.Qf
    E = np.vstack([G, np.eye(T * m)])
    e = np.concatenate([h, np.zeros(T * m)])
    U = -np.linalg.solve(E.T @ W @ E, E.T @ W @ e)
    return (G @ U + h).reshape(T + 1, n), U.reshape(T, m)


def test_one_iteration_equals_lqr():
    T = 20
    model = make_lq_model()
    rng = np.random.default_rng(1)
    x0 = rng.standard_normal(model.state_dim)
    u_init = 3.0 * rng.standard_normal((T, model.action_dim))  # arbitrary, far from optimal
    # mu_init = 0: with Q_uu regularisation the first step would otherwise be damped
    result = ILQG(model, T, mu_init=0.0).solve(x0, u_init, max_iterations=1)
    assert isinstance(result, ILQGResult)
    assert result.iterations == 1 and not result.failed_backward
    K_lqr, kff_lqr = riccati(model, T)
    states_ref, actions_ref = batch_lq_solution(model, x0, T)
    # the Riccati plan and the least-squares plan agree (checks the reference itself)
    x = x0.copy()
    for t in range(T):
        u = K_lqr[t] @ x + kff_lqr[t]
        np.testing.assert_allclose(u, actions_ref[t], atol=1e-8)
        x = model.A @ x + model.B @ u + model.c
    np.testing.assert_allclose(result.actions, actions_ref, atol=1e-6)
    np.testing.assert_allclose(result.states, states_ref, atol=1e-6)
    np.testing.assert_allclose(result.K, K_lqr, atol=1e-6)
    np.testing.assert_allclose(result.k, 0.0, atol=1e-6)  # nothing left to improve at the returned plan
    assert result.reward_history[1] > result.reward_history[0]
    # total reward of the plan: step rewards plus the final one
    r = model._reward(states_ref[:-1], actions_ref).sum() - 0.5 * states_ref[-1] @ model.Qf @ states_ref[-1]
    assert result.total_reward == pytest.approx(r, abs=1e-8)
    # Eq. (2) mean is the LQR policy anywhere
    controller = LinearGaussianController.from_result(result)
    xs = rng.standard_normal((5, model.state_dim))
    for t in (0, 7, T - 1):
        np.testing.assert_allclose(controller.mean(t, xs), xs @ K_lqr[t].T + kff_lqr[t], atol=1e-6)
    # one batched model.step call per time step in the line search (B = number of alphas)
    assert model.step_batches.count(11) == T


def test_converges_from_default_regularisation():
    T = 20
    model = make_lq_model(seed=3)
    x0 = np.ones(model.state_dim)
    result = ILQG(model, T).solve(x0, np.zeros((T, model.action_dim)))
    _, actions_ref = batch_lq_solution(model, x0, T)
    assert result.converged, result.message
    np.testing.assert_allclose(result.actions, actions_ref, atol=1e-4)
    assert np.all(np.diff(result.reward_history) >= 0)


class PendulumModel(DynamicsModel):
    """
    Torque-limited pendulum, theta = 0 upright: w' = w + dt (a sin(theta) + u), theta' = theta + dt w'.
    Reward -(1 - cos theta) - 0.05 w^2 - 0.005 u^2 per step, -10 (1 - cos theta_T) - 0.5 w_T^2 at the end.
    """

    state_dim = tangent_dim = 2
    action_dim = 1

    def __init__(self, a: float = 5.0, dt: float = 0.05, u_max: float = 2.0):
        self.a, self.dt = a, dt
        self.action_low, self.action_high = np.array([-u_max]), np.array([u_max])

    def step(self, states, actions):
        th, w = states[:, 0], states[:, 1]
        w2 = w + self.dt * (self.a * np.sin(th) + actions[:, 0])
        th2 = th + self.dt * w2
        r = -(1 - np.cos(th)) - 0.05 * w**2 - 0.005 * actions[:, 0] ** 2
        return StepResult(np.stack([th2, w2], 1), r, np.zeros(len(states), dtype=bool))

    def linearize(self, states, actions):
        T, dt, a = len(states), self.dt, self.a
        ca = a * np.cos(states[:, 0])
        A = np.zeros((T, 2, 2))
        A[:, 0, 0], A[:, 0, 1] = 1 + dt**2 * ca, dt
        A[:, 1, 0], A[:, 1, 1] = dt * ca, 1
        B = np.zeros((T, 2, 1))
        B[:, 0, 0], B[:, 1, 0] = dt**2, dt
        return A, B

    def reward_expansion(self, states, actions):
        T = len(states)
        th, w, u = states[:, 0], states[:, 1], actions[:, 0]
        rxx = np.zeros((T, 2, 2))
        rxx[:, 0, 0], rxx[:, 1, 1] = -np.cos(th), -0.1
        return RewardExpansion(
            r=-(1 - np.cos(th)) - 0.05 * w**2 - 0.005 * u**2,
            rx=np.stack([-np.sin(th), -0.1 * w], 1),
            ru=(-0.01 * u)[:, None],
            rxx=rxx,
            ruu=np.full((T, 1, 1), -0.01),
            rux=np.zeros((T, 1, 2)),
        )

    def final_reward_expansion(self, state):
        th, w = state
        return -10 * (1 - np.cos(th)) - 0.5 * w**2, np.array([-10 * np.sin(th), -w]), np.diag([-10 * np.cos(th), -1.0])


def test_pendulum_swing_up_monotone_and_bounded():
    T = 100
    model = PendulumModel()
    rng = np.random.default_rng(0)
    x0 = np.array([np.pi, 0.0])  # hanging down
    u_init = 0.1 * rng.standard_normal((T, 1))
    result = ILQG(model, T, max_iterations=60).solve(x0, u_init)
    assert not result.failed_backward, result.message
    history = result.reward_history
    assert len(history) == result.iterations + 1
    assert np.all(np.diff(history) >= 0), history
    assert history[-1] > history[0]
    assert result.total_reward == history[-1]
    assert np.all(result.actions >= -2.0) and np.all(result.actions <= 2.0)
    assert np.all(np.isfinite(result.K)) and np.all(np.isfinite(result.Quu))
    assert np.all(np.linalg.eigvalsh(result.Quu) < 0)
    # the returned states are the rollout of the returned actions
    states = model.rollout(x0[None], result.actions[None])[0]
    np.testing.assert_allclose(states[0], result.states, atol=1e-10)
    # it swings up (torque 2 < gravity 5: needs pumping), cos(theta_T) = 0.998 measured
    assert result.converged, result.message
    assert np.cos(result.states[-1, 0]) > 0.9


class ConvexInUModel(DynamicsModel):
    """x' = x + B u with a reward +1/2 rho |u|^2 - 1/2 |x|^2 that is convex in u (no maximum over u)."""

    state_dim = tangent_dim = 2
    action_dim = 1

    def __init__(self, rho: float = 1e3):
        self.rho = rho
        self.B = np.array([[1.0], [0.5]])
        self.action_low, self.action_high = np.full(1, -np.inf), np.full(1, np.inf)

    def _reward(self, x, u):
        return 0.5 * self.rho * np.sum(u**2, 1) - 0.5 * np.sum(x**2, 1)

    def step(self, states, actions):
        return StepResult(states + actions @ self.B.T, self._reward(states, actions), np.zeros(len(states), dtype=bool))

    def linearize(self, states, actions):
        T = len(states)
        return np.broadcast_to(np.eye(2), (T, 2, 2)).copy(), np.broadcast_to(self.B, (T, 2, 1)).copy()

    def reward_expansion(self, states, actions):
        T = len(states)
        return RewardExpansion(
            r=self._reward(states, actions),
            rx=-states,
            ru=self.rho * actions,
            rxx=np.broadcast_to(-np.eye(2), (T, 2, 2)).copy(),
            ruu=np.full((T, 1, 1), self.rho),
            rux=np.zeros((T, 1, 2)),
        )


def test_failed_backward_returns_initial_plan():
    T = 10
    model = ConvexInUModel()
    x0 = np.array([1.0, -1.0])
    u_init = np.linspace(-0.5, 0.5, T)[:, None]
    result = ILQG(model, T, mu_max=1e2).solve(x0, u_init)
    assert result.failed_backward and not result.converged
    assert "backward" in result.message
    np.testing.assert_array_equal(result.actions, u_init)
    states, rewards, _ = model.rollout(x0[None], u_init[None])
    np.testing.assert_allclose(result.states, states[0])
    assert result.total_reward == pytest.approx(rewards.sum())
    for array in (result.states, result.actions, result.k, result.K, result.Quu, result.reward_history):
        assert np.all(np.isfinite(array))
    np.testing.assert_array_equal(result.k, 0.0)
    assert result.mu > 1e2
    with pytest.raises(ValueError, match="backward pass failed"):
        LinearGaussianController.from_result(result)


def test_controller_mean_and_covariance():
    T = 20
    model = make_lq_model(seed=2)
    rng = np.random.default_rng(3)
    result = ILQG(model, T, mu_init=0.0).solve(rng.standard_normal(4), np.zeros((T, 2)), max_iterations=3)
    c = 0.5
    controller = LinearGaussianController.from_result(result, c=c)
    assert controller.horizon == T
    t = 6
    x = rng.standard_normal(4)
    expected_mean = result.actions[t] + result.k[t] + result.K[t] @ (x - result.states[t])  # Eq. (2)
    np.testing.assert_allclose(controller.mean(t, x), expected_mean, atol=1e-12)
    expected_cov = -c * np.linalg.inv(result.Quu[t])
    np.testing.assert_allclose(controller.covariance(t), expected_cov, atol=1e-12)
    np.testing.assert_allclose(controller.precision(t), -result.Quu[t] / c, atol=1e-9)
    samples = controller.sample(t, np.broadcast_to(x, (40_000, 4)), rng)
    np.testing.assert_allclose(samples.mean(0), expected_mean, atol=4 * np.sqrt(np.diag(expected_cov).max() / 40_000))
    emp_cov = np.cov(samples.T)
    assert np.linalg.norm(emp_cov - expected_cov) / np.linalg.norm(expected_cov) < 0.05
    # clipping
    clipped = LinearGaussianController.from_result(
        result, c=100.0, action_low=-0.1 * np.ones(2), action_high=0.1 * np.ones(2), clip=True
    )
    s = clipped.sample(t, np.broadcast_to(x, (100, 4)), rng)
    assert np.all(np.abs(s) <= 0.1)


def test_box_qp_kkt():
    rng = np.random.default_rng(0)
    for _ in range(20):
        L = rng.standard_normal((3, 3))
        H = L @ L.T + 0.1 * np.eye(3)
        g = 3 * rng.standard_normal(3)
        lower, upper = -np.ones(3), np.ones(3)
        x, free, chol = box_qp(H, g, lower, upper, np.zeros(3))
        assert chol is not None
        grad = g + H @ x
        assert np.all(x >= lower) and np.all(x <= upper)
        np.testing.assert_allclose(grad[free], 0.0, atol=1e-6)
        assert np.all(grad[~free & (x <= lower)] >= 0) and np.all(grad[~free & (x >= upper)] <= 0)
