"""KL-constrained iLQG on time-varying linear-Gaussian dynamics (sb3_naf.control.kl_ilqg; Levine & Abbeel 2014)."""

import numpy as np
import pytest

from sb3_naf.control.ilqg import LinearGaussianController
from sb3_naf.control.kl_ilqg import (
    KLConstrainedILQG,
    controller_kl,
    expected_reward,
    initial_controller,
    linear_gaussian_forward,
)
from sb3_naf.dynamics.base import RewardExpansion


# --------------------------------------------------------------------------------------------------------------------
# helpers
def random_spd(rng: np.random.Generator, n: int, scale: float = 1.0) -> np.ndarray:
    a = rng.standard_normal((n, n))
    return scale * (a @ a.T / n + 0.5 * np.eye(n))


def random_system(rng: np.random.Generator, T: int, dx: int, du: int, noise: float = 0.05):
    """Random stable time-varying x_{t+1} ~ N(F_t [x; u] + f_t, Sigma_t), x_0 ~ N(m0, S0)."""
    A = rng.standard_normal((dx, dx))
    A *= 0.95 / np.max(np.abs(np.linalg.eigvals(A)))
    F = np.empty((T, dx, dx + du))
    for t in range(T):
        F[t, :, :dx] = A + 0.02 * rng.standard_normal((dx, dx))
        F[t, :, dx:] = 0.5 * rng.standard_normal((dx, du))
    f = 0.1 * rng.standard_normal((T, dx))
    cov = np.stack([random_spd(rng, dx, noise**2) for _ in range(T)])
    return F, f, cov, rng.standard_normal(dx), random_spd(rng, dx, 0.1)


def random_controller(rng: np.random.Generator, T: int, dx: int, du: int, scale: float = 1.0) -> LinearGaussianController:
    return LinearGaussianController(
        rng.standard_normal((T, dx)),
        rng.standard_normal((T, du)),
        0.3 * rng.standard_normal((T, du)),
        0.3 * scale * rng.standard_normal((T, du, dx)),
        np.stack([random_spd(rng, du, 0.5) for _ in range(T)]),
    )


