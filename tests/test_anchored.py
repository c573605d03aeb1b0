"""Imagination anchored on the real trajectory for models of observations (sb3_naf.dynamics.anchored, EnsembleModel)."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_naf import NAF
from sb3_naf.callbacks import ImaginationRolloutCallback
from sb3_naf.common.buffers import paper_schedule
from sb3_naf.dynamics import EnsembleModel
from sb3_naf.dynamics.anchored import anchored_rollouts
from sb3_naf.dynamics.base import ImaginationStarts

DX, DU, T = 3, 2, 8
LOW, HIGH = -np.ones(DU), np.ones(DU)


def true_next(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """A nonlinear system, (B, DX), (B, DU) -> (B, DX)."""
    first = x[:, 0] + 0.1 * np.sin(x[:, 1]) + 0.2 * u[:, 0]
    return np.c_[first, 0.9 * x[:, 1] + 0.3 * u[:, 1] * x[:, 2], np.tanh(x[:, 2] + u.sum(1))]


def policy(x: np.ndarray, idx: np.ndarray) -> np.ndarray:
    return np.tanh(np.c_[x[:, 0] - x[:, 2], x[:, 1]] + 0.1 * idx[:, None])


def episodes(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n recorded episodes of the system under random actions: obs (n, T + 1, DX), actions (n, T, DU)."""
    obs, act = np.zeros((n, T + 1, DX)), rng.uniform(-1, 1, (n, T, DU))
    obs[:, 0] = rng.standard_normal((n, DX))
    for t in range(T):
        obs[:, t + 1] = true_next(obs[:, t], act[:, t])
    return obs, act


def starts_at(obs: np.ndarray, act: np.ndarray, times: np.ndarray, length: int) -> ImaginationStarts:
    n = len(obs)
    ref_obs, ref_act = np.full((n, length + 1, DX), np.nan), np.full((n, length, DU), np.nan)
    for i, t in enumerate(times):
        steps = min(length, T - t)
        ref_obs[i, : steps + 1], ref_act[i, :steps] = obs[i, t : t + steps + 1], act[i, t : t + steps]
    return ImaginationStarts(obs[np.arange(n), times], times, reference_observations=ref_obs, reference_actions=ref_act)


def rollouts(starts: ImaginationStarts, mean_next, length: int, pol=policy, termination=None):
    return anchored_rollouts(
        starts,
        pol,
        length,
        mean_next,
        lambda x, u, nx: nx.sum(1) + 0.5 * u[:, 0],
        termination or (lambda x, u, nx: np.zeros(len(x), dtype=bool)),
        LOW,
        HIGH,
        "test",
    )


def test_an_exact_model_with_a_constant_bias_gives_the_true_rollouts() -> None:
    """x' = x'_real + g(x, u) - g(x_real, u_real): with g the true system plus any constant, the anchored rollout is
    the true system's closed-loop rollout under the policy (the bias cancels); a free rollout of the same g is not."""
    obs, act = episodes(6, np.random.default_rng(0))
    times = np.array([0, 1, 3, 4, 2, 0])
    starts = starts_at(obs, act, times, 4)
    out = rollouts(starts, lambda x, u: true_next(x, u) + np.array([0.7, -0.4, 0.2]), 4)
    np.testing.assert_array_equal(out.valid.sum(1), [4, 4, 4, 4, 4, 4])
    x = starts.observations.copy()
    for k in range(4):
        u = np.clip(policy(x, np.arange(6)), LOW, HIGH)
        np.testing.assert_allclose(out.actions[:, k], u, atol=1e-12)
        np.testing.assert_allclose(out.observations[:, k], x, atol=1e-12)
        x = true_next(x, u)
        np.testing.assert_allclose(out.next_observations[:, k], x, atol=1e-12)
        np.testing.assert_allclose(out.rewards[:, k], x.sum(1) + 0.5 * u[:, 0], atol=1e-12)
    free = true_next(starts.observations, policy(starts.observations, np.arange(6))) + np.array([0.7, -0.4, 0.2])
    assert np.abs(free - out.next_observations[:, 0]).max() > 0.1


def test_replaying_the_recorded_actions_gives_the_recorded_trajectory_on_any_model() -> None:
    obs, act = episodes(4, np.random.default_rng(1))
    times = np.array([0, 2, 5, 1])
    starts = starts_at(obs, act, times, 3)
    calls = iter(range(3))

    def replay(x: np.ndarray, idx: np.ndarray) -> np.ndarray:
        return starts.reference_actions[idx, next(calls)]

    out = rollouts(starts, lambda x, u: np.cos(x) * 3.0 + u.sum(1, keepdims=True), 3, pol=replay)
    rows = out.valid
    np.testing.assert_array_equal(rows.sum(1), [3, 3, 3, 3])
    np.testing.assert_allclose(out.next_observations[rows], starts.reference_observations[:, 1:][rows], atol=1e-12)


