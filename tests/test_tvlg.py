"""TVLGModel and TrajectoryStore: the per-t fit recovers a known time-varying linear-Gaussian system (within its
standard errors), the NIW prior makes fits from fewer episodes than dimensions usable, unequal episode lengths are
masked exactly, the DynamicsModel view (step, linearize, reward expansion, imagination) is consistent with the fitted
arrays, and the store and the model save and load exactly."""

import copy
import warnings

import gymnasium as gym
import numpy as np
import pytest

from sb3_naf.common.trajectories import TrajectoryStore
from sb3_naf.control.ilqg import ILQG
from sb3_naf.dynamics.base import ImaginationStarts
from sb3_naf.dynamics.tvlg import TVLGModel, condition_gaussian, make_positive_definite

DX, DU = 3, 2


def random_system(rng: np.random.Generator, horizon: int, noise: float, time_varying: bool = True) -> dict[str, np.ndarray]:
    """
    x_{t+1} = A_t x_t + B_t u_t + c_t + w_t, w_t ~ N(0, Q_t) with random positive definite Q_t of scale ``noise``^2.

    :return: A (T, dx, dx), B (T, dx, du), c (T, dx), Q (T, dx, dx)
    """
    count = horizon if time_varying else 1
    A = 0.8 * np.eye(DX) + 0.2 * rng.standard_normal((count, DX, DX))
    B = rng.standard_normal((count, DX, DU))
    c = 0.5 * rng.standard_normal((count, DX))
    L = noise * (np.eye(DX) + 0.3 * rng.standard_normal((count, DX, DX)))
    Q = L @ np.swapaxes(L, 1, 2)
    if not time_varying:
        A, B, c, Q = (np.repeat(a, horizon, axis=0) for a in (A, B, c, Q))
    return {"A": A, "B": B, "c": c, "Q": Q}


