"""Algorithm 2 with learned local models: LearnedILQGCallback (TVLG refits, KL-iLQG steps, iLQG-x episodes)."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from envs import LINEAR_QUADRATIC_ID, LinearQuadraticEnv
from stable_baselines3 import TD3

from sb3_naf import NAF
from sb3_naf.callbacks import ImaginationRolloutCallback, LearnedILQGCallback
from sb3_naf.common.buffers import paper_schedule
from sb3_naf.control import KLConstrainedILQG, LinearGaussianController
from sb3_naf.dynamics import TVLGModel
from sb3_naf.dynamics.tvlg import no_terminations

#: TVLGModel.from_env warns that no termination rule is known for the test env: it never terminates, so say so
NO_TERMINATIONS = {"termination_fn": no_terminations}


def small() -> dict:
    return {"learning_starts": 20, "batch_size": 16, "buffer_size": 5_000, "policy_kwargs": {"net_arch": [16, 16]}}


def lq_tvlg() -> TVLGModel:
    """What LearnedILQGCallback builds by default for the test env (TVLGModel.from_env), without its warning."""
    return TVLGModel.from_env(gym.make(LINEAR_QUADRATIC_ID), **NO_TERMINATIONS)


def episodes_in_buffer(buffer, length: int) -> list[dict[str, np.ndarray]]:
    """The buffer's rows cut into consecutive episodes of ``length`` rows (every episode here has that length)."""
    n = buffer.size()
    assert n % length == 0
    out = []
    for start in range(0, n, length):
        rows = slice(start, start + length)
        out.append(
            {
                "obs": buffer.observations[rows, 0],
                "next_obs": buffer.next_observations[rows, 0],
                "actions": buffer.actions[rows, 0],
                "rewards": buffer.rewards[rows, 0],
                "dones": buffer.dones[rows, 0],
                "timeouts": buffer.timeouts[rows, 0],
            }
        )
    return out


@pytest.mark.parametrize("algo", [NAF, TD3])
def test_ilqg_episodes_are_stored_as_sb3_stores_its_own_and_counted(algo) -> None:
    model = algo("MlpPolicy", LINEAR_QUADRATIC_ID, seed=0, **small())
    callback = LearnedILQGCallback(ilqg_fraction=0.5, refit_every=2, store_episodes=6)
    # the callback's default TVLG model (TVLGModel.from_env of its env) tells that it predicts no terminations
    with pytest.warns(UserWarning, match=f"No termination rule on observations is known for {LINEAR_QUADRATIC_ID}"):
        model.learn(200, callback=callback)  # 10 episodes of the algorithm
    assert model.num_timesteps == 200  # only the algorithm's steps
    assert callback.n_fits >= 4 and callback.kl.n_steps == callback.n_fits
    assert callback.n_mpc_episodes >= 3
    assert callback.n_mpc_timesteps == 20 * callback.n_mpc_episodes
    assert callback.total_timesteps == 200 + callback.n_mpc_timesteps
    # iLQG-x: one iLQG episode per episode of the algorithm once the first controller exists
    assert callback.n_mpc_episodes == callback.n_agent_episodes - callback._agent_offset
    buffer = model.replay_buffer
    assert buffer.size() == 200 + callback.n_mpc_timesteps  # every real step is stored, once
    stored = episodes_in_buffer(buffer, 20)
    store = callback.store
    obs, actions, rewards, lengths = store.arrays()
    assert np.all(lengths == 20)
    # every episode of the trajectory store (iLQG and the algorithm's) is in the replay buffer as SB3 stores it:
    # raw observations, actions scaled to [-1, 1], raw rewards, the timeout a truncation and not a termination
    for i in range(len(obs)):
        match = [e for e in stored if np.allclose(e["obs"], obs[i, :20], atol=1e-6)]
        assert len(match) == 1, f"store episode {i} is in the buffer {len(match)} times"
        episode = match[0]
        np.testing.assert_allclose(episode["next_obs"], obs[i, 1:21], atol=1e-6)
        np.testing.assert_allclose(episode["actions"], model.policy.scale_action(actions[i]), atol=1e-6)
        assert np.all(np.abs(episode["actions"]) <= 1.0)
        np.testing.assert_allclose(episode["rewards"], rewards[i], rtol=1e-6)
        assert episode["dones"][-1] and not episode["dones"][:-1].any()
        assert episode["timeouts"][-1]  # a time-limit cut: SB3 bootstraps through it
    # the iLQG controller's actions stay within the env's bounds (it plans in env units)
    assert callback.lg_controller is not None and callback.lg_controller.clip