def test_rollouts_stop_where_the_recording_ends_or_on_termination() -> None:
    obs, act = episodes(4, np.random.default_rng(2))
    starts = starts_at(obs, act, np.array([T - 2, 0, 0, 0]), 5)  # the first: 2 steps left in its episode
    starts.reference_actions[2, 1] = np.nan  # a gap: nothing after it is anchored
    out = rollouts(starts, true_next, 5, termination=lambda x, u, nx: np.arange(len(x)) == len(x) - 1)
    # the last running rollout terminates at every step: step 0 runs all four and ends rollout 3, step 1 runs 0 and 1
    # (rollout 2's recording has a gap) and ends rollout 1, step 2 runs none (rollout 0's episode has ended)
    assert out.valid.sum(1).tolist() == [2, 2, 1, 1]
    assert out.terminated[3, 0] and out.terminated[1, 1] and out.terminated.sum() == 2
    with pytest.raises(ValueError, match="test needs the starts' reference_observations"):
        rollouts(ImaginationStarts(obs[:, 0], np.zeros(4, dtype=int)), true_next, 2)
    with pytest.raises(ValueError, match="needs references of 7 observations"):
        rollouts(starts, true_next, 6)


@pytest.fixture(scope="module")
def pendulum_model() -> tuple[EnsembleModel, dict[str, np.ndarray]]:
    """A small ensemble fitted on 1500 random Pendulum-v1 transitions (the learned reward), and the transitions."""
    th.set_num_threads(1)
    env = gym.make("Pendulum-v1")
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    rows: dict[str, list] = {"obs": [], "actions": [], "next_obs": [], "rewards": []}
    for _ in range(1500):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        for key, value in zip(rows, (obs, action, next_obs, reward), strict=True):
            rows[key].append(value)
        obs = env.reset()[0] if terminated or truncated else next_obs
    data = {key: np.array(value, dtype=np.float64) for key, value in rows.items()}
    model = EnsembleModel.from_env(
        env, n_members=3, n_elites=2, hidden_sizes=(32, 32), anchored_imagination=True, seed=0, device="cpu"
    )
    model.fit(data["obs"], data["actions"], data["next_obs"], data["rewards"], max_epochs=5)
    return model, data


def test_the_anchored_ensemble_steps_from_the_recorded_transition(pendulum_model, tmp_path) -> None:
    """Step 0 from a real transition: x'_real + g(x, u) - g(x, u_real) with the elite mean g; the learned reward at
    (x, u); the setting is saved with the model."""
    model, data = pendulum_model
    assert model.uses_reference_trajectory
    n = 50
    starts = ImaginationStarts(
        data["obs"][:n],
        np.zeros(n, dtype=int),
        reference_observations=np.stack([data["obs"][:n], data["next_obs"][:n]], axis=1),
        reference_actions=data["actions"][:n, None],
    )

    def pol(x: np.ndarray, idx: np.ndarray) -> np.ndarray:
        return np.clip(0.5 * x[:, :1], -2.0, 2.0)

    out = model.imagine(starts, pol, 1)
    u = pol(data["obs"][:n], np.arange(n))
    expected = data["next_obs"][:n] + model.mean_prediction(data["obs"][:n], u)
    expected -= model.mean_prediction(data["obs"][:n], data["actions"][:n])
    np.testing.assert_allclose(out.next_observations[:, 0], expected, atol=1e-6)
    np.testing.assert_allclose(out.rewards[:, 0], model.predict(data["obs"][:n], u)[1], atol=1e-6)
    assert out.valid.all()
    model.save(tmp_path / "anchored.pt")
    assert EnsembleModel.load(tmp_path / "anchored.pt", device="cpu").uses_reference_trajectory
    plain = EnsembleModel.from_env(gym.make("Pendulum-v1"), n_members=3, n_elites=2)
    assert not plain.uses_reference_trajectory


def test_the_callback_gives_the_anchored_ensemble_its_references() -> None:
    """NAF + ImR with the anchored ensemble: the callback refits it on the replay and imagines from recorded
    continuations (an anchored rollout would raise without them)."""
    th.set_num_threads(1)
    env = gym.make("Pendulum-v1")
    dynamics = EnsembleModel.from_env(env, n_members=3, n_elites=2, hidden_sizes=(32, 32), anchored_imagination=True)
    callback = ImaginationRolloutCallback(
        dynamics, rollout_length=3, n_rollouts=4, rollout_freq=5, model_train_freq=200, model_train_kwargs={"max_epochs": 2}
    )
    model = NAF("MlpPolicy", env, learning_starts=100, seed=0, **paper_schedule(1, 3))
    model.learn(500, callback=callback)
    assert callback.n_model_fits >= 1 and callback.n_transitions > 0
    assert model.replay_buffer.n_imagined_added == callback.n_transitions
