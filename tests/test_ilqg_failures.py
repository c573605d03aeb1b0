"""
iLQG and MPC on a dynamics model that goes non-finite (a learned model diverging, a simulator blowing up): the solver
must report a failure instead of returning a plan with a zero Q_uu as if nothing happened, and MPC must count it, keep
the last good plan and never raise (with Eq. (2) noise on, a zero Q_uu has no Cholesky factor).
"""

import gymnasium as gym
import numpy as np
import pytest

from sb3_naf.control import ILQG, MPCController
from sb3_naf.dynamics import DynamicsModel, RewardExpansion, StepResult


class NaNBeyondModel(DynamicsModel):
    """
    x' = x + u (2-D state, 2-D action in [-1, 1]^2), reward -1/2 |x' - 1|^2 - 1/2 |u|^2, except that a next state
    with x'_0 > ``limit`` comes out NaN (``bad_value``), with a NaN reward: a model that breaks down past some state.
    ``get_state`` reads a :class:`PointEnv`, so :class:`MPCController` can drive it.
    """

    state_dim = tangent_dim = action_dim = 2

    def __init__(self, limit: float = 1.5, bad_value: float = np.nan) -> None:
        self.limit, self.bad_value = limit, bad_value
        self.action_low, self.action_high = -np.ones(2), np.ones(2)

    def step(self, states: np.ndarray, actions: np.ndarray) -> StepResult:
        next_states = states + actions
        rewards = -0.5 * np.sum((next_states - 1.0) ** 2, axis=1) - 0.5 * np.sum(actions**2, axis=1)
        bad = next_states[:, 0] > self.limit
        next_states[bad] = self.bad_value
        rewards[bad] = self.bad_value
        return StepResult(next_states, rewards, np.zeros(len(states), dtype=bool))

    def linearize(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        T = len(states)
        return np.tile(np.eye(2), (T, 1, 1)), np.tile(np.eye(2), (T, 1, 1))

    def reward_expansion(self, states: np.ndarray, actions: np.ndarray) -> RewardExpansion:
        T = len(states)
        nxt = states + actions
        return RewardExpansion(
            r=-0.5 * np.sum((nxt - 1.0) ** 2, axis=1) - 0.5 * np.sum(actions**2, axis=1),
            rx=-(nxt - 1.0),
            ru=-(nxt - 1.0) - actions,
            rxx=np.tile(-np.eye(2), (T, 1, 1)),
            ruu=np.tile(-2.0 * np.eye(2), (T, 1, 1)),
            rux=np.tile(-np.eye(2), (T, 1, 1)),
        )

    def get_state(self, env: "gym.Env | None" = None) -> np.ndarray:
        assert env is not None
        return np.array(env.unwrapped.state, dtype=np.float64)  # type: ignore[attr-defined]


class PointEnv(gym.Env):
    """The env :class:`NaNBeyondModel` reads its state from (MPC only needs ``unwrapped.state``)."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float64)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __init__(self) -> None:
        self.state = np.zeros(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = np.zeros(2)
        return self.state.copy(), {}

    def step(self, action):
        self.state = self.state + np.asarray(action, np.float64)
        return self.state.copy(), 0.0, False, False, {}


@pytest.mark.parametrize("bad_value", [np.nan, np.inf])
def test_ilqg_reports_a_non_finite_initial_rollout_as_a_failure(bad_value: float) -> None:
    """From x0 = (1, 0), the plan u = (1, 0) reaches x'_0 = 2 > 1.5 at once: the nominal rollout is not finite."""
    model = NaNBeyondModel(bad_value=bad_value)
    T = 4
    u_init = np.tile([1.0, 0.0], (T, 1))
    result = ILQG(model, T).solve(np.array([1.0, 0.0]), u_init)
    assert result.failed_backward and not result.converged
    assert "not finite" in result.message
    np.testing.assert_array_equal(result.actions, u_init)  # the plan it was given, untouched
    np.testing.assert_array_equal(result.k, 0.0)
    np.testing.assert_array_equal(result.K, 0.0)


def test_ilqg_reports_non_finite_derivatives_as_a_failure() -> None:
    """A finite rollout whose Jacobians are NaN (a model's autograd going wrong): a failure, found at once."""

    class NaNJacobianModel(NaNBeyondModel):
        def linearize(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            A, B = super().linearize(states, actions)
            A[-1, 0, 0] = np.nan
            return A, B

    model = NaNJacobianModel()
    T = 4
    u_init = np.zeros((T, 2))
    result = ILQG(model, T).solve(np.zeros(2), u_init)
    assert result.failed_backward and "not finite" in result.message
    np.testing.assert_array_equal(result.actions, u_init)
    assert np.all(np.isfinite(result.Quu))


def test_ilqg_reports_non_finite_derivatives_at_the_returned_plan() -> None:
    """Jacobians that are NaN only beyond x_0 = 0.3: the first step (from x = 0) is accepted and leaves that region,
    so the final backward pass for the Eq. (2) gains has NaN derivatives: reported as such, at once."""

    class NaNJacobianBeyondModel(NaNBeyondModel):
        def linearize(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            A, B = super().linearize(states, actions)
            A[states[:, 0] > 0.3] = np.nan
            return A, B

    model = NaNJacobianBeyondModel()
    T = 4
    result = ILQG(model, T, mu_init=0.0).solve(np.zeros(2), np.zeros((T, 2)), max_iterations=1)
    assert result.total_reward > result.reward_history[0] and np.any(result.states[:-1, 0] > 0.3)
    assert result.failed_backward and "derivatives are not finite" in result.message
    assert result.gains_mu == 0.0  # no regularisation schedule run on NaN derivatives


def test_ilqg_still_solves_when_only_the_line_search_hits_the_bad_region() -> None:
    """The full step of the first iteration would cross x_0 = 1.5 (NaN); the line search must reject those step sizes
    and accept a finite one, not report a failure."""
    model = NaNBeyondModel(limit=0.9)
    T = 3
    result = ILQG(model, T, mu_init=0.0).solve(np.zeros(2), np.zeros((T, 2)), max_iterations=5)
    assert not result.failed_backward, result.message
    assert np.all(np.isfinite(result.states)) and result.total_reward > result.reward_history[0]


@pytest.mark.parametrize("bad_value", [np.nan, np.inf])
def test_mpc_with_noise_survives_a_non_finite_model(bad_value: float) -> None:
    """MPC with Eq. (2) noise on, stochastic predict, from a state where every plan's rollout is NaN or inf: no
    exception, every step counted as a failure, the action is the (clipped) last good plan's first action."""
    env = PointEnv()
    env.reset()
    env.state = np.array([1.0, 0.0])
    model = NaNBeyondModel(bad_value=bad_value)
    mpc = MPCController(model, env, horizon=4, iterations=2, noise_scale=0.5, seed=0)  # type: ignore[arg-type]
    mpc.plans[0][:] = np.array([0.8, -0.3])
    for step in range(3):
        action, _ = mpc.predict(env.state.copy(), deterministic=False)
        assert np.all(np.isfinite(action)) and env.action_space.contains(action.astype(np.float32))
        np.testing.assert_allclose(action, [0.8, -0.3], rtol=1e-6)
        assert mpc.n_failures == step + 1 and mpc.n_steps == step + 1
        result = mpc.last_results[0]
        assert result is not None and result.failed_backward
        np.testing.assert_array_equal(mpc.last_noise_std, 0.0)
