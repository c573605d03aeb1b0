"""
Analytic learning test: on a linear-quadratic regulator NAF's model class is exact.

For x' = A x + B u and reward -(x^T Q x + u^T R u), the optimal discounted Q-function is a quadratic form in
(x, u): its advantage is -(u + K x)^T H_uu (u + K x), exactly NAF's A(x, u) with a constant P, and the greedy
action is u*(x) = -K x with K from the discounted Riccati equation. So mu(x), unscaled to the env's action
units, must approach -K x.

Task: 1-D, A = B = Q = R = 1, gamma = 0.9 (K = 0.588), initial states uniform in [-1.5, 1.5], 20-step episodes
ended by truncation (bootstrapped), actions in [-2, 2] (|u*| <= 0.9 for |x| <= 1.5, inside the bounds).
Tolerance: mean |mu(x) - u*(x)| over a grid of x in [-1, 1] below 15% of the range of u* over that grid
(0.177); an untrained mu (= 0) is at 0.29. After 3000 steps seeds 0..9 give 0.014 .. 0.104 (seeds 0, 1, 2: 0.014,
0.038, 0.050), and the least-squares slope is within 12% of K.
The error fluctuates by a few hundredths from one thousand steps to the next (constant learning rate).
"""

import numpy as np
import pytest
from envs import LinearQuadraticEnv, discounted_lqr_gain
from stable_baselines3.common.noise import NormalActionNoise

from sb3_naf import NAF

A, B, Q, R = np.eye(1), np.eye(1), np.eye(1), np.eye(1)
GAMMA = 0.9
GRID = np.linspace(-1.0, 1.0, 41, dtype=np.float32).reshape(-1, 1)
RELATIVE_TOLERANCE = 0.15


def discounted_cost(gain, x0, a=A, b=B, q=Q, r=R, gamma=GAMMA, horizon: int = 300) -> float:
    """Discounted cost of the linear policy u = -gain x, by simulation (mean over the initial states x0)."""
    x, total = x0.copy(), 0.0
    for t in range(horizon):
        u = -x @ gain.T
        total += gamma**t * np.mean(np.sum(x @ q * x, axis=1) + np.sum(u @ r * u, axis=1))
        x = x @ a.T + u @ b.T
    return total


def test_riccati_gain_is_optimal():
    gain = discounted_lqr_gain(A, B, Q, R, GAMMA)
    assert gain.shape == (1, 1)
    x0 = np.linspace(-1.5, 1.5, 31).reshape(-1, 1)
    best = discounted_cost(gain, x0)
    for delta in (-0.2, -0.05, 0.05, 0.2):
        assert discounted_cost(gain + delta, x0) > best
    # 2-D: a double integrator, checked the same way
    a2, b2, q2, r2, gamma2 = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]]), np.eye(2), 0.1 * np.eye(1), 0.95
    gain2 = discounted_lqr_gain(a2, b2, q2, r2, gamma2)
    assert gain2.shape == (1, 2)
    x0 = np.random.default_rng(0).uniform(-1, 1, (64, 2))
    best = discounted_cost(gain2, x0, a2, b2, q2, r2, gamma2)
    for delta in ([0.3, 0.0], [-0.3, 0.0], [0.0, 0.3], [0.0, -0.3]):
        assert discounted_cost(gain2 + np.array([delta]), x0, a2, b2, q2, r2, gamma2) > best


def test_riccati_gain_matches_scalar_closed_form():
    # Scalar fixed point P = q + g a^2 P - (g a b P)^2 / (r + g b^2 P), solved as a quadratic in P
    a, b, q, r, g = 1.2, 0.5, 2.0, 0.3, 0.95
    coeffs = [g * b**2, r * (1 - g * a**2) - q * g * b**2, -q * r]
    p = max(np.roots(coeffs).real)
    gain = discounted_lqr_gain(np.array([[a]]), np.array([[b]]), np.array([[q]]), np.array([[r]]), g)
    assert np.isclose(gain[0, 0], g * a * b * p / (r + g * b**2 * p), rtol=1e-8)


@pytest.mark.parametrize("seed", [0, 1, 2, *(pytest.param(seed, marks=pytest.mark.expensive) for seed in range(3, 10))])
def test_naf_learns_lqr_gain(seed):
    gain = discounted_lqr_gain(A, B, Q, R, GAMMA)
    optimal = -GRID @ gain.T.astype(np.float32)
    tolerance = RELATIVE_TOLERANCE * (optimal.max() - optimal.min())
    env = LinearQuadraticEnv(A, B, Q, R, action_bound=2.0, init_scale=1.5, horizon=20)
    assert np.all(np.abs(-np.linspace(-1.5, 1.5, 31) * gain[0, 0]) < env.action_space.high[0])
    model = NAF(
        "MlpPolicy",
        env,
        learning_rate=1e-3,
        learning_starts=200,
        batch_size=64,
        gradient_steps=2,
        gamma=GAMMA,
        tau=0.02,
        action_noise=NormalActionNoise(np.zeros(1), 0.3 * np.ones(1)),
        policy_kwargs={"net_arch": [32, 32]},
        seed=seed,
    )
    untrained, _ = model.predict(GRID, deterministic=True)
    assert np.abs(untrained - optimal).mean() > tolerance  # the test can fail
    model.learn(3000)
    actions, _ = model.predict(GRID, deterministic=True)
    error = np.abs(actions - optimal)
    assert error.mean() < tolerance, f"mean |mu(x) - u*(x)| = {error.mean():.3f} >= {tolerance:.3f}, K = {gain[0, 0]:.3f}"
    # The learned controller has the right sign and slope (a least-squares fit of u = -k x)
    slope = -float((GRID[:, 0] @ actions[:, 0]) / (GRID[:, 0] @ GRID[:, 0]))
    assert abs(slope - gain[0, 0]) < 0.2 * gain[0, 0]