def test_from_env_warns_when_no_termination_rule_is_known_unless_one_is_given() -> None:
    env = gym.make(LINEAR_QUADRATIC_ID)
    with pytest.warns(UserWarning, match=f"No termination rule on observations is known for {LINEAR_QUADRATIC_ID}"):
        assert TVLGModel.from_env(env).termination_fn is no_terminations
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert TVLGModel.from_env(env, **NO_TERMINATIONS).custom_termination


def test_kl_ilqg_on_tvlg_models_learned_from_data_converges_to_lqr() -> None:
    """
    Repeated refit + KL-iLQG steps on a noisy linear system (from the env's nearly fixed start) reach the
    finite-horizon LQR gains within 5%. (The fit's ridge must be relative: the converged controller's states vary by
    0.003-0.03, and an absolute 1e-6 ridge would bias the fitted A by 0.03-0.15.)
    """
    env = LinearQuadraticEnv(**gym.spec(LINEAR_QUADRATIC_ID).kwargs)
    a, b, q, r = env.a, env.b, env.q, env.r
    T, dx, du = 20, 2, 1
    # finite-horizon LQR of sum_t -(x_t^T Q x_t + u_t^T R u_t), no final reward: u_t = -L_t x_t
    p = np.zeros((dx, dx))
    lqr = np.zeros((T, du, dx))
    for t in range(T - 1, -1, -1):
        lqr[t] = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p = q + a.T @ p @ (a - b @ lqr[t])

    def reward_fn(x, u, next_x):
        return -(np.einsum("bi,ij,bj->b", x, q, x) + np.einsum("bi,ij,bj->b", u, r, u))

    rng = np.random.default_rng(0)
    model = TVLGModel(dx, du, reward_fn=reward_fn)
    controller = LinearGaussianController(
        np.zeros((T, dx)), np.zeros((T, du)), np.zeros((T, du)), np.zeros((T, du, dx)), np.full((T, du, du), 0.5)
    )
    kl = KLConstrainedILQG(epsilon=2.0)
    steps = np.arange(T)

    def expansion(x, u):
        return model.reward_expansion(model.states_from_observations(x, steps), u)

    for _ in range(20):
        n = 100
        xs = np.zeros((n, T + 1, dx))
        us = np.zeros((n, T, du))
        xs[:, 0] = np.array([1.0, 0.0]) + rng.uniform(-0.05, 0.05, (n, dx))
        for t in range(T):
            us[:, t] = controller.sample(t, xs[:, t], rng)
            xs[:, t + 1] = xs[:, t] @ a.T + us[:, t] @ b.T + 1e-4 * rng.standard_normal((n, dx))
        model.fit(xs, us)
        result = kl.step(model.F, model.f, model.covariance, expansion, controller, model.x0_mean, model.x0_covariance)
        assert not result.failed, result.message
        controller = result.controller
    # the mean action is u_hat + k + K (x - x_hat): its gain K_t should be -L_t, its offset zero (f = 0 here)
    error = np.linalg.norm(controller.K[:-1] + lqr[:-1], axis=(1, 2)) / np.linalg.norm(lqr[:-1], axis=(1, 2))
    assert np.all(error < 0.05), error  # the last step's LQR gain is 0 (no final reward): see below
    assert np.linalg.norm(controller.K[T - 1]) < 0.05 * np.linalg.norm(lqr[0])
    offset = controller.u_hat + controller.k - np.einsum("tij,tj->ti", controller.K, controller.x_hat)
    assert np.all(np.abs(offset) < 0.05 * np.abs(lqr[0] @ np.array([1.0, 0.0])).max())