class QuadraticReward:
    """r_t(z) = c_t + g_t^T z + 1/2 z^T H_t z in z = [x; u], H_t negative definite; its expansion is exact anywhere."""

    def __init__(self, rng: np.random.Generator, T: int, dx: int, du: int) -> None:
        self.dx = dx
        self.H = -np.stack([random_spd(rng, dx + du) for _ in range(T)])
        self.g = rng.standard_normal((T, dx + du))
        self.c = rng.standard_normal(T)

    def value(self, t: int, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        z = np.concatenate([x, u], axis=-1)
        return self.c[t] + z @ self.g[t] + 0.5 * np.einsum("bi,ij,bj->b", z, self.H[t], z)

    def __call__(self, x: np.ndarray, u: np.ndarray) -> RewardExpansion:
        dx = self.dx
        z = np.concatenate([x, u], axis=1)
        grad = self.g + np.einsum("tij,tj->ti", self.H, z)
        r = self.c + np.einsum("ti,ti->t", self.g, z) + 0.5 * np.einsum("ti,tij,tj->t", z, self.H, z)
        return RewardExpansion(
            r, grad[:, :dx], grad[:, dx:], self.H[:, :dx, :dx], self.H[:, dx:, dx:], self.H[:, dx:, :dx].copy()
        )


def lqr_reward(Q: np.ndarray, R: np.ndarray):
    """Expansion of r = -x^T Q x - u^T R u."""

    def expansion(x: np.ndarray, u: np.ndarray) -> RewardExpansion:
        T, dx = x.shape
        du = u.shape[1]
        return RewardExpansion(
            -np.einsum("ti,ij,tj->t", x, Q, x) - np.einsum("ti,ij,tj->t", u, R, u),
            -2 * x @ Q,
            -2 * u @ R,
            np.broadcast_to(-2 * Q, (T, dx, dx)).copy(),
            np.broadcast_to(-2 * R, (T, du, du)).copy(),
            np.zeros((T, du, dx)),
        )

    return expansion


def rollouts(rng, F, f, cov, controller, x0_mean, x0_cov, n):
    """(n, T + 1, dx) states and (n, T, du) actions sampled from the linear-Gaussian system."""
    T, dx, _ = F.shape
    X = np.empty((n, T + 1, dx))
    U = np.empty((n, T, controller.u_hat.shape[1]))
    X[:, 0] = x0_mean + rng.standard_normal((n, dx)) @ np.linalg.cholesky(x0_cov).T
    for t in range(T):
        U[:, t] = controller.sample(t, X[:, t], rng)
        noise = rng.standard_normal((n, dx)) @ np.linalg.cholesky(cov[t]).T
        X[:, t + 1] = np.concatenate([X[:, t], U[:, t]], axis=1) @ F[t].T + f[t] + noise
    return X, U


def gaussian_log_density(u: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    L = np.linalg.cholesky(cov)
    w = np.linalg.solve(L, (u - mean).T)
    return -0.5 * np.sum(w**2, axis=0) - np.sum(np.log(np.diag(L))) - 0.5 * len(cov) * np.log(2 * np.pi)


def nominal_expansion(F, f, cov, controller, x0_mean, x0_cov, reward):
    """The previous controller's mean trajectory and the reward expansion there (what ``step`` uses)."""
    nominal = linear_gaussian_forward(F, f, cov, controller, x0_mean, x0_cov)
    x_bar, u_bar = nominal.state_means[:-1], nominal.action_means
    return x_bar, u_bar, reward(x_bar, u_bar)


# --------------------------------------------------------------------------------------------------------------------
# closed forms against Monte-Carlo
def test_forward_matches_monte_carlo():
    rng = np.random.default_rng(0)
    T, dx, du, n = 6, 3, 2, 40_000
    F, f, cov, m0, S0 = random_system(rng, T, dx, du, noise=0.2)
    controller = random_controller(rng, T, dx, du)
    fw = linear_gaussian_forward(F, f, cov, controller, m0, S0)
    X, U = rollouts(rng, F, f, cov, controller, m0, S0, n)
    for t in range(T + 1):
        S = fw.state_covariances[t]
        se_mean = np.sqrt(np.diag(S) / n)
        np.testing.assert_array_less(np.abs(X[:, t].mean(0) - fw.state_means[t]), 5 * se_mean)
        # standard error of a sample covariance entry: sqrt((S_ii S_jj + S_ij^2) / n)
        se_cov = np.sqrt((np.outer(np.diag(S), np.diag(S)) + S**2) / n)
        np.testing.assert_array_less(np.abs(np.cov(X[:, t].T) - S), 5 * se_cov)
    for t in range(T):
        Z = np.concatenate([X[:, t], U[:, t]], axis=1)
        J = fw.joint_covariances[t]
        np.testing.assert_array_less(np.abs(U[:, t].mean(0) - fw.action_means[t]), 5 * np.sqrt(np.diag(J)[dx:] / n))
        se = np.sqrt((np.outer(np.diag(J), np.diag(J)) + J**2) / n)
        np.testing.assert_array_less(np.abs(np.cov(Z.T) - J), 5 * se)


def test_kl_and_expected_reward_match_monte_carlo():
    rng = np.random.default_rng(1)
    T, dx, du, n = 6, 3, 2, 40_000
    F, f, cov, m0, S0 = random_system(rng, T, dx, du, noise=0.2)
    new, old = random_controller(rng, T, dx, du), random_controller(rng, T, dx, du)
    reward = QuadraticReward(rng, T, dx, du)
    fw = linear_gaussian_forward(F, f, cov, new, m0, S0)
    kl = controller_kl(new, old, fw.state_means, fw.state_covariances)
    # expansion around arbitrary points: exact for the quadratic reward, so the offsets d of expected_reward matter
    x_ref, u_ref = rng.standard_normal((T, dx)), rng.standard_normal((T, du))
    closed_reward = expected_reward(reward(x_ref, u_ref), x_ref, u_ref, fw)

    X, U = rollouts(rng, F, f, cov, new, m0, S0, n)
    log_ratio = np.zeros(n)
    returns = np.zeros(n)
    for t in range(T):
        step = gaussian_log_density(U[:, t], new.mean(t, X[:, t]), new.cov[t]) - gaussian_log_density(
            U[:, t], old.mean(t, X[:, t]), old.cov[t]
        )
        assert abs(step.mean() - kl[t]) < 5 * step.std() / np.sqrt(n)
        log_ratio += step
        returns += reward.value(t, X[:, t], U[:, t])
    assert np.all(kl > 0)
    assert abs(log_ratio.mean() - kl.sum()) < 5 * log_ratio.std() / np.sqrt(n)
    assert abs(returns.mean() - closed_reward) < 5 * returns.std() / np.sqrt(n)
    # the KL of a controller with itself is zero, under any state distribution
    np.testing.assert_allclose(controller_kl(old, old, fw.state_means, fw.state_covariances), 0.0, atol=1e-10)


# --------------------------------------------------------------------------------------------------------------------
# the KL-constrained step
def _lagrangian(controller, previous, F, f, cov, m0, S0, expansion, x_bar, u_bar, eta):
    fw = linear_gaussian_forward(F, f, cov, controller, m0, S0)
    kl = controller_kl(controller, previous, fw.state_means, fw.state_covariances).sum()
    return expected_reward(expansion, x_bar, u_bar, fw) - eta * kl


@pytest.mark.parametrize("epsilon", [0.5, 2.0, 8.0])
def test_step_meets_kl_bound_and_improves(epsilon):
    rng = np.random.default_rng(2)
    T, dx, du = 20, 4, 2
    F, f, cov, m0, S0 = random_system(rng, T, dx, du)
    reward = QuadraticReward(rng, T, dx, du)
    previous = initial_controller(T, dx, du, variance=1.0)
    solver = KLConstrainedILQG(epsilon=epsilon)
    result = solver.step(F, f, cov, reward, previous, m0, S0)
    assert result.converged and not result.failed, result.message
    assert abs(result.kl - epsilon) <= 0.1 * epsilon
    assert result.n_eta_iterations <= 8
    # the diagnostics describe the returned controller
    new = result.controller
    fw = linear_gaussian_forward(F, f, cov, new, m0, S0)
    np.testing.assert_allclose(result.state_means, fw.state_means, atol=1e-9)
    np.testing.assert_allclose(result.state_covariances, fw.state_covariances, atol=1e-9)
    np.testing.assert_allclose(result.kl, controller_kl(new, previous, fw.state_means, fw.state_covariances).sum())
    np.testing.assert_allclose(new.x_hat, fw.state_means[:-1], atol=1e-9)  # around its own mean trajectory
    np.testing.assert_allclose(new.u_hat, fw.action_means, atol=1e-9)
    x_bar, u_bar, expansion = nominal_expansion(F, f, cov, previous, m0, S0, reward)
    np.testing.assert_allclose(result.expected_reward, expected_reward(expansion, x_bar, u_bar, fw))
    # E_p[R] - eta KL >= E_pbar[R] (p_bar is feasible for the Lagrangian p maximises): improvement of at least eta KL
    assert result.expected_reward - result.previous_expected_reward >= result.eta * result.kl * (1 - 1e-6)
    assert result.expected_reward > result.previous_expected_reward
    # warm start: the same problem again needs one backward pass at the stored eta
    assert solver.eta == result.eta
    again = solver.step(F, f, cov, reward, previous, m0, S0)
    assert again.n_eta_iterations == 1 and again.converged
    assert solver.n_steps == 2 and solver.n_failures == 0 and solver.last_result is again


def test_step_maximises_the_lagrangian():
    """The returned controller maximises E_p[sum r] - eta KL(p || p_bar) at its eta: every perturbation lowers it."""
    rng = np.random.default_rng(3)
    T, dx, du = 10, 4, 2
    F, f, cov, m0, S0 = random_system(rng, T, dx, du)
    reward = QuadraticReward(rng, T, dx, du)
    previous = random_controller(rng, T, dx, du)
    result = KLConstrainedILQG(epsilon=1.0).step(F, f, cov, reward, previous, m0, S0)
    assert result.converged, result.message
    x_bar, u_bar, expansion = nominal_expansion(F, f, cov, previous, m0, S0, reward)
    args = (previous, F, f, cov, m0, S0, expansion, x_bar, u_bar, result.eta)
    new = result.controller
    best = _lagrangian(new, *args)
    for scale in (1e-1, 1e-2):
        for _ in range(10):
            chol = new.chol * (1 + scale * rng.standard_normal(new.chol.shape))
            perturbed = LinearGaussianController(
                new.x_hat,
                new.u_hat,
                new.k + scale * rng.standard_normal(new.k.shape),
                new.K + scale * rng.standard_normal(new.K.shape),
                np.tril(chol) @ np.swapaxes(np.tril(chol), -1, -2),
            )
            assert _lagrangian(perturbed, *args) < best


def _lqr_gains(A, B, Q, R, T):
    """Finite-horizon LQR for cost sum_{t<T} x^T Q x + u^T R u (no final cost): u_t = K_t x_t, K_{T-1} = 0."""
    P = np.zeros_like(Q)
    gains = np.empty((T, B.shape[1], A.shape[0]))
    for t in range(T - 1, -1, -1):
        gains[t] = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ (A + B @ gains[t])
    return gains


def _fit_tvlg(X, U, ridge=1e-6):
    """Per-t ridge regression x_{t+1} ~ F_t [x_t; u_t] + f_t, Sigma_t = residual covariance (+ 1e-8 I)."""
    n, _, dx = X.shape
    T, du = U.shape[1:]
    F, f, cov = np.empty((T, dx, dx + du)), np.empty((T, dx)), np.empty((T, dx, dx))
    for t in range(T):
        Z = np.concatenate([X[:, t], U[:, t], np.ones((n, 1))], axis=1)
        W = np.linalg.solve(Z.T @ Z + ridge * np.eye(Z.shape[1]), Z.T @ X[:, t + 1])
        F[t], f[t] = W[:-1].T, W[-1]
        residual = X[:, t + 1] - Z @ W
        cov[t] = residual.T @ residual / n + 1e-8 * np.eye(dx)
    return F, f, cov, X[:, 0].mean(0), np.cov(X[:, 0].T)


def test_learned_dynamics_converge_to_lqr():
    """
    Refit TVLG dynamics on rollouts of the current controller each iteration (its own noise excites the system) and
    take a KL step: the gains approach the finite-horizon LQR gains of the true system. K_{T-1} = 0 for LQR (no reward
    after the last action); it is checked in absolute terms, the others in relative Frobenius norm.
    """
    rng = np.random.default_rng(0)
    T, dx, du, n, sigma_w = 20, 4, 2, 200, 1e-3
    A = np.array([[1, 0.1, 0, 0], [0, 1, 0, 0.1], [0, 0, 1, 0.1], [0, 0, 0, 1.0]]) * 0.99
    A += 0.05 * rng.standard_normal((dx, dx))
    B = 0.3 * rng.standard_normal((dx, du))
    Q, R = np.eye(dx), 0.1 * np.eye(du)
    F_true = np.broadcast_to(np.concatenate([A, B], axis=1), (T, dx, dx + du))
    noise = np.broadcast_to(sigma_w**2 * np.eye(dx), (T, dx, dx))
    m0, S0 = np.array([1.0, -1.0, 0.5, 0.0]), 0.01 * np.eye(dx)
    K_star = _lqr_gains(A, B, Q, R, T)
    reward = lqr_reward(Q, R)

    controller = initial_controller(T, dx, du, variance=1.0)
    solver = KLConstrainedILQG(epsilon=2.0)
    history = []
    for _ in range(14):
        X, U = rollouts(rng, F_true, np.zeros((T, dx)), noise, controller, m0, S0, n)
        F, f, cov, x0_mean, x0_cov = _fit_tvlg(X, U)
        result = solver.step(F, f, cov, reward, controller, x0_mean, x0_cov)
        assert result.converged and not result.failed, result.message
        assert result.expected_reward > result.previous_expected_reward
        controller = result.controller
        history.append(result.n_eta_iterations)
    error = np.linalg.norm(controller.K - K_star, axis=(1, 2)) / np.linalg.norm(K_star, axis=(1, 2)).clip(1e-12)
    assert np.all(error[:-1] < 0.05), error
    assert np.linalg.norm(controller.K[-1]) < 0.05 * np.linalg.norm(K_star, axis=(1, 2)).max()
    assert solver.n_failures == 0 and max(history) <= 8, history
    # the exploration noise shrank (the KL steps trade entropy for reward)
    assert np.all(np.diagonal(controller.cov, axis1=1, axis2=2) < 0.05)


def test_inactive_constraint_at_eta_min():
    rng = np.random.default_rng(4)
    T, dx, du = 10, 4, 2
    F, f, cov, m0, S0 = random_system(rng, T, dx, du)
    reward = QuadraticReward(rng, T, dx, du)
    solver = KLConstrainedILQG(epsilon=1e5, eta_init=1e-2)
    result = solver.step(F, f, cov, reward, initial_controller(T, dx, du), m0, S0)
    assert result.converged and not result.failed and "inactive" in result.message
    assert result.eta == pytest.approx(solver.eta_min) and result.kl < 1e5


# --------------------------------------------------------------------------------------------------------------------
# non-PD Q_uu and failures
def _convex_in_u_problem(c: float = 1.0):
    """r = -0.01 |x|^2 + c/2 |u|^2: r_uu = c I is positive definite, Q~_uu = c I / eta - I + ... needs eta > ~c."""
    rng = np.random.default_rng(5)
    T, dx, du = 10, 4, 2
    F, f, cov, m0, S0 = random_system(rng, T, dx, du)

    def reward(x, u):
        return RewardExpansion(
            -0.01 * np.sum(x**2, 1) + 0.5 * c * np.sum(u**2, 1),
            -0.02 * x,
            c * u,
            np.broadcast_to(-0.02 * np.eye(dx), (T, dx, dx)).copy(),
            np.broadcast_to(c * np.eye(du), (T, du, du)).copy(),
            np.zeros((T, du, dx)),
        )

    return F, f, cov, m0, S0, reward, initial_controller(T, dx, du, variance=1.0)


def test_non_negative_definite_quu_raises_eta():
    F, f, cov, m0, S0, reward, previous = _convex_in_u_problem()
    solver = KLConstrainedILQG(epsilon=1.0, eta_init=1e-3)
    result = solver.step(F, f, cov, reward, previous, m0, S0)
    assert result.converged and not result.failed, result.message
    assert abs(result.kl - 1.0) <= 0.1
    assert result.eta > 0.5 and result.n_eta_iterations >= 4  # 1e-3 -> 1e-2 -> 1e-1 infeasible at least
    # the returned Gaussian is proper: -Q~_uu^{-1} positive definite
    assert np.all(np.linalg.eigvalsh(result.controller.cov) > 0)
    assert solver.n_failures == 0


def test_impossible_case_is_reported_and_counted():
    F, f, cov, m0, S0, reward, previous = _convex_in_u_problem()
    solver = KLConstrainedILQG(epsilon=1.0, eta_init=1e-3, eta_max=1e-1)
    result = solver.step(F, f, cov, reward, previous, m0, S0)
    assert result.failed and not result.converged
    assert "eta_max" in result.message
    assert result.controller is previous and result.kl == 0.0
    assert result.expected_reward == result.previous_expected_reward
    assert solver.n_failures == 1 and solver.n_steps == 1 and solver.eta == 1e-3
    solver.step(F, f, cov, reward, previous, m0, S0)
    assert solver.n_failures == 2 and solver.last_result is not None and solver.last_result.failed

    def broken(x, u):
        exp = reward(x, u)
        return exp._replace(ruu=np.full_like(exp.ruu, np.nan))

    bad = solver.step(F, f, cov, broken, previous, m0, S0)
    assert bad.failed and "non-finite" in bad.message and bad.controller is previous and solver.n_failures == 3
    bad = solver.step(np.full_like(F, np.nan), f, cov, reward, previous, m0, S0)
    assert bad.failed and "non-finite" in bad.message and solver.n_failures == 4


# --------------------------------------------------------------------------------------------------------------------
# step size, bounds, validation
def test_adjust_epsilon():
    solver = KLConstrainedILQG(epsilon=1.0, epsilon_min=0.05, epsilon_max=20.0)
    # actual improvement = predicted: the 1e-4 floor gives a large multiplier, clipped to 10
    assert solver.adjust_epsilon(previous_actual=-10.0, predicted_new=-5.0, actual_new=-5.0) == pytest.approx(10.0)
    # actual = predicted / 2: unchanged
    assert solver.adjust_epsilon(-10.0, -6.0, -8.0, previous_predicted=-10.0) == pytest.approx(10.0)
    # actual = predicted / 4 (predicted 4, actual 1): multiplier 4 / (2 * 3) = 2/3
    assert solver.adjust_epsilon(-10.0, -6.0, -9.0, previous_predicted=-10.0) == pytest.approx(20.0 / 3.0)
    # grows, clipped at epsilon_max
    assert solver.adjust_epsilon(-10.0, -5.0, -4.0) == pytest.approx(20.0)
    # the new controller is worse than the previous one: shrinks (predicted 5, actual -5: 5 / 20)
    assert solver.adjust_epsilon(-10.0, -5.0, -15.0) == pytest.approx(5.0)
    # a negative predicted improvement: multiplier clipped to 0.1
    assert solver.adjust_epsilon(-10.0, -12.0, -11.0) == pytest.approx(0.5)
    # clipped at epsilon_min
    assert solver.adjust_epsilon(-10.0, -12.0, -11.0) == pytest.approx(0.05)
    assert solver.epsilon == pytest.approx(0.05)
    with pytest.raises(ValueError, match="finite"):
        solver.adjust_epsilon(np.nan, 0.0, 0.0)


def test_action_bounds_only_clip_the_controller():
    rng = np.random.default_rng(6)
    T, dx, du = 5, 4, 2
    F, f, cov, m0, S0 = random_system(rng, T, dx, du)
    reward = QuadraticReward(rng, T, dx, du)
    previous = initial_controller(T, dx, du)
    free = KLConstrainedILQG(epsilon=1.0).step(F, f, cov, reward, previous, m0, S0)
    bounded = KLConstrainedILQG(epsilon=1.0, action_low=-0.01, action_high=0.01).step(F, f, cov, reward, previous, m0, S0)
    np.testing.assert_allclose(bounded.controller.K, free.controller.K)  # the optimisation ignores the bounds
    assert bounded.controller.clip and not free.controller.clip
    x = rng.standard_normal((100, dx)) * 10
    assert np.all(np.abs(bounded.controller.mean(0, x)) <= 0.01)
    assert np.all(np.abs(bounded.controller.sample(0, x, rng)) <= 0.01)
    assert initial_controller(T, dx, du, action_low=-1, action_high=1).clip


def test_validation():
    for kwargs in (
        {"epsilon": 0.0},
        {"epsilon": np.inf},
        {"eta_min": 0.0},
        {"eta_min": 1.0, "eta_max": 0.5},
        {"eta_init": 1e20},
        {"kl_tolerance": 1.0},
        {"max_eta_iterations": 0},
        {"epsilon": 1.0, "epsilon_min": 2.0},
        {"epsilon": 1.0, "epsilon_max": 0.5},
        {"action_low": 1.0, "action_high": 0.0},
    ):
        with pytest.raises(ValueError):
            KLConstrainedILQG(**kwargs)
    with pytest.raises(ValueError, match="variance"):
        initial_controller(3, 2, 1, variance=0.0)
    rng = np.random.default_rng(7)
    T, dx, du = 5, 3, 2
    F, f, cov, m0, S0 = random_system(rng, T, dx, du)
    reward = QuadraticReward(rng, T, dx, du)
    solver = KLConstrainedILQG()
    with pytest.raises(ValueError, match="inconsistent"):
        solver.step(F, f[:-1], cov, reward, initial_controller(T, dx, du), m0, S0)
    with pytest.raises(ValueError, match="does not match"):
        solver.step(F, f, cov, reward, initial_controller(T + 1, dx, du), m0, S0)
    with pytest.raises(ValueError, match="x0_mean"):
        solver.step(F, f, cov, reward, initial_controller(T, dx, du), m0[:-1], S0)
    with pytest.raises(ValueError, match="reward_expansion"):
        solver.step(
            F, f, cov, lambda x, u: reward(x, u)._replace(rx=np.zeros((T, dx + 1))), initial_controller(T, dx, du), m0, S0
        )
    assert solver.n_steps == 0 and solver.n_failures == 0  # malformed inputs raise and are not counted as steps