def rollouts(system: dict[str, np.ndarray], n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n episodes under random N(0, I) actions from x_0 ~ N(0, I): observations (n, T + 1, dx), actions (n, T, du)."""
    horizon = len(system["A"])
    obs = np.zeros((n, horizon + 1, DX))
    act = rng.standard_normal((n, horizon, DU))
    obs[:, 0] = rng.standard_normal((n, DX))
    for t in range(horizon):
        chol = np.linalg.cholesky(system["Q"][t])
        noise = rng.standard_normal((n, DX)) @ chol.T
        obs[:, t + 1] = obs[:, t] @ system["A"][t].T + act[:, t] @ system["B"][t].T + system["c"][t] + noise
    return obs, act


def true_F(system: dict[str, np.ndarray]) -> np.ndarray:
    return np.concatenate([system["A"], system["B"]], axis=2)


def one_step_mse(model: TVLGModel, obs: np.ndarray, act: np.ndarray) -> float:
    """Mean squared error of the mean one-step prediction on every transition of held-out episodes."""
    n, horizon = act.shape[:2]
    states = model.states_from_observations(obs[:, :-1].reshape(-1, DX), np.tile(np.arange(horizon), n))
    predicted = model.transition(states, act.reshape(-1, DU))[:, :DX]
    return float(np.mean((predicted - obs[:, 1:].reshape(-1, DX)) ** 2))


def quadratic_reward(rng: np.random.Generator) -> tuple[float, np.ndarray, np.ndarray]:
    """A random r(z) = c + g^T z + 1/2 z^T H z on z = [x; u] (H symmetric, negative definite)."""
    p = DX + DU
    M = rng.standard_normal((p, p))
    return float(rng.standard_normal()), rng.standard_normal(p), -(M @ M.T) / p - 0.1 * np.eye(p)


@pytest.fixture(scope="module")
def fitted() -> tuple[TVLGModel, dict[str, np.ndarray], tuple[float, np.ndarray, np.ndarray], tuple[np.ndarray, ...]]:
    """
    A TVLG model with a quadratic reward fitted on 30 episodes of a time-varying system (T = 10): the model, the
    system, the reward's (c, g, H) and the data (observations, actions, rewards).
    """
    rng = np.random.default_rng(3)
    system = random_system(rng, 10, noise=0.05)
    obs, act = rollouts(system, 30, rng)
    c, g, H = quadratic_reward(rng)
    z = np.concatenate([obs[:, :-1], act], axis=2)
    rewards = c + z @ g + 0.5 * np.einsum("nti,ij,ntj->nt", z, H, z)
    model = TVLGModel(DX, DU, seed=0).fit(obs, act, rewards)
    return model, system, (c, g, H), (obs, act, rewards)


# ---------------------------------------------------------------------------------------------------------------------
# Fitting
def test_recovers_time_varying_system_within_standard_errors() -> None:
    rng = np.random.default_rng(0)
    horizon, n = 10, 200
    system = random_system(rng, horizon, noise=0.1)
    obs, act = rollouts(system, n, rng)
    model = TVLGModel(DX, DU, prior=None).fit(obs, act)
    assert model.F.shape == (horizon, DX, DX + DU) and model.f.shape == (horizon, DX)
    assert model.covariance.shape == (horizon, DX, DX) and model.horizon == horizon and model.n_fits == 1
    assert model.is_fitted and np.array_equal(model.counts, np.full(horizon, n))
    p = DX + DU
    for t in range(horizon):
        # Without a prior the fit at t is least squares with an intercept (the 1e-6 ridge is negligible here). Given
        # the design Z_t, F_hat[i, j] has variance Q_ii [(Z_c^T Z_c)^{-1}]_jj (Z_c: centred inputs) and f_hat_i has
        # Q_ii (1 / N + z_bar^T (Z_c^T Z_c)^{-1} z_bar). The biased residual covariance has mean Q (N - p - 1) / N and
        # entry variances about (Q_ii Q_jj + Q_ij^2) / N (Wishart). Five standard errors: a correct fit fails one of the
        # 10 x (15 + 3 + 9) checks with chance about 270 x 6e-7 (the seeds are fixed, so the test is deterministic).
        z = np.concatenate([obs[:, t], act[:, t]], axis=1)
        z_bar = z.mean(axis=0)
        inv = np.linalg.inv((z - z_bar).T @ (z - z_bar))
        q = system["Q"][t]
        se_F = np.sqrt(np.outer(np.diag(q), np.diag(inv)))
        se_f = np.sqrt(np.diag(q) * (1.0 / n + z_bar @ inv @ z_bar))
        se_cov = np.sqrt((np.outer(np.diag(q), np.diag(q)) + q**2) / n)
        assert np.all(np.abs(model.F[t] - true_F(system)[t]) < 5 * se_F), t
        assert np.all(np.abs(model.f[t] - system["c"][t]) < 5 * se_f), t
        assert np.all(np.abs(model.covariance[t] - q * (n - p - 1) / n) < 5 * se_cov), t
        np.linalg.cholesky(model.covariance[t])
    # x_0 ~ N(0, I): the empirical Gaussian of the first observations (+ ridge), to its standard errors.
    assert np.all(np.abs(model.x0_mean) < 5 / np.sqrt(n))
    assert np.all(np.abs(model.x0_covariance - np.eye(DX)) < 5 * np.sqrt(2 / n))


def test_global_prior_posterior_is_the_niw_formula() -> None:
    rng = np.random.default_rng(1)
    system = random_system(rng, 6, noise=0.1)
    obs, act = rollouts(system, 4, rng)
    strength = 2.0
    model = TVLGModel(DX, DU, prior="global", prior_strength=strength, ridge=1e-6).fit(obs, act)
    y = np.concatenate([obs[:, :-1], act, obs[:, 1:]], axis=2)  # (N, T, dy)
    pooled = y.reshape(-1, y.shape[2])
    mu0, sigma0 = pooled.mean(axis=0), np.cov(pooled.T, bias=True)
    n = len(y)
    for t in range(6):
        mu, s = y[:, t].mean(axis=0), np.cov(y[:, t].T, bias=True)
        d = mu - mu0
        # Sigma = (N S + Phi + N m / (N + m) d d^T) / (N + n0), Phi = n0 Sigma0, m = n0 = prior_strength
        sigma = (n * s + strength * sigma0 + n * strength / (n + strength) * np.outer(d, d)) / (n + strength)
        F, f, cov = condition_gaussian(mu, sigma, DX + DU, 1e-6, 1e-6)
        np.testing.assert_allclose(model.F[t], F, atol=1e-10)
        np.testing.assert_allclose(model.f[t], f, atol=1e-10)
        np.testing.assert_allclose(model.covariance[t], cov, atol=1e-10)


@pytest.mark.parametrize("prior", ["global", "gmm"])
def test_prior_fits_fewer_episodes_than_dimensions(prior: str) -> None:
    rng = np.random.default_rng(2)
    noise = 0.05
    system = random_system(rng, 20, noise=noise, time_varying=False)
    obs, act = rollouts(system, 3, rng)  # N = 3 < dx + du = 5
    test_obs, test_act = rollouts(system, 50, rng)
    model = TVLGModel(DX, DU, prior=prior, seed=0).fit(obs, act)
    with pytest.warns(UserWarning, match=r"TVLGModel\(prior=None\) fitted 20 of 20 time steps on at most"):
        plain = TVLGModel(DX, DU, prior=None).fit(obs, act)
    for m in (model, plain):
        assert np.all(np.isfinite(m.F)) and np.all(np.isfinite(m.f)) and np.all(np.isfinite(m.covariance))
        np.linalg.cholesky(m.covariance)
        np.testing.assert_allclose(m.covariance, np.swapaxes(m.covariance, 1, 2))
    mse, plain_mse = one_step_mse(model, test_obs, test_act), one_step_mse(plain, test_obs, test_act)
    noise_mse = np.trace(system["Q"][0]) / DX  # the best any predictor can do
    print(f"prior={prior}: one-step MSE {mse:.4f}, prior=None {plain_mse:.4f}, noise {noise_mse:.4f}")
    # Rank-deficient per-t fits extrapolate badly off the span of 3 points; the prior pools all 60 transitions of a
    # time-invariant system, so its per-t fit is close to the pooled one: within a few times the noise level.
    assert mse < 3 * noise_mse
    assert mse < 0.05 * plain_mse
    # F carries the pooled fit's structure: the mean error is a few noise levels (the prior holds 1 of 4 samples).
    error = np.abs(model.F - true_F(system))
    assert error.mean() < 0.05 and error.max() < 0.3, (error.mean(), error.max())
    assert np.abs(plain.F - true_F(system)).mean() > 3 * error.mean()


def test_gmm_prior_follows_the_regime_of_each_time_step() -> None:
    # Two regimes: for t < 10 x_{t+1} = A1 (x_t - c1) + B1 u_t + c1, after it A2, B2 around c2 (far apart). With three
    # episodes the global prior mixes both regimes; the mixture separates them in [x; u; x'] and at each t weights the
    # component of that t's points.
    rng = np.random.default_rng(1)
    horizon = 20
    regimes = [(0.7 * np.eye(DX) + 0.15 * rng.standard_normal((DX, DX)), rng.standard_normal((DX, DU))) for _ in range(2)]
    centres = [np.array([4.0, 0, 0]), np.array([-4.0, 0, 0])]

    def switching(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        obs, act = np.zeros((n, horizon + 1, DX)), rng.standard_normal((n, horizon, DU))
        obs[:, 0] = centres[0] + 0.5 * rng.standard_normal((n, DX))
        for t in range(horizon):
            (A, B), c = regimes[t // 10], centres[t // 10]
            obs[:, t + 1] = (obs[:, t] - c) @ A.T + act[:, t] @ B.T + c + 0.05 * rng.standard_normal((n, DX))
        return obs, act

    data_rng = np.random.default_rng(104)
    obs, act = switching(3, data_rng)
    test_obs, test_act = switching(100, data_rng)
    gmm = TVLGModel(DX, DU, prior="gmm", seed=0).fit(obs, act)
    glob = TVLGModel(DX, DU, prior="global").fit(obs, act)
    gmm_mse, global_mse = one_step_mse(gmm, test_obs, test_act), one_step_mse(glob, test_obs, test_act)
    print(f"switching system, one-step MSE: gmm prior {gmm_mse:.4f}, global prior {global_mse:.4f}")
    assert gmm_mse < 0.1 * global_mse
    np.linalg.cholesky(gmm.covariance)
    # Deterministic given the seed.
    again = TVLGModel(DX, DU, prior="gmm", seed=0).fit(obs, act)
    np.testing.assert_array_equal(again.F, gmm.F)


def test_unequal_lengths_mask_exactly_and_empty_steps_use_the_global_fit() -> None:
    rng = np.random.default_rng(4)
    horizon, n = 8, 40
    system = random_system(rng, horizon, noise=0.1)
    obs, act = rollouts(system, n, rng)
    lengths = rng.integers(1, 7, size=n)  # at most 6 transitions: t = 6, 7 have no data
    lengths[:10] = 6
    for i, length in enumerate(lengths):
        obs[i, length + 1 :] = np.nan
        act[i, length:] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        TVLGModel(DX, DU, prior=None).fit(obs, act)
    model = TVLGModel(DX, DU, prior=None).fit(obs, act, lengths=lengths)
    np.testing.assert_array_equal(model.counts, [(lengths > t).sum() for t in range(horizon)])
    for t in range(6):
        # The episodes valid at t are valid at every s <= t: fit them alone on their first t + 1 steps.
        keep = lengths > t
        alone = TVLGModel(DX, DU, prior=None).fit(obs[keep, : t + 2], act[keep, : t + 1])
        np.testing.assert_allclose(model.F[t], alone.F[t], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(model.f[t], alone.f[t], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(model.covariance[t], alone.covariance[t], rtol=1e-9, atol=1e-12)
    # t = 6, 7: the pooled linear fit over every valid transition.
    valid = np.arange(horizon)[None] < lengths[:, None]
    points = np.concatenate([obs[:, :-1], act, obs[:, 1:]], axis=2)[valid]
    mu, sigma = points.mean(axis=0), np.cov(points.T, bias=True)
    zz = sigma[: DX + DU, : DX + DU]
    zz = zz + 1e-6 * np.diag(np.diag(zz))  # the relative ridge (every input varies here)
    F = sigma[DX + DU :, : DX + DU] @ np.linalg.inv(zz)
    for t in (6, 7):
        np.testing.assert_allclose(model.F[t], F, atol=1e-9)
        np.testing.assert_allclose(model.f[t], mu[DX + DU :] - F @ mu[: DX + DU], atol=1e-9)
    np.testing.assert_allclose(model.global_F, F, atol=1e-9)
    # With the prior the padded fit is finite too.
    prior_fit = TVLGModel(DX, DU).fit(obs, act, lengths=lengths)
    assert np.all(np.isfinite(prior_fit.F)) and np.all(np.isfinite(prior_fit.covariance))


def test_fit_validates_shapes_and_needs_a_fit() -> None:
    model = TVLGModel(DX, DU)
    obs, act = np.zeros((4, 6, DX)), np.zeros((4, 5, DU))
    with pytest.raises(RuntimeError, match="fit"):
        model.step(np.zeros((1, DX + 1)), np.zeros((1, DU)))
    with pytest.raises(ValueError, match=r"\(N, T \+ 1, dx\)"):
        model.fit(obs[:, :5], act)
    with pytest.raises(ValueError, match=r"\(N, T, 2\)"):
        model.fit(obs, act[..., :1])
    with pytest.raises(ValueError, match=r"rewards of shape \(N, T\)"):
        model.fit(obs, act, rewards=np.zeros((4, 6)))
    with pytest.raises(ValueError, match="lengths"):
        model.fit(obs, act, lengths=np.array([1, 2, 3, 6]))
    with pytest.raises(ValueError, match="prior"):
        TVLGModel(DX, DU, prior="lqr")
    # A dynamics-only fit: transitions work, rewards need a reward model.
    model.fit(np.random.default_rng(0).standard_normal((4, 6, DX)), act)
    model.transition(np.zeros((1, DX + 1)), np.zeros((1, DU)))
    with pytest.raises(RuntimeError, match="reward"):
        model.step(np.zeros((1, DX + 1)), np.zeros((1, DU)))
    # One episode: the floor keeps the first-observation covariance positive definite.
    single = TVLGModel(DX, DU).fit(np.random.default_rng(1).standard_normal((1, 6, DX)), act[:1])
    np.linalg.cholesky(single.x0_covariance)
    np.linalg.cholesky(single.covariance)


def test_prior_none_warns_about_time_steps_with_too_few_episodes() -> None:
    """
    prior=None on N_t <= dx + du + 1 episodes: F_t is not determined by the data (N_t <= dx + du), or the fit is exact
    and Sigma_t is only the floor (N_t = dx + du + 1). Such a fit looks like any other (dx 6, du 2, N 2: F errors of
    5-90, by A), so it warns, naming the time steps and their episode counts.
    """
    rng = np.random.default_rng(20)
    dx, du, horizon = 6, 2, 10
    A = 0.5 * np.eye(dx) + 0.1 * rng.standard_normal((dx, dx))
    B = rng.standard_normal((dx, du))

    def episodes(n: int) -> tuple[np.ndarray, np.ndarray]:
        obs, act = np.zeros((n, horizon + 1, dx)), rng.standard_normal((n, horizon, du))
        obs[:, 0] = rng.standard_normal((n, dx))
        for t in range(horizon):
            obs[:, t + 1] = obs[:, t] @ A.T + act[:, t] @ B.T + 0.1 * rng.standard_normal((n, dx))
        return obs, act

    obs, act = episodes(2)
    with pytest.warns(UserWarning, match=r"prior=None.*10 of 10 time steps.*t=0\.\.9: 2\).*Use a prior"):
        plain = TVLGModel(dx, du, prior=None).fit(obs, act)
    assert np.abs(plain.F - np.concatenate([A, B], axis=1)).max() > 1  # what the warning is about
    # an exact fit through dx + du + 1 = 9 points: Sigma_t is about the floor (1e-6 in units of the variances of
    # x_{t+1}, plus what the ridge leaves), far below the true noise variance 1e-2
    obs9, act9 = episodes(9)
    with pytest.warns(UserWarning, match=r"t=0\.\.9: 9\)"):
        exact = TVLGModel(dx, du, prior=None).fit(obs9, act9)
    for t in range(horizon):
        std = np.sqrt(np.diag(np.cov(obs9[:, t + 1].T, bias=True)))
        eigenvalues = np.linalg.eigvalsh(exact.covariance[t] / np.outer(std, std))
        assert eigenvalues[0] == pytest.approx(1e-6, rel=1e-3) and np.linalg.eigvalsh(exact.covariance[t])[-1] < 1e-3, t
    # unequal lengths: one entry per run of equal counts; steps without data (the pooled fit) are not named
    with pytest.warns(UserWarning, match=r"9 of 10 time steps.*\(episodes per step: t=0\.\.2: 3, t=3\.\.6: 2, t=7\.\.8: 1\)"):
        TVLGModel(dx, du, prior=None).fit(*episodes(4), lengths=np.array([9, 7, 3, 0]))
    # a prior, or dx + du + 2 episodes: no warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        TVLGModel(dx, du).fit(obs, act)
        TVLGModel(dx, du, prior=None).fit(*episodes(10))


def test_make_positive_definite_floor_is_relative_to_the_matrix_scale() -> None:
    """The eigenvalue floor is floor x the largest |eigenvalue|: scaling the matrix scales the result (an absolute
    floor of 1e-6 would swamp a matrix of scale 1e-8 and leave one of scale 1e8 with a condition number of 1e14)."""
    rng = np.random.default_rng(21)
    Q, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    eig = np.array([-1e-3, 1e-9, 0.5, 2.0])  # one negative and one tiny eigenvalue: the floor is active
    A = Q @ np.diag(eig) @ Q.T
    base = make_positive_definite(A, 1e-6)
    ordinary = Q @ np.diag([0.1, 0.5, 1.0, 2.0]) @ Q.T
    for scale in (1e-8, 1e8):
        np.testing.assert_allclose(make_positive_definite(scale * A, 1e-6), scale * base, rtol=1e-9, atol=1e-12 * scale)
        # an ordinary matrix (eigenvalues above the floor) is only symmetrised
        np.testing.assert_array_equal(
            make_positive_definite(scale * ordinary, 1e-6), 0.5 * (scale * ordinary + (scale * ordinary).T)
        )
    # the smallest eigenvalue is lifted to 1e-6 x 2 (the largest |eigenvalue|), the others by the same shift
    np.testing.assert_allclose(np.linalg.eigvalsh(base), eig + 1e-3 + 2e-6, rtol=1e-9, atol=1e-15)
    # batched, with a scale given per matrix; the all-zero matrix stays positive definite (the absolute guard)
    batch = make_positive_definite(np.stack([A, np.zeros((4, 4))]), 1e-6, scale=np.array([2.0, 0.0]))
    np.testing.assert_allclose(batch[0], base, rtol=1e-12)
    np.linalg.cholesky(batch[1])


@pytest.mark.parametrize("prior", [None, "global"])
def test_fit_is_scale_free(prior: str | None) -> None:
    """
    Observations and actions in other units (x 1e-8, x 1e8) give the same F, f in those units and covariances
    scaled by the square, where the floors are active too (prior=None on N = 4 < dx + du episodes, a fixed start).
    """
    rng = np.random.default_rng(22)
    obs, act = rollouts(random_system(rng, 6, noise=0.05), 4, rng)
    obs[:, 0] = obs[0, 0]  # a fixed start: x0_covariance is the floor alone
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # prior=None on 4 episodes warns (tested above)
        reference = TVLGModel(DX, DU, prior=prior).fit(obs, act)
        for scale in (1e-8, 1e8):
            scaled = TVLGModel(DX, DU, prior=prior).fit(scale * obs, scale * act)
            np.testing.assert_allclose(scaled.F, reference.F, rtol=1e-6, atol=1e-9)
            np.testing.assert_allclose(scaled.f, scale * reference.f, rtol=1e-6, atol=1e-9 * scale)
            for name in ("covariance", "x0_covariance", "global_covariance"):
                got, want = getattr(scaled, name), scale**2 * getattr(reference, name)
                np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-9 * np.abs(want).max(), err_msg=name)


# ---------------------------------------------------------------------------------------------------------------------
# The DynamicsModel view
def test_step_and_linearize_follow_F_and_f(fitted) -> None:
    model = fitted[0]
    rng = np.random.default_rng(5)
    T = model.horizon
    times = np.array([0, 3, 9, 9, T, T + 5])
    obs, act = rng.standard_normal((len(times), DX)), rng.standard_normal((len(times), DU))
    obs[5], act[5] = obs[4], act[4]
    states = model.states_from_observations(obs, times)
    assert model.state_dim == DX + 1 and model.tangent_dim == DX and model.observation_dim == DX
    result = model.step(states, act)
    steps = np.minimum(times, T - 1)  # at or past the horizon: the last fitted step
    expected = np.einsum("bij,bj->bi", model.F[steps], np.concatenate([obs, act], axis=1)) + model.f[steps]
    np.testing.assert_allclose(result.next_states[:, :DX], expected, atol=1e-12)
    np.testing.assert_array_equal(result.next_states[:, DX], times + 1)
    np.testing.assert_array_equal(result.next_states[4, :DX], result.next_states[5, :DX])  # both clamp to T - 1
    assert not result.terminated.any()
    np.testing.assert_array_equal(model.transition(states, act), result.next_states)
    # Central differences of the (linear) step equal the Jacobians of linearize.
    A, B = model.linearize(states, act)
    eps = 1e-5
    for j in range(DX):
        d = np.zeros(DX + 1)
        d[j] = eps
        fd = (model.transition(states + d, act) - model.transition(states - d, act))[:, :DX] / (2 * eps)
        np.testing.assert_allclose(fd, A[:, :, j], atol=1e-8)
    for j in range(DU):
        d = np.zeros(DU)
        d[j] = eps
        fd = (model.transition(states, act + d) - model.transition(states, act - d))[:, :DX] / (2 * eps)
        np.testing.assert_allclose(fd, B[:, :, j], atol=1e-8)
    np.testing.assert_array_equal(A[2], model.F[9][:, :DX])
    # The time entry is no coordinate of the deviation.
    other = model.states_from_observations(obs, times + 4)
    np.testing.assert_array_equal(model.state_difference(states, other), np.zeros((len(times), DX)))
    np.testing.assert_allclose(model.state_difference(states + 1.0, other), np.ones((len(times), DX)))


def test_quadratic_reward_fit_and_its_exact_expansion(fitted) -> None:
    model, _, (c, g, H), _ = fitted
    # Exact data and a 1e-6 ridge on standardised features: the coefficients come back to about 1e-6.
    assert model.reward_fit_rmse is not None and model.reward_fit_rmse < 1e-4
    np.testing.assert_allclose(model.reward_H, H, atol=1e-4)
    np.testing.assert_allclose(model.reward_g, g, atol=1e-4)
    assert abs(model.reward_c - c) < 1e-4
    rng = np.random.default_rng(6)
    obs, act = rng.standard_normal((7, DX)), rng.standard_normal((7, DU))
    states = model.states_from_observations(obs, np.arange(7))
    z = np.concatenate([obs, act], axis=1)
    exact = c + z @ g + 0.5 * np.einsum("bi,ij,bj->b", z, H, z)
    np.testing.assert_allclose(model.step(states, act).rewards, exact, atol=1e-4)
    np.testing.assert_allclose(model.reward(states, act, model.transition(states, act)), exact, atol=1e-4)
    expansion = model.reward_expansion(states, act)
    grad = g + z @ H
    np.testing.assert_allclose(expansion.r, exact, atol=1e-4)
    np.testing.assert_allclose(expansion.rx, grad[:, :DX], atol=1e-4)
    np.testing.assert_allclose(expansion.ru, grad[:, DX:], atol=1e-4)
    np.testing.assert_allclose(expansion.rxx, np.broadcast_to(H[:DX, :DX], (7, DX, DX)), atol=1e-4)
    np.testing.assert_allclose(expansion.ruu, np.broadcast_to(H[DX:, DX:], (7, DU, DU)), atol=1e-4)
    np.testing.assert_allclose(expansion.rux, np.broadcast_to(H[DX:, :DX], (7, DU, DX)), atol=1e-4)


def test_reward_fn_expansion_by_finite_differences_matches_the_analytic_one(fitted) -> None:
    fit, _, _, (observations, actions, _) = fitted

    def reward_fn(obs: np.ndarray, act: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
        return -np.sum(next_obs**2, axis=1) - 0.1 * np.sum(act**2, axis=1) + np.sin(obs[:, 0]) * act[:, 1]

    model = TVLGModel(DX, DU, reward_fn=reward_fn).fit(observations, actions)  # the same dynamics as ``fit``
    np.testing.assert_array_equal(model.F, fit.F)
    rng = np.random.default_rng(7)
    times = np.array([0, 4, 9, 12])
    obs, act = rng.standard_normal((4, DX)), rng.standard_normal((4, DU))
    expansion = model.reward_expansion(model.states_from_observations(obs, times), act)
    z = np.concatenate([obs, act], axis=1)
    M, f = fit.F[np.minimum(times, 9)], fit.f[np.minimum(times, 9)]
    nxt = np.einsum("bij,bj->bi", M, z) + f
    # r(z) = -|M z + f|^2 - 0.1 |u|^2 + sin(x_0) u_1
    grad = -2 * np.einsum("bji,bj->bi", M, nxt)
    grad[:, DX:] -= 0.2 * act
    grad[:, 0] += np.cos(obs[:, 0]) * act[:, 1]
    grad[:, DX + 1] += np.sin(obs[:, 0])
    hess = -2 * np.einsum("bki,bkj->bij", M, M)
    hess[:, DX:, DX:] -= 0.2 * np.eye(DU)
    hess[:, 0, 0] -= np.sin(obs[:, 0]) * act[:, 1]
    hess[:, 0, DX + 1] += np.cos(obs[:, 0])
    hess[:, DX + 1, 0] += np.cos(obs[:, 0])
    np.testing.assert_allclose(expansion.r, reward_fn(obs, act, nxt), atol=1e-12)
    np.testing.assert_allclose(expansion.rx, grad[:, :DX], atol=1e-6)
    np.testing.assert_allclose(expansion.ru, grad[:, DX:], atol=1e-6)
    np.testing.assert_allclose(expansion.rxx, hess[:, :DX, :DX], atol=1e-5)
    np.testing.assert_allclose(expansion.ruu, hess[:, DX:, DX:], atol=1e-5)
    np.testing.assert_allclose(expansion.rux, hess[:, DX:, :DX], atol=1e-5)


def test_ilqg_plans_on_the_fitted_model(fitted) -> None:
    # Linear dynamics and a concave quadratic reward: iLQG's plan is the optimum, where the total reward of the model's
    # open-loop rollout has zero gradient in every action (checked by central differences).
    model = fitted[0]
    T = model.horizon
    x0 = model.states_from_observations(np.array([[0.5, -0.3, 0.2]]), [0])[0]
    result = ILQG(model, T).solve(x0, np.zeros((T, DU)))

    def total(actions: np.ndarray) -> float:
        return float(model.rollout(x0[None], actions[None])[1].sum())

    assert total(result.actions) > total(np.zeros((T, DU)))
    np.testing.assert_array_equal(result.states[:, DX], np.arange(T + 1))  # the time entry advances along the plan

    def gradient(actions: np.ndarray, eps: float = 1e-4) -> np.ndarray:
        grad = np.zeros((T, DU))
        for t in range(T):
            for j in range(DU):
                d = np.zeros((T, DU))
                d[t, j] = eps
                grad[t, j] = (total(actions + d) - total(actions - d)) / (2 * eps)
        return grad

    # iLQG stops at its own tolerances: the gradient left is a small fraction of the one at the start.
    ratio = np.abs(gradient(result.actions)).max() / np.abs(gradient(np.zeros((T, DU)))).max()
    print(f"iLQG on TVLG: gradient ratio {ratio:.1e}")
    assert ratio < 1e-4, ratio


# ---------------------------------------------------------------------------------------------------------------------
# Imagination
def policy(obs: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """A deterministic policy that depends on each rollout's index (so the indices must be passed right)."""
    return -0.3 * obs[:, :DU] + 0.1 * idx[:, None]


def test_imagination_stops_at_the_horizon_and_on_terminations(fitted) -> None:
    model = fitted[0]
    rng = np.random.default_rng(8)
    T = model.horizon
    times = np.array([T - 3, T - 1, T, 0, T + 2])
    starts = ImaginationStarts(rng.standard_normal((5, DX)), times)
    out = model.imagine(starts, policy, 6)
    assert out.observations.shape == (5, 6, DX) and out.actions.shape == (5, 6, DU) and out.rewards.shape == (5, 6)
    np.testing.assert_array_equal(out.valid.sum(axis=1), [3, 1, 0, 6, 0])
    assert not out.terminated.any()  # the horizon truncates, it never terminates
    for i in range(5):
        k = out.valid[i].sum()
        assert out.valid[i, :k].all()
        np.testing.assert_array_equal(out.observations[i, 1:k], out.next_observations[i, : max(k - 1, 0)])
    np.testing.assert_allclose(out.observations[:, 0][out.valid[:, 0]], starts.observations[out.valid[:, 0]])
    # Rewards of imagined steps: the reward model at (x, u, x').
    rows = out.valid
    steps = (times[:, None] + np.arange(6)[None])[rows]
    states = model.states_from_observations(out.observations[rows], steps)
    next_states = model.states_from_observations(out.next_observations[rows], steps + 1)
    np.testing.assert_allclose(out.rewards[rows], model.reward(states, out.actions[rows], next_states))

    # Predicted terminations stop a rollout after its first one.
    def termination_fn(obs: np.ndarray, act: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
        return next_obs[:, 0] > 0.3

    stopping = TVLGModel(DX, DU, termination_fn=termination_fn, seed=0).fit(*fitted[3])
    many = ImaginationStarts(rng.standard_normal((40, DX)), np.zeros(40, dtype=int))
    out = stopping.imagine(many, policy, T)
    assert out.terminated.any() and not out.terminated.all()
    for i in range(40):
        k = out.valid[i].sum()
        assert out.valid[i, :k].all()
        np.testing.assert_array_equal(out.terminated[i, :k], out.next_observations[i, :k, 0] > 0.3)
        assert k == T or out.terminated[i, k - 1]  # ran to the horizon, or stopped at its termination
        assert not out.terminated[i, : k - 1].any()


def test_imagination_noise_is_seeded_and_the_mean_without_it(fitted) -> None:
    model = fitted[0]
    rng = np.random.default_rng(9)
    starts = ImaginationStarts(rng.standard_normal((6, DX)), rng.integers(0, 5, size=6))
    model.seed(11)
    first = model.imagine(starts, policy, 4)
    model.seed(11)
    second = model.imagine(starts, policy, 4)
    model.seed(12)
    third = model.imagine(starts, policy, 4)
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)
    assert np.abs(first.next_observations - third.next_observations).max() > 1e-3
    # The noise has the fitted covariance's scale: x' - mean(x, u) ~ N(0, Sigma_t).
    first_states = model.states_from_observations(first.observations[:, 0], starts.time_steps)
    mean = model.transition(first_states, first.actions[:, 0])[:, :DX]
    residual = first.next_observations[:, 0] - mean
    assert 1e-4 < np.abs(residual).max() < 10 * np.sqrt(model.covariance.diagonal(axis1=1, axis2=2).max())
    # Without noise a rollout is the repeated mean step under the policy.
    model.imagination_noise = False
    try:
        out = model.imagine(starts, policy, 4)
    finally:
        model.imagination_noise = True
    states = model.states_from_observations(starts.observations, starts.time_steps)
    idx = np.arange(6)
    for k in range(4):
        np.testing.assert_allclose(out.observations[:, k], states[:, :DX], atol=1e-12)
        result = model.step(states, policy(states[:, :DX], idx))
        np.testing.assert_allclose(out.next_observations[:, k], result.next_states[:, :DX], atol=1e-12)
        np.testing.assert_allclose(out.rewards[:, k], result.rewards, atol=1e-12)
        states = result.next_states
    assert out.valid.all()


def anchored_starts(obs: np.ndarray, act: np.ndarray, times: np.ndarray, length: int) -> ImaginationStarts:
    """Starts at ``times`` of the episodes ``obs`` (n, T + 1, dx) / ``act`` (n, T, du), each with its recorded
    continuation of ``length`` steps (NaN past the episode's end), as ImaginationRolloutCallback supplies them."""
    n, horizon = act.shape[:2]
    reference_obs, reference_act = np.full((n, length + 1, DX), np.nan), np.full((n, length, DU), np.nan)
    for i, t in enumerate(times):
        steps = min(length, horizon - t)
        reference_obs[i, : steps + 1], reference_act[i, :steps] = obs[i, t : t + steps + 1], act[i, t : t + steps]
    return ImaginationStarts(
        obs[np.arange(n), times], times, reference_observations=reference_obs, reference_actions=reference_act
    )


def test_anchored_imagination_is_the_real_trajectory_plus_the_linear_deviation(fitted) -> None:
    """x_{t+k+1} = x^real_{t+k+1} + A_t (x - x^real_{t+k}) + B_t (u - u^real_{t+k}): on a model whose (A_t, B_t) are
    the true system's, the anchored rollout is the true system under the policy with the recorded noise (whatever the
    model's offsets f_t, which never enter), and a policy that replays the recorded actions gives the recorded
    trajectory back on any fit."""
    model, system = fitted[0], fitted[1]
    rng = np.random.default_rng(21)
    T, length = model.horizon, 4
    obs, act = rollouts(system, 5, rng)  # fresh episodes of the true system, with its noise
    noise = obs[:, 1:] - np.einsum("tij,ntj->nti", system["A"], obs[:, :-1])
    noise -= np.einsum("tij,ntj->nti", system["B"], act) + system["c"]
    times = np.array([0, 2, 5, T - 2, 3])
    starts = anchored_starts(obs, act, times, length)
    truth = copy.deepcopy(model)
    truth.anchored_imagination, truth.F = True, true_F(system)
    truth.f = truth.f + 5.0  # a wrong offset changes nothing
    assert truth.uses_reference_trajectory and not model.uses_reference_trajectory
    out = truth.imagine(starts, policy, length)
    np.testing.assert_array_equal(out.valid.sum(axis=1), [4, 4, 4, 2, 4])  # the horizon, 2 steps after T - 2
    for i, t in enumerate(times):
        x = obs[i, t]
        for k in range(out.valid[i].sum()):
            u = policy(x[None], np.array([i]))[0]
            np.testing.assert_allclose(out.actions[i, k], u, atol=1e-12)
            x = system["A"][t + k] @ x + system["B"][t + k] @ u + system["c"][t + k] + noise[i, t + k]
            np.testing.assert_allclose(out.next_observations[i, k], x, atol=1e-10)
    # Rewards: the reward model at (x, u, x'); no sample of Sigma_t is added (the recorded trajectory has the noise).
    rows = out.valid
    steps = (times[:, None] + np.arange(length)[None])[rows]
    states = truth.states_from_observations(out.observations[rows], steps)
    next_states = truth.states_from_observations(out.next_observations[rows], steps + 1)
    np.testing.assert_allclose(out.rewards[rows], truth.reward(states, out.actions[rows], next_states))
    truth.seed(99)
    for a, b in zip(truth.imagine(starts, policy, length), out, strict=True):
        np.testing.assert_array_equal(a, b)

    # Replaying the recorded actions: the recorded trajectory, on the fitted model too.
    fit = copy.deepcopy(model)
    fit.anchored_imagination = True

    calls = iter(range(length))  # imagine asks the policy once per step, for every running rollout

    def replay(x: np.ndarray, idx: np.ndarray) -> np.ndarray:
        return starts.reference_actions[idx, next(calls)]

    out = fit.imagine(starts, replay, length)
    np.testing.assert_array_equal(out.valid, truth.imagine(starts, policy, length).valid)
    rows = out.valid
    np.testing.assert_allclose(out.next_observations[rows], starts.reference_observations[:, 1:][rows], atol=1e-12)
    np.testing.assert_allclose(out.observations[rows], starts.reference_observations[:, :-1][rows], atol=1e-12)


def test_anchored_rollouts_stop_where_the_recorded_continuation_does(fitted, tmp_path) -> None:
    model = copy.deepcopy(fitted[0])
    model.anchored_imagination = True
    obs, act = fitted[3][0][:4], fitted[3][1][:4]
    starts = anchored_starts(obs, act, np.zeros(4, dtype=int), 5)
    starts.reference_observations[1, 3:] = np.nan  # x_{t+3} not recorded yet (an episode in progress)
    starts.reference_actions[2, 1] = np.nan  # a gap: nothing after it is anchored
    starts.reference_observations[3, 1] = np.nan
    out = model.imagine(starts, policy, 5)
    np.testing.assert_array_equal(out.valid.sum(axis=1), [5, 2, 1, 0])
    assert not out.terminated.any() and np.all(np.isfinite(out.next_observations[out.valid]))
    with pytest.raises(ValueError, match="reference_observations and reference_actions"):
        model.imagine(ImaginationStarts(obs[:, 0], np.zeros(4, dtype=int)), policy, 2)
    with pytest.raises(ValueError, match="needs references of 7 observations"):
        model.imagine(starts, policy, 6)
    model.save(tmp_path / "anchored.npz")  # the setting is saved with the model
    assert TVLGModel.load(tmp_path / "anchored.npz").uses_reference_trajectory


# ---------------------------------------------------------------------------------------------------------------------
# TrajectoryStore
def episode(rng: np.random.Generator, length: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return rng.standard_normal((length + 1, DX)), rng.standard_normal((length, DU)), rng.standard_normal(length)


def test_trajectory_store_ring_padding_clipping_and_state_dict(tmp_path) -> None:
    rng = np.random.default_rng(10)
    store = TrajectoryStore(capacity=3, horizon=5, observation_dim=DX, action_dim=DU)
    episodes = [episode(rng, length) for length in (2, 5, 7, 3)]
    for i, (obs, act, rew) in enumerate(episodes):
        store.add_episode(obs, act, rew, terminated=i % 2 == 0)
    assert len(store) == 3 and store.n_added == 4 and store.n_clipped == 1
    obs, act, rew, lengths = store.arrays()
    assert obs.shape == (3, 6, DX) and act.shape == (3, 5, DU) and rew.shape == (3, 5)
    np.testing.assert_array_equal(lengths, [5, 5, 3])  # oldest first: episodes 1, 2 (clipped to 5), 3
    np.testing.assert_array_equal(store.terminated, [False, False, False])  # episode 2's end was cut off
    np.testing.assert_array_equal(obs[1], episodes[2][0][:6])
    np.testing.assert_array_equal(act[1], episodes[2][1][:5])
    np.testing.assert_array_equal(obs[2, :4], episodes[3][0])
    assert np.isnan(obs[2, 4:]).all() and np.isnan(act[2, 3:]).all() and np.isnan(rew[2, 3:]).all()
    np.testing.assert_array_equal(rew[0], episodes[1][2])
    recent = store.recent(2)
    for a, b in zip(recent, (obs[1:], act[1:], rew[1:], lengths[1:]), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(store.recent(10)[3], lengths)
    with pytest.raises(ValueError, match="L >= 1"):
        store.add_episode(np.zeros((1, DX)), np.zeros((0, DU)), np.zeros(0), False)
    with pytest.raises(ValueError, match="observations"):
        store.add_episode(np.zeros((3, DX)), np.zeros((3, DU)), np.zeros(3), False)
    # Round trip through an .npz file; the copy keeps the ring position (the next add overwrites the same episode).
    np.savez(tmp_path / "store.npz", **store.state_dict())
    with np.load(tmp_path / "store.npz") as data:
        copy = TrajectoryStore.from_state_dict(dict(data))
    extra = episode(rng, 4)
    for s in (store, copy):
        s.add_episode(*extra, terminated=True)
    for a, b in zip(store.arrays(), copy.arrays(), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(store.terminated, copy.terminated)
    assert (copy.n_added, copy.n_clipped, len(copy)) == (5, 1, 3)
    np.testing.assert_array_equal(store.lengths, [5, 3, 4])
    # The new episode took the slot of a longer one (episode 1, 5 steps): nothing of that one is left past its end.
    assert np.isnan(store.arrays()[0][-1, 5:]).all() and np.isnan(store.arrays()[1][-1, 4:]).all()
    store.clear()
    assert len(store) == 0 and store.n_added == 0 and store.arrays()[0].shape == (0, 6, DX)


def test_fit_store_equals_fit_on_the_arrays() -> None:
    rng = np.random.default_rng(11)
    system = random_system(rng, 6, noise=0.1)
    obs, act = rollouts(system, 12, rng)
    store = TrajectoryStore(capacity=10, horizon=6, observation_dim=DX, action_dim=DU)
    for i in range(12):
        length = 6 - i % 3
        store.add_episode(obs[i, : length + 1], act[i, :length], rng.standard_normal(length), terminated=length < 6)
    from_store = TVLGModel(DX, DU).fit_store(store)
    direct = TVLGModel(DX, DU).fit(*store.arrays()[:3], lengths=store.arrays()[3])
    for name in ("F", "f", "covariance", "counts", "x0_mean", "x0_covariance", "reward_H"):
        np.testing.assert_array_equal(getattr(from_store, name), getattr(direct, name))
    assert from_store.reward_quadratic
    recent = TVLGModel(DX, DU).fit_store(store, recent=4)
    observations, actions, rewards, lengths = store.recent(4)
    np.testing.assert_array_equal(recent.F, TVLGModel(DX, DU).fit(observations, actions, rewards, lengths).F)
    with pytest.raises(ValueError, match="dimensions"):
        TVLGModel(DX + 1, DU).fit_store(store)


# ---------------------------------------------------------------------------------------------------------------------
# Persistence and construction
def test_disagreement_is_the_input_distance_at_each_time_step(fitted) -> None:
    model, _, _, (obs, act, _) = fitted
    # The fit's own inputs at t: sqrt(d^2 / p) with d^2 under the posterior of the inputs at t, about 1 on average.
    t = np.repeat(np.arange(10), 30)
    x, u = obs[:, :-1].transpose(1, 0, 2).reshape(-1, DX), act.transpose(1, 0, 2).reshape(-1, DU)
    distance = model.disagreement(model.states_from_observations(x, t), u)
    assert distance.shape == (300,) and np.all(distance >= 0)
    assert 0.7 < np.sqrt(np.mean(distance**2)) < 1.1
    # The formula, for one point: the posterior covariance of [x; u] at t = 4 (the NIW formula of the fit) inverted.
    z = np.concatenate([obs[:, 4], act[:, 4]], axis=1)
    mean, s_hat = z.mean(axis=0), np.cov(z.T, bias=True)
    pooled = np.concatenate([obs[:, :-1], act], axis=2).reshape(-1, DX + DU)
    mu0, sigma0 = pooled.mean(axis=0), np.cov(pooled.T, bias=True)
    n = 30.0
    posterior = (n * s_hat + sigma0 + n / (n + 1) * np.outer(mean - mu0, mean - mu0)) / (n + 1)
    query = mean + 3.0 * np.sqrt(np.diag(posterior))
    expected = np.sqrt((query - mean) @ np.linalg.solve(posterior, query - mean) / (DX + DU))
    state = model.states_from_observations(query[None, :DX], np.array([4]))
    np.testing.assert_allclose(model.disagreement(state, query[None, DX:]), [expected], rtol=1e-4)
    # Far from the data the distance grows with the offset; the same point at another t is measured there.
    far = model.disagreement(model.states_from_observations((mean[:DX] + 10.0)[None], np.array([4])), mean[None, DX:])
    assert far[0] > 3.0 * np.sqrt(np.mean(distance**2))


def test_an_observation_that_never_varies_gets_no_imagined_noise() -> None:
    """A fixed target in the observation (Reacher3FixedTarget-v0) stays fixed in sampled rollouts: the covariance
    floor is relative to each output's variance, not to the largest one."""
    rng = np.random.default_rng(7)
    system = random_system(rng, 8, noise=0.05)
    obs, act = rollouts(system, 12, rng)
    target = np.full((*obs.shape[:2], 1), 0.3)
    obs = np.concatenate([obs, target], axis=2)
    for prior in ("global", "gmm"):
        model = TVLGModel(DX + 1, DU, reward_fn=lambda o, a, n: -np.sum(n**2, axis=1), prior=prior, seed=0).fit(obs, act)
        starts = ImaginationStarts(obs[:5, 2], np.full(5, 2))
        imagined = model.imagine(starts, policy, 4)
        assert np.abs(imagined.next_observations[..., DX] - 0.3).max() < 1e-8, prior
        moving = imagined.next_observations[..., :DX] - model.imagine(starts, policy, 4).next_observations[..., :DX]
        assert np.abs(moving).max() > 1e-3, prior  # the varying outputs keep their noise


def test_the_disagreement_of_rollouts_is_measured_at_each_step_s_time_index(fitted) -> None:
    from sb3_naf.callbacks.imagination_guards import cut_by_disagreement, rollout_disagreement

    model = fitted[0]
    rng = np.random.default_rng(4)
    starts = ImaginationStarts(rng.standard_normal((6, DX)), np.array([0, 1, 2, 3, 7, 9]))
    rollouts = model.imagine(starts, policy, 3)
    spread = rollout_disagreement(rollouts, model, starts.time_steps)
    for i, k in zip(*np.nonzero(rollouts.valid), strict=True):
        state = model.states_from_observations(rollouts.observations[i, k][None], np.array([starts.time_steps[i] + k]))
        np.testing.assert_array_equal(spread[i, k], model.disagreement(state, rollouts.actions[i, k][None])[0])
    assert np.all(np.isnan(spread[~rollouts.valid])) and (~rollouts.valid).any()  # the starts at t = 9 end at T = 10
    bound = float(np.nanmedian(spread))
    cut, n_cut = cut_by_disagreement(rollouts, model, bound, starts.time_steps)
    beyond = np.cumsum(np.nan_to_num(spread) > bound, axis=1) > 0
    np.testing.assert_array_equal(cut.valid, rollouts.valid & ~beyond)
    assert n_cut == int((rollouts.valid & beyond).sum()) > 0


def test_save_load_reproduces_the_fit_exactly(fitted, tmp_path) -> None:
    model = fitted[0]
    model.seed(5)  # the seed is saved with the model
    path = tmp_path / "tvlg.npz"
    model.save(path)
    loaded = TVLGModel.load(path)
    names = ("F", "f", "covariance", "counts", "input_mean", "input_precision", "x0_mean", "x0_covariance", "global_F")
    for name in (*names, "reward_g", "reward_H"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(model, name))
    assert loaded.horizon == model.horizon and loaded.n_fits == model.n_fits and loaded.reward_c == model.reward_c
    assert loaded.prior == model.prior and loaded.user_seeded and loaded.reward_fit_rmse == model.reward_fit_rmse
    rng = np.random.default_rng(12)
    states = model.states_from_observations(rng.standard_normal((5, DX)), np.arange(5))
    actions = rng.standard_normal((5, DU))
    for a, b in zip(model.step(states, actions), loaded.step(states, actions), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(loaded.disagreement(states, actions), model.disagreement(states, actions))
    # Both restart their random numbers from the saved seed.
    starts = ImaginationStarts(rng.standard_normal((3, DX)), np.zeros(3, dtype=int))
    model.seed(5)
    expected = model.imagine(starts, policy, 3).next_observations
    np.testing.assert_array_equal(loaded.imagine(starts, policy, 3).next_observations, expected)

    # A reward_fn is not saved: load needs it again.
    def reward_fn(obs: np.ndarray, act: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
        return -np.sum(next_obs**2, axis=1)

    custom = TVLGModel(DX, DU, reward_fn=reward_fn, action_low=-np.ones(DU), action_high=np.ones(DU))
    custom.fit(*rollouts(random_system(rng, 4, 0.1), 5, rng))
    custom.save(tmp_path / "custom.npz")
    with pytest.raises(ValueError, match="reward_fn"):
        TVLGModel.load(tmp_path / "custom.npz")
    again = TVLGModel.load(tmp_path / "custom.npz", reward_fn=reward_fn)
    np.testing.assert_array_equal(again.action_high, np.ones(DU))
    states = again.states_from_observations(np.zeros((2, DX)), np.zeros(2))
    np.testing.assert_array_equal(again.step(states, np.ones((2, DU))).rewards, custom.step(states, np.ones((2, DU))).rewards)


def test_a_format_1_file_loads_and_its_disagreement_asks_for_a_refit(fitted, tmp_path) -> None:
    import json

    model = fitted[0]
    model.save(tmp_path / "new.npz")
    with np.load(tmp_path / "new.npz") as data:
        arrays = {name: data[name] for name in data.files if name not in ("input_mean", "input_precision")}
    state = json.loads(str(arrays.pop("state")))
    state["format"] = 1
    np.savez(tmp_path / "old.npz", state=np.array(json.dumps(state)), **arrays)
    old = TVLGModel.load(tmp_path / "old.npz")
    states = model.states_from_observations(np.zeros((2, DX)), np.arange(2))
    np.testing.assert_array_equal(
        old.step(states, np.ones((2, DU))).next_states, model.step(states, np.ones((2, DU))).next_states
    )
    with pytest.raises(RuntimeError, match="refit"):
        old.disagreement(states, np.ones((2, DU)))


def test_from_env_and_action_clipping() -> None:
    env = gym.make("Pendulum-v1")
    model = TVLGModel.from_env(env, seed=1)
    assert (model.observation_dim, model.action_dim, model.env_id) == (3, 1, "Pendulum-v1")
    np.testing.assert_array_equal(model.action_high, [2.0])
    env.close()
    assert model.user_seeded and not TVLGModel(DX, DU).user_seeded
    # Actions beyond the bounds act as the bounds (the env clips them).
    rng = np.random.default_rng(13)
    bounded = TVLGModel(DX, DU, action_low=-np.ones(DU), action_high=np.ones(DU), prior=None)
    bounded.fit(*rollouts(random_system(rng, 4, 0.1), 20, rng))
    states = bounded.states_from_observations(np.zeros((1, DX)), [1])
    np.testing.assert_array_equal(bounded.transition(states, [[5.0, -5.0]]), bounded.transition(states, [[1.0, -1.0]]))