def test_imagination_from_the_tvlg_model_starts_after_its_first_fit() -> None:
    model = NAF("MlpPolicy", LINEAR_QUADRATIC_ID, seed=0, **small(), **paper_schedule(1, 3))
    tvlg = lq_tvlg()
    learned = LearnedILQGCallback(tvlg, ilqg_fraction=0.0, refit_every=3)
    imagination = ImaginationRolloutCallback(tvlg, rollout_length=3, n_rollouts=4, rollout_freq=5)
    model.learn(59, callback=[learned, imagination])  # 2 episodes + 19 steps: no fit yet
    assert learned.n_fits == 0 and imagination.n_transitions == 0 and learned.n_mpc_episodes == 0
    model.learn(141, callback=[learned, imagination], reset_num_timesteps=False)
    assert learned.n_fits >= 2 and imagination.n_transitions > 0
    buffer = model.replay_buffer
    n = buffer.imagined_size()
    # imagined next observations follow the fitted model: close to F [x; u] + f up to its noise
    assert np.all(np.isfinite(buffer.imagined_next_observations[:n]))
    assert buffer.size() == 200  # imagined rows never enter the real buffer


def test_max_disagreement_cuts_tvlg_rollouts_where_they_leave_the_fitted_data() -> None:
    def run(bound: float | None) -> ImaginationRolloutCallback:
        model = NAF("MlpPolicy", LINEAR_QUADRATIC_ID, seed=0, **small(), **paper_schedule(1, 3))
        tvlg = lq_tvlg()
        learned = LearnedILQGCallback(tvlg, ilqg_fraction=0.0, refit_every=3)
        imagination = ImaginationRolloutCallback(tvlg, rollout_length=3, n_rollouts=4, rollout_freq=5, max_disagreement=bound)
        model.learn(200, callback=[learned, imagination])
        return imagination

    free, cut = run(None), run(1.0)
    assert free.n_cut_by_disagreement == 0 and cut.n_cut_by_disagreement > 0
    assert cut.n_transitions + cut.n_cut_by_disagreement == free.n_transitions  # the same rollouts, cut
    assert run(1e9).n_transitions == free.n_transitions


def test_anchored_imagination_gets_each_start_s_recorded_continuation() -> None:
    """A model with uses_reference_trajectory gets, with each start, its episode's next observations and the actions
    between (env units) as the real buffer holds them, NaN past what is recorded: an episode's last observation (its
    terminal one is no start) and the steps of the episode in progress not taken yet. On the (noise-free, linear)
    test env the anchored rollouts then follow the env's own step."""
    env = gym.make(LINEAR_QUADRATIC_ID)
    model = NAF("MlpPolicy", LINEAR_QUADRATIC_ID, seed=0, **small(), **paper_schedule(1, 3))
    tvlg = TVLGModel.from_env(env, anchored_imagination=True, **NO_TERMINATIONS)
    learned = LearnedILQGCallback(tvlg, ilqg_fraction=0.0, refit_every=3)
    imagination = ImaginationRolloutCallback(tvlg, rollout_length=3, n_rollouts=4, rollout_freq=5, recent_episodes=2)
    model.learn(130, callback=[learned, imagination])  # 6 episodes of 20 steps and 10 steps of the 7th
    assert imagination.n_transitions > 0
    buffer, horizon, length = model.replay_buffer, 20, 4
    starts = imagination.sample_starts(300, length)
    assert starts.reference_observations.shape == (300, length + 1, 2) and starts.reference_actions.shape == (300, length, 1)
    np.testing.assert_array_equal(starts.reference_observations[:, 0], starts.observations)
    real_obs = buffer.observations[: buffer.size(), 0]
    for i in range(300):
        t = int(starts.time_steps[i])
        rows = np.flatnonzero(np.all(real_obs == starts.observations[i], axis=1) & (np.arange(buffer.size()) % horizon == t))
        assert len(rows) == 1 or (len(rows) == 0 and t == 10)  # (the in-progress episode's last observation: no row yet)
        recorded = 0 if len(rows) == 0 else min(length, horizon - 1 - t, buffer.size() - rows[0])
        for j in range(1, length + 1):
            if j <= recorded:
                r = rows[0] + j - 1
                np.testing.assert_array_equal(starts.reference_observations[i, j], buffer.next_observations[r, 0])
                np.testing.assert_allclose(starts.reference_actions[i, j - 1], 2.0 * buffer.actions[r, 0], atol=1e-6)
            else:
                assert (
                    np.isnan(starts.reference_observations[i, j]).all() and np.isnan(starts.reference_actions[i, j - 1]).all()
                )
    # The anchored rollouts on the refitted model follow the env: x' = A x + B u (no state bound reached here).
    unwrapped = env.unwrapped
    n = buffer.imagined_size()
    obs, actions = buffer.imagined_observations[:n].astype(np.float64), 2.0 * buffer.imagined_actions[:n].astype(np.float64)
    expected = obs @ unwrapped.a.T + actions @ unwrapped.b.T
    np.testing.assert_allclose(buffer.imagined_next_observations[:n], expected, atol=0.05)


