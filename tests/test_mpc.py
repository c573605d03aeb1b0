"""MPCController (iLQG in receding-horizon mode on the true model) and MPCEpisodeCallback (MPC-x episodes in
NAF's replay buffer)."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import BitFlippingEnv
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_naf import NAF
from sb3_naf.callbacks import MPCEpisodeCallback, default_mpc_factory
from sb3_naf.control import MPCController
from sb3_naf.dynamics import MujocoModel


def test_mpc_reaches_the_target_on_reacher() -> None:
    """One episode of MPC (H = 20, one iLQG iteration per step) brings the fingertip within 1 cm of the target."""
    env = gym.make("Reacher-v5")
    model = MujocoModel(env, fd_method="forward")
    mpc = MPCController(model, env, horizon=20, iterations=1)
    obs, _ = env.reset(seed=0)
    start_distance = np.linalg.norm(obs[-3:])
    total, done = 0.0, False
    while not done:
        action, _ = mpc.predict(obs)
        assert env.action_space.contains(action)
        obs, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        done = terminated or truncated
    final_distance = np.linalg.norm(obs[-3:])  # fingertip - target
    assert final_distance < 0.01 < start_distance, (start_distance, final_distance)
    assert mpc.n_failures == 0 and mpc.n_steps == 50


def test_ilqg_never_increases_the_cost_on_reacher() -> None:
    env = gym.make("Reacher-v5")
    env.reset(seed=1)
    model = MujocoModel(env)
    mpc = MPCController(model, env, horizon=15, iterations=1)
    result = mpc.ilqg.solve(model.get_state(), np.zeros((15, 2)), max_iterations=8)
    assert np.all(np.diff(result.reward_history) >= 0), result.reward_history
    assert result.reward_history[-1] > result.reward_history[0]


def test_mpc_works_with_evaluate_policy_and_resets_plans() -> None:
    vec_env = DummyVecEnv([lambda: Monitor(gym.make("Reacher-v5"))])
    model = MujocoModel(vec_env.envs[0], fd_method="forward")
    mpc = MPCController(model, vec_env, horizon=8, iterations=1)
    mean, _ = evaluate_policy(mpc, vec_env, n_eval_episodes=1)  # type: ignore[arg-type]
    assert np.isfinite(mean)
    mpc.plans[0][:] = 0.7
    mpc.predict(np.zeros((1, 10)), episode_start=np.array([True]))
    assert mpc.last_results[0] is not None
    with pytest.raises(ValueError, match="observations"):
        mpc.predict(np.zeros((2, 10)))


class ConstantController:
    """Test controller: a fixed action in env units."""

    def __init__(self, action: np.ndarray) -> None:
        self.action = action
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return self.action.copy(), None


def test_callback_injects_mpc_episodes_with_sb3_storage(small_kwargs: dict) -> None:
    """InvertedPendulum-v5: bounds [-3, 3] (scaling is visible), terminations (not timeouts) when the pole falls."""
    action = np.array([2.4], dtype=np.float32)
    controllers: list[ConstantController] = []

    def factory(env: gym.Env) -> ConstantController:
        controllers.append(ConstantController(action))
        return controllers[-1]

    callback = MPCEpisodeCallback(0.5, controller_factory=factory, seed=3)
    model = NAF("MlpPolicy", "InvertedPendulum-v5", seed=0, **{**small_kwargs, "learning_starts": 10})
    model.learn(60, callback=callback)
    buffer = model.replay_buffer
    n = buffer.size()
    assert callback.n_mpc_episodes >= 1
    assert callback.n_mpc_episodes == callback.n_agent_episodes  # x = 0.5: one MPC episode per NAF episode
    assert n == model.num_timesteps + callback.n_mpc_timesteps  # MPC steps are not in num_timesteps
    scaled = buffer.actions[:n, 0, 0]
    mpc_rows = np.isclose(scaled, 0.8)  # 2.4 in [-3, 3] is 0.8 in [-1, 1]
    assert mpc_rows.sum() == callback.n_mpc_timesteps
    assert np.all(np.abs(scaled) <= 1.0)
    # Every MPC episode ends with a termination (the pole falls under a constant push), not a timeout.
    ends = np.flatnonzero(mpc_rows & (buffer.dones[:n, 0] == 1))
    assert len(ends) == callback.n_mpc_episodes
    assert np.all(buffer.timeouts[:n, 0][mpc_rows] == 0)
    # Raw observations: next_obs of a row is the obs of the following row inside an MPC episode.
    first = np.flatnonzero(mpc_rows)[0]
    np.testing.assert_array_equal(buffer.next_observations[first, 0], buffer.observations[first + 1, 0])
    assert controllers[0].resets == callback.n_mpc_episodes
    assert model._n_updates > 0


def test_callback_marks_timeouts_and_nstep_buffer(small_kwargs: dict) -> None:
    """Reacher-v5 never terminates: MPC episodes end in a timeout, stored as TimeLimit.truncated; n-step buffer."""
    callback = MPCEpisodeCallback(0.5, controller_factory=lambda env: ConstantController(np.zeros(2, np.float32)))
    model = NAF("MlpPolicy", "Reacher-v5", seed=0, n_steps=3, **small_kwargs)
    model.learn(100, callback=callback)
    buffer = model.replay_buffer
    assert type(buffer).__name__ == "NStepReplayBuffer"
    assert callback.n_mpc_episodes == 2 and callback.n_mpc_timesteps == 100
    n = buffer.size()
    assert n == 200
    assert buffer.dones[:n, 0].sum() == 4 and buffer.timeouts[:n, 0].sum() == 4
    np.testing.assert_array_equal(np.flatnonzero(buffer.dones[:n, 0]), [49, 99, 149, 199])


def test_callback_with_true_mpc_on_reacher(small_kwargs: dict) -> None:
    callback = MPCEpisodeCallback(0.5, controller_factory=default_mpc_factory(horizon=5, fd_method="forward"))
    model = NAF("MlpPolicy", "Reacher-v5", seed=0, **small_kwargs)
    model.learn(50, callback=callback)
    assert callback.n_mpc_episodes == 1 and callback.n_mpc_timesteps == 50
    # MPC is a good controller: its episode beats a random-action Reacher episode (about -43 on average) clearly.
    assert callback.mpc_returns[0] > -20.0


def test_callback_setup_errors(small_kwargs: dict) -> None:
    with pytest.raises(ValueError, match="mpc_fraction"):
        MPCEpisodeCallback(1.0)
    kwargs = {**small_kwargs, "learning_starts": 1}
    fixed = lambda env: ConstantController(np.zeros(2, np.float32))  # noqa: E731
    with pytest.raises(ValueError, match="n_envs=1"):
        NAF("MlpPolicy", make_vec_env("Reacher-v5", n_envs=2), **kwargs).learn(10, callback=MPCEpisodeCallback(0.5, fixed))
    her_env = BitFlippingEnv(n_bits=4, continuous=True, max_steps=4)
    her = NAF("MultiInputPolicy", her_env, replay_buffer_class=HerReplayBuffer, **kwargs)
    with pytest.raises(TypeError, match="HerReplayBuffer"):
        her.learn(10, callback=MPCEpisodeCallback(0.5, fixed))
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        NAF(
            "MlpPolicy",
            "Reacher-v5",
            optimize_memory_usage=True,
            replay_buffer_kwargs={"handle_timeout_termination": False},
            **kwargs,
        ).learn(10, callback=MPCEpisodeCallback(0.5, fixed))


def test_mpc_falls_back_to_the_last_plan_when_the_backward_pass_fails() -> None:
    """A reward convex in u (Quu positive definite) cannot be regularised to a maximum within mu_max: every solve
    reports failed_backward, and MPC applies the shifted previous plan instead of NaN or garbage."""
    env = gym.make("Reacher-v5")
    env.reset(seed=0)
    model = MujocoModel(env, reward_fn=lambda s, a, s2: 100.0 * np.sum(np.square(a), axis=1))
    mpc = MPCController(model, env, horizon=5, iterations=1, ilqg_kwargs={"mu_max": 1.0})
    mpc.plans[0][:] = np.array([0.3, -0.2])
    action = mpc.act(model.get_state())
    np.testing.assert_allclose(action, [0.3, -0.2])
    assert mpc.n_failures == 1 and mpc.last_results[0] is not None and mpc.last_results[0].failed_backward
