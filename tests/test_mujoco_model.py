"""MujocoModel: batched true-model steps match env.step from the same state, Jacobians match plain finite
differences of env.step, the reward expansion matches finite differences, tangent coordinates, clear errors."""

import gymnasium as gym
import numpy as np
import pytest

import sb3_naf  # noqa: F401  (registers the sb3_naf/ envs)
from sb3_naf.dynamics import MujocoModel


def visited_states(env: gym.Env, model: MujocoModel, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """States along a random-action trajectory and random actions to take from them."""
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    states, actions = [], []
    for _ in range(n):
        env.step(rng.uniform(env.action_space.low, env.action_space.high))
        states.append(model.get_state())
        actions.append(rng.uniform(env.action_space.low, env.action_space.high))
    return np.array(states), np.array(actions)


# Reacher-v5's reward reads data.xpos after mj_step, the kinematics of RK4's last stage rather than of the next
# state (sb3_naf/dynamics/rewards.py): the state-space reward differs from it by the fingertip's motion in part of
# a 0.01 s MuJoCo step. Every other env is exact.
REWARD_TOL = {"Reacher-v5": 1e-3, "HalfCheetah-v5": 1e-12, "Swimmer-v5": 1e-12, "sb3_naf/Reacher3-v0": 0.0}


@pytest.mark.parametrize("env_id", list(REWARD_TOL))
def test_step_matches_env_step(env_id: str) -> None:
    env = gym.make(env_id)
    model = MujocoModel(env)
    states, actions = visited_states(env, model, 15, seed=0)
    result = model.step(states, actions)
    for state, action, next_state, reward in zip(states, actions, result.next_states, result.rewards, strict=True):
        model.set_state(env, state)
        _, env_reward, _, _, _ = env.step(action)
        # Contact-free envs are bit for bit; HalfCheetah's contact solver starts from another warm start (the state
        # vector does not carry it), which changes the last digits only.
        np.testing.assert_allclose(next_state, model.get_state(), rtol=0, atol=1e-10)
        assert abs(reward - env_reward) <= REWARD_TOL[env_id]
    assert not result.terminated.any()
    env.close()


def test_step_is_bit_exact_without_contacts() -> None:
    env = gym.make("Reacher-v5")
    model = MujocoModel(env)
    states, actions = visited_states(env, model, 10, seed=1)
    next_states = model.step(states, actions).next_states
    for state, action, next_state in zip(states, actions, next_states, strict=True):
        model.set_state(env, state)
        env.step(action)
        np.testing.assert_array_equal(next_state, model.get_state())


def test_rollout_equals_repeated_steps_and_leaves_env_alone() -> None:
    env = gym.make("HalfCheetah-v5")
    model = MujocoModel(env, nthread=2)
    states, _ = visited_states(env, model, 3, seed=2)
    env_state = model.get_state()
    rng = np.random.default_rng(2)
    actions = rng.uniform(-1, 1, size=(3, 7, model.action_dim))
    traj, rewards, terminated = model.rollout(states, actions)
    assert traj.shape == (3, 8, model.state_dim) and rewards.shape == (3, 7) and terminated.shape == (3, 7)
    single = MujocoModel(env)
    x = states
    for t in range(7):
        result = single.step(x, actions[:, t])
        np.testing.assert_allclose(traj[:, t + 1], result.next_states, rtol=0, atol=1e-12)
        np.testing.assert_allclose(rewards[:, t], result.rewards, rtol=0, atol=1e-12)
        x = result.next_states
    np.testing.assert_array_equal(model.get_state(), env_state)  # the trained env is never touched
    model.close()


def env_step_jacobians(env: gym.Env, model: MujocoModel, state: np.ndarray, action: np.ndarray, eps: float):
    """The naive reference: per-column centred differences by setting an env's state and calling env.step."""
    n, m = model.tangent_dim, model.action_dim
    a_mat, b_mat = np.zeros((n, n)), np.zeros((n, m))

    def next_state(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        model.set_state(env, x)
        env.unwrapped.do_simulation(u, env.unwrapped.frame_skip)
        return model.get_state()

    for i in range(n):
        delta = np.zeros(n)
        delta[i] = eps
        plus = next_state(model.state_add(state, delta)[0], action)
        minus = next_state(model.state_add(state, -delta)[0], action)
        a_mat[:, i] = model.state_difference(plus[None], minus)[0] / (2 * eps)
    for j in range(m):
        du = np.zeros(m)
        du[j] = eps
        plus, minus = next_state(state, action + du), next_state(state, action - du)
        b_mat[:, j] = model.state_difference(plus[None], minus)[0] / (2 * eps)
    return a_mat, b_mat


@pytest.mark.parametrize("fd_method", ["central", "forward"])
@pytest.mark.parametrize("env_id", ["Reacher-v5", "HalfCheetah-v5"])
def test_jacobians_match_env_step_differences(env_id: str, fd_method: str) -> None:
    """Reacher-v5 is RK4 (mjd_transitionFD refuses it), HalfCheetah-v5 is Euler with contacts."""
    env = gym.make(env_id)
    model = MujocoModel(env, fd_method=fd_method)
    # Forward differences: error O(eps) times the curvature, and with contacts (HalfCheetah) a one-sided difference
    # can see a contact the centred one averages over: measured up to 0.5% of the largest entry there.
    tol = 1e-6 if fd_method == "central" else (1e-4 if env_id == "Reacher-v5" else 1e-2)
    states, actions = visited_states(env, model, 4, seed=3)
    a_model, b_model = model.linearize(states, actions)
    assert a_model.shape == (4, model.tangent_dim, model.tangent_dim) and b_model.shape == (
        4,
        model.tangent_dim,
        2 if env_id == "Reacher-v5" else 6,
    )
    for t in range(4):
        a_ref, b_ref = env_step_jacobians(env, model, states[t], actions[t], eps=1e-6)
        scale_a, scale_b = max(1.0, np.abs(a_ref).max()), max(1.0, np.abs(b_ref).max())
        np.testing.assert_allclose(a_model[t], a_ref, rtol=0, atol=tol * scale_a)
        np.testing.assert_allclose(b_model[t], b_ref, rtol=0, atol=tol * scale_b)
    # Sanity of the linearisation itself: it predicts a small perturbation's effect (contact-free Reacher only).
    if env_id == "Reacher-v5":
        rng = np.random.default_rng(0)
        dx, du = 1e-4 * rng.standard_normal(model.tangent_dim), 1e-4 * rng.standard_normal(model.action_dim)
        nominal = model.step(states[:1], actions[:1]).next_states
        moved = model.step(model.state_add(states[0], dx), actions[:1] + du).next_states
        predicted = a_model[0] @ dx + b_model[0] @ du
        np.testing.assert_allclose(model.state_difference(moved, nominal)[0], predicted, rtol=0, atol=1e-7)


@pytest.mark.parametrize(
    "env_id, reward_hessian",
    [
        ("Reacher-v5", "full"),
        ("sb3_naf/Reacher3-v0", "full"),
        ("Swimmer-v5", "full"),
        ("Reacher-v5", "gauss-newton"),
        ("sb3_naf/Reacher3-v0", "gauss-newton"),
        ("Swimmer-v5", "gauss-newton"),
    ],
)
def test_reward_expansion_matches_finite_differences(env_id: str, reward_hessian: str) -> None:
    """Against second differences of model.step (the env step from a set state). The Gauss-Newton Hessian leaves
    out the dynamics' curvature: on Swimmer-v5, whose reward is linear in the velocity, that is all of it, so there
    only its gradient is compared."""
    env = gym.make(env_id)
    model = MujocoModel(env, reward_hessian=reward_hessian)
    states, actions = visited_states(env, model, 2, seed=4)
    expansion = model.reward_expansion(states, actions)
    n, m = model.tangent_dim, model.action_dim

    def reward(t: int, z: np.ndarray) -> float:
        x = model.state_add(states[t], z[:n])
        return float(model.step(x, (actions[t] + z[n:])[None]).rewards[0])

    h = 3e-4
    for t in range(2):
        r0 = reward(t, np.zeros(n + m))
        assert expansion.r[t] == pytest.approx(r0, abs=1e-12)
        grad = np.array([(reward(t, h * e) - reward(t, -h * e)) / (2 * h) for e in np.eye(n + m)])
        hess = np.zeros((n + m, n + m))
        for i, ei in enumerate(np.eye(n + m)):
            hess[:, i] = [
                (
                    reward(t, h * ei + h * ej)
                    - reward(t, h * ei - h * ej)
                    - reward(t, -h * ei + h * ej)
                    + reward(t, -h * ei - h * ej)
                )
                / (4 * h * h)
                for ej in np.eye(n + m)
            ]
        full_grad = np.concatenate([expansion.rx[t], expansion.ru[t]])
        scale = max(1.0, np.abs(grad).max())
        np.testing.assert_allclose(full_grad, grad, rtol=0, atol=1e-5 * scale)
        full_hess = np.block([[expansion.rxx[t], expansion.rux[t].T], [expansion.rux[t], expansion.ruu[t]]])
        np.testing.assert_allclose(full_hess, full_hess.T, atol=1e-12)
        if reward_hessian == "full" or "Reacher" in env_id:
            np.testing.assert_allclose(full_hess, hess, rtol=0, atol=2e-3 * max(1.0, np.abs(hess).max()))
        if "Reacher" in env_id:  # the control cost -w |u|^2 dominates the curvature in u: concave
            assert np.all(np.linalg.eigvalsh(expansion.ruu[t]) < 0)


def test_tangent_coordinates_with_a_free_joint() -> None:
    env = gym.make("sb3_naf/AntTarget-v0")
    model = MujocoModel(env)
    assert model.tangent_dim == 2 * 14 and model.state_dim == 1 + 15 + 14
    states, _ = visited_states(env, model, 3, seed=5)
    rng = np.random.default_rng(5)
    deltas = 0.1 * rng.standard_normal((3, model.tangent_dim))
    moved = model.state_add(states, deltas)
    quat = moved[:, 1 + 3 : 1 + 7]
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-12)  # stays on the manifold
    np.testing.assert_allclose(model.state_difference(moved, states), deltas, atol=1e-10)


def test_clear_errors() -> None:
    with pytest.raises(TypeError, match="MuJoCo"):
        MujocoModel(gym.make("Pendulum-v1"))
    with pytest.raises(ValueError, match="reward_fn"):
        MujocoModel(gym.make("Walker2d-v5"))
    model = MujocoModel(gym.make("Walker2d-v5"), reward_fn=lambda s, a, s2: np.zeros(len(s)))
    with pytest.raises(ValueError, match="Expected states"):
        model.step(np.zeros((2, model.state_dim + 1)), np.zeros((2, model.action_dim)))
    with pytest.raises(ValueError, match="fd_method"):
        MujocoModel(gym.make("Reacher-v5"), fd_method="backward")
    with pytest.raises(ValueError, match="nthread"):
        MujocoModel(gym.make("Reacher-v5"), nthread=0)


def test_reacher_closed_form_kinematics_match_mujoco() -> None:
    """The vectorised fingertip/target positions used by the Reacher-v5 reward equal MuJoCo's forward kinematics."""
    from sb3_naf.common.kinematics import Kinematics
    from sb3_naf.dynamics.rewards import _body_positions, reacher_planar_kinematics

    model = gym.make("Reacher-v5").unwrapped.model  # type: ignore[attr-defined]
    positions = reacher_planar_kinematics(model)
    assert positions is not None
    rng = np.random.default_rng(0)
    states = np.zeros((200, 9))
    states[:, 1:3] = rng.uniform(-4, 4, size=(200, 2))
    states[:, 3:5] = rng.uniform(-0.3, 0.3, size=(200, 2))
    bodies = [model.body("fingertip").id, model.body("target").id]
    reference = _body_positions(Kinematics(model), states, bodies)
    np.testing.assert_allclose(positions(states), reference, rtol=0, atol=1e-15)
    assert reacher_planar_kinematics(gym.make("HalfCheetah-v5").unwrapped.model) is None  # type: ignore[attr-defined]