def test_a_widely_varying_start_warns_and_a_fixed_one_does_not() -> None:
    fixed = NAF("MlpPolicy", LINEAR_QUADRATIC_ID, seed=0, **small())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fixed.learn(100, callback=LearnedILQGCallback(ilqg_fraction=0.0, refit_every=5))
    assert not [w for w in caught if "vary widely" in str(w.message)]
    varying = NAF("MlpPolicy", gym.make("Pendulum-v1", max_episode_steps=20), seed=0, **small())
    with pytest.warns(UserWarning, match="vary widely"):
        varying.learn(100, callback=LearnedILQGCallback(ilqg_fraction=0.0, refit_every=5))


def test_save_and_load_restore_the_store_the_controller_and_the_fit(tmp_path) -> None:
    model = NAF("MlpPolicy", LINEAR_QUADRATIC_ID, seed=0, **small())
    callback = LearnedILQGCallback(ilqg_fraction=0.5, refit_every=2)  # its default TVLG model: restored by load below
    with pytest.warns(UserWarning, match="No termination rule on observations is known"):
        model.learn(120, callback=callback)
    assert callback.lg_controller is not None
    path = str(tmp_path / "learned")
    callback.save(path)
    restored = LearnedILQGCallback(ilqg_fraction=0.5, refit_every=2).load(path)
    for got, want in zip(restored.store.arrays(), callback.store.arrays(), strict=True):
        np.testing.assert_array_equal(got, want)
    for name in ("x_hat", "u_hat", "k", "K", "cov", "action_low", "action_high"):
        np.testing.assert_array_equal(getattr(restored.lg_controller, name), getattr(callback.lg_controller, name))
    assert restored.lg_controller.clip and callback.lg_controller.clip  # it acts within the env's bounds
    for name in ("F", "input_mean", "input_precision"):  # the input Gaussians: the cut of max_disagreement resumes too
        np.testing.assert_array_equal(getattr(restored.dynamics, name), getattr(callback.dynamics, name))
    assert restored.kl.epsilon == callback.kl.epsilon and restored.n_fits == callback.n_fits
    assert callback.fit_seconds > 0 and restored.fit_seconds == callback.fit_seconds  # the fits' wall time
    # learning goes on from the restored state
    model.learn(40, callback=restored, reset_num_timesteps=False)
    assert restored.n_fits > callback.n_fits


def test_bad_set_ups_fail_with_clear_errors() -> None:
    with pytest.raises(ValueError, match="ilqg_fraction"):
        LearnedILQGCallback(ilqg_fraction=1.0)
    with pytest.raises(ValueError, match="observation_dim"):
        NAF("MlpPolicy", LINEAR_QUADRATIC_ID, **small()).learn(10, callback=LearnedILQGCallback(TVLGModel(3, 1)))
    kwargs = gym.spec(LINEAR_QUADRATIC_ID).kwargs
    no_limit = NAF("MlpPolicy", LinearQuadraticEnv(**kwargs), **small())
    callback = LearnedILQGCallback(env_factory=lambda: LinearQuadraticEnv(**kwargs))
    with pytest.raises(ValueError, match="time limit"):
        no_limit.learn(10, callback=callback)


