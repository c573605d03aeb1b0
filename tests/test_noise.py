"""PrecisionOUNoise (NAF-P, appendix 1.2): statistics, guards, and how NAF feeds it the precision of each env."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise, VectorizedActionNoise

from sb3_naf import NAF, PrecisionOUNoise

N_SAMPLES = 20_000
# A fixed, strongly correlated, anisotropic precision (cond(P) ~ 30)
P_FIXED = np.array([[4.0, 1.5, 0.0], [1.5, 2.0, -0.6], [0.0, -0.6, 0.5]])


def innovations(noise: PrecisionOUNoise, n: int, precision: np.ndarray | None = None) -> np.ndarray:
    """Recover the innovations e_t = (x_{t+1} - (1 - theta dt) x_t) / sqrt(dt) from the public output."""
    outputs = []
    for _ in range(n + 1):
        if precision is not None:
            noise.set_precision(precision=precision)
        outputs.append(noise().astype(np.float64))
    x = np.array(outputs)
    return (x[1:] - (1 - noise.theta * noise.dt) * x[:-1]) / np.sqrt(noise.dt)


def test_innovation_covariance_follows_inverse_precision():
    sigma = 0.3
    noise = PrecisionOUNoise(3, sigma=sigma, theta=0.15, dt=1e-2, seed=0, dtype=np.float64)
    e = innovations(noise, N_SAMPLES, P_FIXED)
    cov = np.cov(e.T)
    expected = np.linalg.inv(P_FIXED)
    expected *= sigma**2 * 3 / np.trace(expected)  # the adaptive rule: mean variance sigma^2
    # Variances: standard error of a sample variance is var * sqrt(2 / N); allow 5 of them.
    var_tol = 5 * np.diag(expected) * np.sqrt(2 / N_SAMPLES)
    np.testing.assert_array_less(np.abs(np.diag(cov) - np.diag(expected)), var_tol)
    # Mean variance (the magnitude the rule promises) is sigma^2
    assert abs(np.trace(cov) / 3 - sigma**2) < 5 * sigma**2 * np.sqrt(2 / (3 * N_SAMPLES)) * 2
    # Correlations: standard error (1 - rho^2) / sqrt(N)
    corr, expected_corr = np.corrcoef(e.T), expected / np.sqrt(np.outer(np.diag(expected), np.diag(expected)))
    corr_tol = 5 * (1 - expected_corr**2) / np.sqrt(N_SAMPLES) + 1e-12
    assert np.all(np.abs(corr - expected_corr) <= corr_tol), (corr, expected_corr)
    assert noise.precision_used and noise.n_fallbacks == 0


def test_cholesky_and_precision_inputs_agree():
    chol = np.linalg.cholesky(P_FIXED)
    a = PrecisionOUNoise(3, seed=3, dtype=np.float64)
    b = PrecisionOUNoise(3, seed=3, dtype=np.float64)
    for _ in range(50):
        a.set_precision(precision=P_FIXED)
        b.set_precision(cholesky=chol)
        np.testing.assert_allclose(a(), b(), rtol=1e-10, atol=1e-12)


def test_scale_is_invariant_to_the_scale_of_p():
    """Scaling P by 1000 (a reward scale change) leaves the noise magnitude at sigma."""
    small = PrecisionOUNoise(3, sigma=0.2, seed=1, dtype=np.float64)
    large = PrecisionOUNoise(3, sigma=0.2, seed=1, dtype=np.float64)
    e_small = innovations(small, 2000, P_FIXED)
    e_large = innovations(large, 2000, 1000 * P_FIXED)
    np.testing.assert_allclose(e_small, e_large, rtol=1e-6)
    assert large.scale == pytest.approx(1000 * small.scale)


def test_smoothed_scale_keeps_state_dependence():
    """With a smoothed c, a state with a 4x steeper advantage gets half the noise std of the other."""
    noise = PrecisionOUNoise(1, sigma=0.3, scale_smoothing=1e-3, seed=0, dtype=np.float64)
    stds = {1.0: [], 4.0: []}
    for t in range(4000):
        p = 1.0 if t % 2 == 0 else 4.0
        noise.set_precision(precision=np.array([[p]]))
        noise()
        stds[p].append(noise.last_innovation_std)
    assert np.mean(stds[1.0][-100:]) / np.mean(stds[4.0][-100:]) == pytest.approx(2.0, rel=1e-3)
    # and the average variance stays at sigma^2
    mean_var = 0.5 * (np.mean(np.square(stds[1.0][-100:])) + np.mean(np.square(stds[4.0][-100:])))
    assert mean_var == pytest.approx(0.3**2, rel=0.05)


@pytest.mark.parametrize("theta, dt", [(0.15, 1e-2), (1.5, 0.1)])
def test_lag1_autocorrelation_matches_theta_dt(theta, dt):
    noise = PrecisionOUNoise(2, sigma=0.5, theta=theta, dt=dt, seed=2, dtype=np.float64)
    x = np.array([noise() for _ in range(N_SAMPLES + 2000)])[2000:]  # burn-in towards stationarity
    a = 1 - theta * dt
    # AR(1): lag-1 autocorrelation a; its estimate has standard error ~ sqrt((1 - a^2) / N_eff) with the
    # effective sample size of a strongly correlated series, N (1 - a) / (1 + a).
    n_eff = N_SAMPLES * (1 - a) / (1 + a)
    tol = 5 * np.sqrt((1 - a**2) / n_eff)
    for dim in range(2):
        series = x[:, dim] - x[:, dim].mean()
        rho = np.dot(series[1:], series[:-1]) / np.dot(series, series)
        assert abs(rho - a) < tol, (rho, a, tol)


def test_before_precision_start_it_is_plain_ou():
    noise = PrecisionOUNoise(3, sigma=0.4, precision_start=N_SAMPLES + 10, seed=5, dtype=np.float64)
    e = innovations(noise, N_SAMPLES, P_FIXED)  # a precision is set, but the warm-up is not over
    assert not noise.precision_used and not noise.precision_active
    cov = np.cov(e.T)
    tol = 5 * 0.4**2 * np.sqrt(2 / N_SAMPLES)
    np.testing.assert_array_less(np.abs(cov - 0.4**2 * np.eye(3)), tol)
    # SB3's OU noise with the same parameters follows the same recursion: its innovations have the same law
    sb3 = OrnsteinUhlenbeckActionNoise(np.zeros(3), 0.4 * np.ones(3), theta=0.15, dt=1e-2)
    x = np.array([sb3() for _ in range(N_SAMPLES + 1)])
    e_sb3 = (x[1:] - (1 - 0.15 * 1e-2) * x[:-1]) / np.sqrt(1e-2)
    np.testing.assert_array_less(np.abs(np.cov(e_sb3.T) - cov), 2 * tol)


def test_switches_on_after_warmup():
    noise = PrecisionOUNoise(3, precision_start=10, seed=0)
    used = []
    for _ in range(20):
        noise.set_precision(precision=P_FIXED)
        noise()
        used.append(noise.precision_used)
    assert used == [False] * 10 + [True] * 10


@pytest.mark.parametrize(
    "bad",
    [
        np.full((3, 3), np.nan),
        np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]]),  # not positive definite
        np.diag([1e6, 1.0, 1e-6]),  # condition number 1e12
        np.diag([np.inf, 1.0, 1.0]),
    ],
)
def test_bad_precision_falls_back_without_nan(bad):
    noise = PrecisionOUNoise(3, sigma=0.3, seed=0)
    with pytest.warns(UserWarning, match="unusable precision"):
        for _ in range(5):
            noise.set_precision(precision=bad)
            value = noise()
            assert np.all(np.isfinite(value))
    assert noise.n_fallbacks == 5 and not noise.precision_used


def test_wrong_dimension_is_an_error():
    noise = PrecisionOUNoise(2)
    with pytest.raises(ValueError, match="does not match the action space"):
        noise.set_precision(precision=np.eye(3))
    with pytest.raises(ValueError, match="exactly one"):
        noise.set_precision()
    with pytest.raises(ValueError, match="sigma"):
        PrecisionOUNoise(2, sigma=0.0)


def test_reset_restores_initial_state():
    noise = PrecisionOUNoise(2, initial_noise=np.array([0.1, -0.2]), seed=0)
    for _ in range(10):
        noise()
    noise.reset()
    np.testing.assert_allclose(noise.noise_prev, [0.1, -0.2])


def _model(n_envs: int, seed: int = 0, **noise_kwargs) -> NAF:
    env = make_vec_env("Pendulum-v1", n_envs=n_envs, seed=seed)
    return NAF(
        "MlpPolicy",
        env,
        learning_starts=30,
        batch_size=32,
        gradient_steps=1,
        action_noise=PrecisionOUNoise(1, sigma=0.3, **noise_kwargs),
        policy_kwargs={"net_arch": [16, 16]},
        seed=seed,
    )


@pytest.mark.parametrize("n_envs", [1, 2])
def test_naf_hands_each_env_its_own_precision(n_envs, monkeypatch):
    model = _model(n_envs)
    model.learn(40)  # past learning_starts: the policy acts
    noises = model._precision_noises(model.action_noise)
    assert len(noises) == n_envs
    checked = []
    original = PrecisionOUNoise.set_precision

    def spy(self, precision=None, cholesky=None):
        env_idx = noises.index(self)
        obs = th.as_tensor(model._last_obs[env_idx : env_idx + 1], dtype=th.float32)
        with th.no_grad():
            expected = model.policy.precision(obs)[0].numpy()  # P of this env's current observation
        np.testing.assert_allclose(cholesky @ cholesky.T, expected, rtol=1e-5)
        checked.append(env_idx)
        original(self, precision=precision, cholesky=cholesky)

    monkeypatch.setattr(PrecisionOUNoise, "set_precision", spy)
    model.learn(10, reset_num_timesteps=False)
    assert sorted(checked) == sorted(list(range(n_envs)) * (10 // n_envs))  # 10 env steps in all


def test_naf_logs_exploration_and_keeps_plain_noises_working(tmp_path):
    from stable_baselines3.common.logger import configure

    model = _model(1)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(300, log_interval=1)
    values = model.logger.name_to_value
    text = (tmp_path / "progress.csv").read_text()
    for key in ("exploration/noise_std", "exploration/scale", "exploration/precision_active", "exploration/fallbacks"):
        assert key in text, key
    assert values is not None
    # plain SB3 noises: unchanged behaviour
    for noise in (
        NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)),
        OrnsteinUhlenbeckActionNoise(np.zeros(1), 0.1 * np.ones(1)),
    ):
        NAF("MlpPolicy", "Pendulum-v1", learning_starts=20, gradient_steps=1, action_noise=noise, seed=0).learn(40)


def test_seeded_runs_reproduce_and_envs_differ():
    # one after the other: creating a model re-seeds the global generators that the replay sampling uses
    a = _model(2, seed=3)
    a.learn(60)
    b = _model(2, seed=3)
    b.learn(60)
    na, nb = a._precision_noises(a.action_noise), b._precision_noises(b.action_noise)
    np.testing.assert_array_equal(np.array([n() for n in na]), np.array([n() for n in nb]))
    # each env has its own generator (VectorizedActionNoise deep-copies the state)
    draws = np.array([[n() for n in na] for _ in range(20)])
    assert not np.allclose(draws[:, 0], draws[:, 1])


def test_save_load_with_another_number_of_envs(tmp_path):
    model = _model(2, precision_start=0)
    model.learn(60)
    model.save(tmp_path / "naf_p")
    for n_envs in (1, 3):
        loaded = NAF.load(tmp_path / "naf_p", env=make_vec_env("Pendulum-v1", n_envs=n_envs))
        loaded.learn(30, reset_num_timesteps=False)
        noises = loaded._precision_noises(loaded.action_noise)
        assert len(noises) == n_envs
        assert isinstance(loaded.action_noise, (PrecisionOUNoise, VectorizedActionNoise))
        assert all(n.precision_used for n in noises)