def test_mpc_plans_on_a_fitted_tvlg_model_from_observations_and_time_steps() -> None:
    """MPCController on a TVLGModel (state [x, t], the step index from the TimeLimit) controls the real env."""
    from sb3_naf.control import MPCController

    env = gym.make(LINEAR_QUADRATIC_ID)
    q, r = env.unwrapped.q, env.unwrapped.r

    def reward_fn(x, u, next_x):
        return -(np.einsum("bi,ij,bj->b", x, q, x) + np.einsum("bi,ij,bj->b", u, r, u))

    rng = np.random.default_rng(0)
    obs = np.zeros((20, 21, 2))
    actions = rng.uniform(-1, 1, (20, 20, 1))
    for i in range(20):
        obs[i, 0] = env.reset(seed=i)[0]
        for t in range(20):
            obs[i, t + 1] = env.step(actions[i, t].astype(np.float32))[0]
    model = TVLGModel.from_env(env, reward_fn=reward_fn, **NO_TERMINATIONS).fit(obs, actions)
    mpc = MPCController(model, env, horizon=10, iterations=2)

    def episode_return(policy) -> float:
        x, _ = env.reset(seed=100)
        total, done, start = 0.0, False, True
        while not done:
            action = policy(x, start)
            x, reward, terminated, truncated, _ = env.step(action)
            total, done, start = total + reward, terminated or truncated, False
        return total

    planned = episode_return(lambda x, start: mpc.predict(x, episode_start=np.array([start]))[0])
    idle = episode_return(lambda x, start: np.zeros(1, dtype=np.float32))
    assert mpc.n_steps == 20 and mpc.n_failures == 0
    assert planned > idle + 0.5 * abs(idle), (planned, idle)


@pytest.mark.parametrize("env_id", ["sb3_naf/CartpoleSwingup-v0", "sb3_naf/Reacher3-v0", "sb3_naf/Reacher3FixedTarget-v0"])
def test_the_tvlg_model_of_a_domain_gets_its_exact_observation_reward(env_id: str, tmp_path) -> None:
    env = gym.make(env_id, cart_cost_weight=0.05) if "Cartpole" in env_id else gym.make(env_id)
    model = TVLGModel.from_env(env)
    assert model.reward_fn is not None and model.reward_env is not None
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    rows = []
    for _ in range(60):
        action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
        next_obs, reward, _, _, _ = env.step(action)
        rows.append((obs, action, next_obs, reward))
        obs = next_obs
    x, u, x_next, r = (np.array(column, dtype=np.float64) for column in zip(*rows, strict=True))
    np.testing.assert_allclose(model.reward_fn(x, u, x_next), r, rtol=0, atol=1e-10)
    # saved and loaded, the built-in reward is rebuilt (with the env's kwargs: here a non-default weight)
    model.fit(np.stack([np.concatenate([x[:1], x_next])] * 3), np.stack([u] * 3))
    model.save(tmp_path / "tvlg.npz")
    loaded = TVLGModel.load(tmp_path / "tvlg.npz")
    np.testing.assert_array_equal(loaded.reward_fn(x, u, x_next), model.reward_fn(x, u, x_next))
    assert TVLGModel.from_env(gym.make("sb3_naf/Peg-v0")).reward_fn is not None  # the state its observation encodes
    assert TVLGModel.from_env(gym.make("HalfCheetah-v5")).reward_fn is None  # no x position in it: a reward fit


def test_same_seed_same_replay_buffer_with_ilqg_episodes() -> None:
    def buffer(seed: int) -> tuple[np.ndarray, np.ndarray]:
        model = NAF("MlpPolicy", LINEAR_QUADRATIC_ID, seed=seed, **small())
        model.learn(160, callback=LearnedILQGCallback(lq_tvlg(), ilqg_fraction=0.5, refit_every=2))
        n = model.replay_buffer.size()
        return model.replay_buffer.observations[:n].copy(), model.replay_buffer.actions[:n].copy()

    (obs_a, act_a), (obs_b, act_b), (_, act_c) = buffer(0), buffer(0), buffer(1)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(act_a, act_b)
    assert not np.array_equal(act_a[: len(act_c)], act_c[: len(act_a)])


@pytest.mark.parametrize("failure", ["non_finite", "finite"])
def test_a_failed_kl_step_leaves_epsilon_unchanged_at_the_next_refit(failure: str) -> None:
    """
    A failed KL step returns the previous controller, so the next refit has no step to judge: the epsilon adjustment
    is skipped (and counted): after a step on non-finite dynamics (NaN expected rewards) the next refit does not raise in
    adjust_epsilon, and after a finite failure (no negative-definite Q_uu up to eta_max, no predicted improvement)
    epsilon does not shrink tenfold, since the controller never changed.
    """
    model = NAF("MlpPolicy", LINEAR_QUADRATIC_ID, seed=0, **small())
    callback = LearnedILQGCallback(lq_tvlg(), ilqg_fraction=0.5, refit_every=2)
    model.learn(100, callback=callback)
    assert callback.lg_controller is not None and callback.kl.n_failures == 0
    step = callback.kl.step
    calls: list[dict] = []

    def first_step_fails(F, f, covariance, expansion, previous, x0_mean, x0_covariance):
        calls.append({"epsilon": callback.kl.epsilon, "previous": previous})
        if len(calls) > 1:
            return step(F, f, covariance, expansion, previous, x0_mean, x0_covariance)
        if failure == "non_finite":
            return step(np.full_like(F, np.nan), f, covariance, expansion, previous, x0_mean, x0_covariance)

        def convex_in_u(x, u):  # Q~_uu positive definite for every eta up to eta_max = 1
            e = expansion(x, u)
            return e._replace(ruu=e.ruu + 1e6 * np.eye(e.ruu.shape[-1]))

        eta_max, callback.kl.eta_max = callback.kl.eta_max, 1.0
        try:
            return step(F, f, covariance, convex_in_u, previous, x0_mean, x0_covariance)
        finally:
            callback.kl.eta_max = eta_max

    callback.kl.step = first_step_fails
    model.learn(60, callback=callback, reset_num_timesteps=False)
    assert len(calls) >= 3 and callback.kl.n_failures == 1
    assert calls[1]["previous"] is calls[0]["previous"]  # the failed step kept the controller
    # the refit after the failed step leaves epsilon as the failed step had it; later adjustments go on
    assert calls[1]["epsilon"] == calls[0]["epsilon"]
    assert calls[2]["epsilon"] != calls[1]["epsilon"]
    assert callback.n_adjust_skipped == 1 and "did not change" in callback.adjust_skipped_reason
    assert callback.epsilon_history[-len(calls) :] == [c["epsilon"] for c in calls]


def test_epsilon_adapts_on_the_predicted_gain_since_the_last_measured_controller() -> None:
    """
    With few iLQG episodes (x = 0.2) refits come faster than the controllers run: the adjustment compares the current
    controller's returns with the last measured one's and the model's predicted gains summed over the KL steps between
    them (not the last step's prediction alone against returns several steps apart).
    """
    model = NAF("MlpPolicy", LINEAR_QUADRATIC_ID, seed=0, **small())
    callback = LearnedILQGCallback(lq_tvlg(), ilqg_fraction=0.2, refit_every=2)
    events: list[tuple[str, float]] = []
    model.learn(20, callback=callback)  # set up (the KL object's bounds), no refit yet
    step, adjust = callback.kl.step, callback.kl.adjust_epsilon

    def recording_step(*args):
        result = step(*args)
        events.append(("step", 0.0 if result.failed else result.expected_reward - result.previous_expected_reward))
        return result

    def recording_adjust(previous_actual, predicted_new, actual_new, previous_predicted=None):
        events.append(("adjust", predicted_new - (previous_actual if previous_predicted is None else previous_predicted)))
        return adjust(previous_actual, predicted_new, actual_new, previous_predicted=previous_predicted)

    callback.kl.step, callback.kl.adjust_epsilon = recording_step, recording_adjust
    model.learn(240, callback=callback, reset_num_timesteps=False)
    groups, gains = [], []
    for kind, value in events:
        if kind == "step":
            gains.append(value)
        else:
            groups.append((value, gains))
            gains = []
    assert len(groups) >= 2 and any(len(steps) >= 2 for _, steps in groups), events
    for predicted, steps in groups:
        assert predicted == pytest.approx(sum(steps), rel=1e-12, abs=1e-12)
    assert callback.n_adjust_skipped == 0


@pytest.mark.parametrize("kind", ["tvlg", "ensemble"])
def test_same_seed_same_buffers_with_each_learned_model(kind: str) -> None:
    """NAF + ImR on a learned model: the same seed gives the same real and imagined rows (fits, rollouts, noise), another
    seed other ones."""
    from sb3_naf.dynamics import EnsembleModel

    def buffers(seed: int) -> dict[str, np.ndarray]:
        model = NAF("MlpPolicy", LINEAR_QUADRATIC_ID, seed=seed, **small(), **paper_schedule(1, 3))
        callbacks: list = []
        if kind == "tvlg":
            dynamics = lq_tvlg()
            callbacks.append(LearnedILQGCallback(dynamics, ilqg_fraction=0.5, refit_every=2))
            kwargs: dict = {}
        else:
            dynamics = EnsembleModel.from_env(
                model.get_env(), n_members=3, n_elites=2, hidden_sizes=(16,), termination_fn=lambda x: np.zeros(len(x), bool)
            )
            kwargs = {"model_train_freq": 50}
        callbacks.append(ImaginationRolloutCallback(dynamics, rollout_length=3, n_rollouts=4, rollout_freq=5, **kwargs))
        model.learn(160, callback=callbacks)
        buffer = model.replay_buffer
        n, k = buffer.size(), buffer.imagined_size()
        assert k > 0
        return {
            "obs": buffer.observations[:n].copy(),
            "actions": buffer.actions[:n].copy(),
            "imagined_obs": buffer.imagined_observations[:k].copy(),
            "imagined_next_obs": buffer.imagined_next_observations[:k].copy(),
            "imagined_actions": buffer.imagined_actions[:k].copy(),
            "imagined_rewards": buffer.imagined_rewards[:k].copy(),
        }

    first, second, other = buffers(0), buffers(0), buffers(1)
    for key in first:
        np.testing.assert_array_equal(first[key], second[key], err_msg=key)
    assert not np.array_equal(first["imagined_next_obs"][:10], other["imagined_next_obs"][:10])


def test_expansion_of_the_fitted_reward_beside_the_envs_own(tmp_path) -> None:
    """expansion_reward="fit": KL-iLQG expands the quadratic reward fit (a smooth surrogate of Peg's stepped success
    bonus), imagined steps still get the env's reward; saved and loaded with the option."""
    env = gym.make("sb3_naf/Peg-v0")
    rng = np.random.default_rng(0)
    obs, act, rew = [], [], []
    for episode in range(6):
        o, _ = env.reset(seed=episode)
        episode_obs, episode_act, episode_rew = [o], [], []
        for _ in range(100):
            a = rng.uniform(-0.3, 0.3, size=3).astype(np.float32)
            o, r, *_ = env.step(a)
            episode_obs.append(o), episode_act.append(a), episode_rew.append(r)
        obs.append(episode_obs), act.append(episode_act), rew.append(episode_rew)
    obs, act, rew = np.array(obs), np.array(act, dtype=np.float64), np.array(rew)
    exact = TVLGModel.from_env(env, seed=0).fit(obs, act, rew)
    fitted = TVLGModel.from_env(env, seed=0, expansion_reward="fit").fit(obs, act, rew)
    assert not exact.reward_quadratic and fitted.reward_quadratic and fitted.reward_fn is not None
    states = fitted.states_from_observations(obs[0, :100], np.arange(100))
    z = np.concatenate([obs[0, :100], np.clip(act[0], -1, 1)], axis=1)
    expansion = fitted.reward_expansion(states, act[0])
    np.testing.assert_allclose(expansion.rx, (fitted.reward_g + z @ fitted.reward_H)[:, :13], rtol=1e-12, atol=1e-12)
    assert not np.allclose(exact.reward_expansion(states, act[0]).rx, expansion.rx)
    # the imagined rewards: the env's own, for both
    step = fitted.step(states, act[0])
    np.testing.assert_allclose(step.rewards, exact.step(states, act[0]).rewards, rtol=0, atol=0)
    fitted.save(tmp_path / "peg.npz")
    loaded = TVLGModel.load(tmp_path / "peg.npz")
    assert loaded.expansion_reward == "fit"
    np.testing.assert_array_equal(loaded.reward_expansion(states, act[0]).rx, expansion.rx)
    with pytest.raises(ValueError, match="expansion_reward"):
        TVLGModel(3, 1, expansion_reward="quadratic")
