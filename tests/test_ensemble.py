"""EnsembleModel: it learns Reacher-v5's one-step dynamics, saves and loads exactly, is seeded, chooses elites by
held-out error and keeps each member's best weights, refuses what it cannot model, its derivatives match finite
differences (and iLQG plans on it), its termination rules match the envs', and it reads SB3 replay buffers in env
units."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.env_util import make_vec_env

from sb3_naf.control.ilqg import ILQG
from sb3_naf.dynamics import EnsembleModel
from sb3_naf.dynamics.ensemble import observation_termination_fn
from sb3_naf.dynamics.rewards import never_terminates

#: A small ensemble that fits Reacher-v5 in about two seconds on one core.
SMALL = {"n_members": 3, "n_elites": 2, "hidden_sizes": (64, 64), "learning_rate": 3e-3}


def collect(env_id: str, n: int, seed: int, **make_kwargs) -> dict[str, np.ndarray]:
    """n random-action transitions (episodes reset on termination or truncation)."""
    env = gym.make(env_id, **make_kwargs)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    rows: dict[str, list] = {"obs": [], "actions": [], "next_obs": [], "rewards": [], "terminated": []}
    for _ in range(n):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        for key, value in zip(rows, (obs, action, next_obs, reward, terminated), strict=True):
            rows[key].append(value)
        obs = env.reset()[0] if terminated or truncated else next_obs
    env.close()
    return {key: np.array(value) for key, value in rows.items()}


def fit_args(data: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
    return data["obs"], data["actions"], data["next_obs"], data["rewards"]


@pytest.fixture(scope="module")
def reacher_data() -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """6000 training transitions (seed 0) and 2000 held-out ones from other episodes (seed 1)."""
    return collect("Reacher-v5", 6000, seed=0), collect("Reacher-v5", 2000, seed=1)


@pytest.fixture(scope="module")
def reacher_model(reacher_data) -> tuple[EnsembleModel, dict]:
    """A small ensemble fitted on the training transitions (shared: tests that change it work on a loaded copy)."""
    th.set_num_threads(1)
    env = gym.make("Reacher-v5")
    model = EnsembleModel.from_env(env, **SMALL, seed=0, device="cpu")
    stats = model.fit(*fit_args(reacher_data[0]), max_epochs=30)
    return model, stats


def copy_of(model: EnsembleModel, tmp_path, **load_kwargs) -> EnsembleModel:
    path = tmp_path / "copy.pt"
    model.save(path)
    return EnsembleModel.load(path, device="cpu", **load_kwargs)


# ---------------------------------------------------------------------------------------------------------------------
def test_reacher_one_step_error_beats_no_change(reacher_data, reacher_model) -> None:
    _, test = reacher_data
    model, stats = reacher_model
    predicted, rewards = model.predict(test["obs"], test["actions"])
    model_mse = float(np.mean((predicted - test["next_obs"]) ** 2))
    no_change_mse = float(np.mean((test["obs"] - test["next_obs"]) ** 2))
    reward_mse = float(np.mean((rewards - test["rewards"]) ** 2))
    print(
        f"Reacher-v5 one-step next_obs MSE: model {model_mse:.4f}, no change {no_change_mse:.4f}, "
        f"ratio {model_mse / no_change_mse:.3f}; reward MSE {reward_mse:.4f} (variance {np.var(test['rewards']):.4f}); "
        f"fit {stats['fit_time']:.2f} s, {stats['epochs']} epochs"
    )
    assert model_mse < 0.2 * no_change_mse
    assert reward_mse < 0.1 * np.var(test["rewards"])
    assert np.all(np.diff(stats["train_nll_history"][:5]) < 0)  # the NLL falls in the first epochs
    # per dimension, against the change itself: the joint angles' cos (dims 0-1) are predicted to 0.11 and 0.07 of
    # their change; with the constant target position (dims 4-5) in the loss they would be 0.23 and 0.34, as its NLL
    # pulls the shared layers to those outputs (MBPO's 4 x 200 ensemble: benchmarks/results/ensemble_constant_outputs.md)
    change = test["next_obs"] - test["obs"]
    relative = np.sqrt(np.mean((predicted - test["next_obs"]) ** 2, axis=0) / np.mean(change**2, axis=0).clip(1e-24))
    assert np.all(relative[:2] < 0.17), relative


def test_save_load_reproduces_predictions_and_samples(reacher_data, reacher_model, tmp_path) -> None:
    model, _ = reacher_model
    test = reacher_data[1]
    loaded = copy_of(model, tmp_path)
    x, u = test["obs"][:50], test["actions"][:50]
    for a, b in zip(model.predict(x, u, return_variance=True), loaded.predict(x, u, return_variance=True), strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(model.linearize(x[:5], u[:5]), loaded.linearize(x[:5], u[:5]), strict=True):
        np.testing.assert_array_equal(a, b)
    model.seed(3)
    loaded.seed(3)
    for a, b in zip(model.step(x, u), loaded.step(x, u), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(model.elites, loaded.elites)
    assert loaded.user_seeded and loaded.env_id == "Reacher-v5" and loaded.termination_fn is never_terminates

    # A custom termination function is not saved: load() asks for it.
    custom = EnsembleModel(model.observation_space, model.action_space, **SMALL, termination_fn=lambda o: o[:, 0] > 0)
    custom.fit(*fit_args(reacher_data[0]), max_epochs=0)
    path = tmp_path / "custom.pt"
    custom.save(path)
    with pytest.raises(ValueError, match="termination_fn"):
        EnsembleModel.load(path)
    back = EnsembleModel.load(path, termination_fn=lambda o: o[:, 0] > 0)
    result = back.step(x, u)
    np.testing.assert_array_equal(result.terminated, result.next_states[:, 0] > 0)
    assert not back.user_seeded


def test_same_seed_same_fit_and_samples(reacher_data) -> None:
    data = {key: value[:1000] for key, value in reacher_data[0].items()}
    space_args = (gym.spaces.Box(-np.inf, np.inf, (10,)), gym.spaces.Box(-1.0, 1.0, (2,)))

    def fitted(seed: int | None) -> tuple[EnsembleModel, dict]:
        model = EnsembleModel(*space_args, **SMALL, termination_fn=never_terminates, seed=seed, device="cpu")
        return model, model.fit(*fit_args(data), max_epochs=3)

    (m1, s1), (m2, s2), (m3, _) = fitted(1), fitted(1), fitted(2)
    for key, value in m1.network.state_dict().items():
        assert th.equal(value, m2.network.state_dict()[key])
    assert not th.equal(m1.network.layers[0].weight, m3.network.layers[0].weight)
    np.testing.assert_array_equal(s1["holdout_mse_history"], s2["holdout_mse_history"])
    x, u = data["obs"][:100], data["actions"][:100]
    np.testing.assert_array_equal(m1.step(x, u).next_states, m2.step(x, u).next_states)
    # Samples differ from the mean and between calls, and seed() replays them.
    first = m1.step(x, u).next_states
    assert not np.array_equal(first, m1.step(x, u).next_states)
    assert not np.allclose(first, m1.predict(x, u)[0])
    m1.seed(5)
    again = m1.step(x, u).next_states
    m1.seed(5)
    np.testing.assert_array_equal(again, m1.step(x, u).next_states)
    assert m1.user_seeded and not fitted(None)[0].user_seeded


def test_step_samples_the_elite_mixture(reacher_data, reacher_model, tmp_path) -> None:
    model = copy_of(reacher_model[0], tmp_path)
    x = np.repeat(reacher_data[1]["obs"][:1], 20_000, axis=0)
    u = np.repeat(reacher_data[1]["actions"][:1], 20_000, axis=0)
    mean, _, var, reward_var = model.predict(x[:1], u[:1], return_variance=True)
    samples = model.step(x, u)
    # A random elite, then its Gaussian: the samples have the mixture's mean and variance (aleatoric + epistemic).
    # (+ 1e-12: the constant target position, variance 0, differs by float rounding only)
    assert np.all(np.abs(samples.next_states.mean(0) - mean[0]) <= 4 * np.sqrt(var[0] / len(x)) + 1e-12)
    np.testing.assert_allclose(samples.next_states.var(0), var[0], rtol=0.1, atol=1e-20)
    np.testing.assert_allclose(samples.rewards.var(), reward_var[0], rtol=0.1)
    # the varying outputs have a variance, the constant ones (the target position, dims 4-5) none
    learned = model.learned_outputs[: x.shape[1]].numpy()
    np.testing.assert_array_equal(learned, [True] * 4 + [False] * 2 + [True] * 4)
    assert np.all(var[:, learned] > 0) and np.all(var[:, ~learned] == 0)
    model.deterministic = True
    np.testing.assert_array_equal(model.step(x[:3], u[:3]).next_states, model.predict(x[:3], u[:3])[0])


def test_elites_by_holdout_error_and_best_weights_kept(reacher_data, reacher_model, tmp_path) -> None:
    model, _ = reacher_model
    train, test = reacher_data
    # A member whose output layer is wrecked must have the largest held-out error and drop out of the elites.
    spoilt = copy_of(model, tmp_path)
    bad = int(spoilt.elites[0])
    with th.no_grad():
        spoilt.network.layers[-1].weight[bad] += 1.0
    stats = spoilt.fit(*fit_args(train), max_epochs=0)
    assert stats["epochs"] == 0 and bad not in spoilt.elites
    assert int(np.argmax(stats["holdout_mse"])) == bad
    np.testing.assert_array_equal(spoilt.elites, np.sort(np.argsort(stats["holdout_mse"])[: spoilt.n_elites]))

    # Training that only makes things worse (a huge step size) ends after `patience` epochs with the weights restored.
    worse = copy_of(model, tmp_path)
    for group in worse.optimizer.param_groups:
        group["lr"] = 0.1
    stats = worse.fit(*fit_args(train), max_epochs=20, patience=2)
    assert stats["epochs"] == 2 and np.all(stats["best_epoch"] == 0)
    assert np.all(stats["holdout_mse_history"][1:] > stats["holdout_mse_history"][0])
    x, u = test["obs"][:100], test["actions"][:100]
    np.testing.assert_array_equal(worse.predict(x, u)[0], model.predict(x, u)[0])


@pytest.mark.parametrize(
    "observation_space, action_space",
    [
        (spaces.Dict({"a": spaces.Box(-1, 1, (2,))}), spaces.Box(-1, 1, (1,))),
        (spaces.Box(0, 255, (3, 8, 8), np.uint8), spaces.Box(-1, 1, (1,))),
        (spaces.Box(-1, 1, (3,)), spaces.Discrete(3)),
        (spaces.Box(-1, 1, (3,)), spaces.Box(-1, 1, (2, 2))),
    ],
)
def test_refuses_spaces(observation_space, action_space) -> None:
    with pytest.raises(ValueError, match="flat Box"):
        EnsembleModel(observation_space, action_space, termination_fn=never_terminates)


@pytest.mark.filterwarnings("ignore:.*precision lowered")  # DtypeObservation's float64 -> float32 Box
def test_errors(reacher_data, reacher_model, tmp_path) -> None:
    model, _ = reacher_model
    obs_space, act_space = model.observation_space, model.action_space
    with pytest.raises(ValueError, match="termination_fn"):
        EnsembleModel(obs_space, act_space)
    with pytest.raises(ValueError, match="termination_fn"):
        EnsembleModel.from_env(gym.make("InvertedDoublePendulum-v5"))
    # A wrapper that changes the observations: the rule on raw observations would not apply.
    with pytest.raises(ValueError, match="termination_fn"):
        EnsembleModel.from_env(gym.wrappers.DtypeObservation(gym.make("Hopper-v5"), np.float32))
    with pytest.raises(ValueError, match="n_elites"):
        EnsembleModel(obs_space, act_space, n_members=2, n_elites=3, termination_fn=never_terminates)
    fresh = EnsembleModel(obs_space, act_space, **SMALL, termination_fn=never_terminates)
    with pytest.raises(RuntimeError, match="fit"):
        fresh.predict(np.zeros((1, 10)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match=r"\(B, 10\)"):
        model.predict(np.zeros((4, 9)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"\(B, 10\)"):
        model.linearize(np.zeros((4, 10)), np.zeros((3, 2)))
    train = reacher_data[0]
    with pytest.raises(ValueError, match="rewards"):
        fresh.fit(train["obs"], train["actions"], train["next_obs"], train["rewards"][:-1])
    bad_obs = train["obs"].copy()
    bad_obs[3, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        fresh.fit(bad_obs, train["actions"], train["next_obs"], train["rewards"])
    with pytest.raises(ValueError, match="too few"):
        fresh.fit(train["obs"][:2], train["actions"][:2], train["next_obs"][:2], train["rewards"][:2])
    buffer = ReplayBuffer(100, obs_space, act_space, optimize_memory_usage=True, handle_timeout_termination=False)
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        fresh.fit_replay_buffer(buffer)
    with pytest.raises(ValueError, match="format"):
        th.save({"format": 0}, tmp_path / "other.pt")
        EnsembleModel.load(tmp_path / "other.pt")


# ---------------------------------------------------------------------------------------------------------------------
def test_derivatives_match_finite_differences(reacher_data, reacher_model) -> None:
    model, _ = reacher_model
    test = reacher_data[1]
    x, u = test["obs"][:6], 0.5 * test["actions"][:6]  # inside the bounds, where the clamp has no kink
    n, m = model.state_dim, model.action_dim
    a_mat, b_mat = model.linearize(x, u)
    assert a_mat.shape == (6, n, n) and b_mat.shape == (6, n, m)
    exp = model.reward_expansion(x, u)
    assert exp.rx.shape == (6, n) and exp.ru.shape == (6, m)
    assert exp.rxx.shape == (6, n, n) and exp.ruu.shape == (6, m, m) and exp.rux.shape == (6, m, n)
    np.testing.assert_allclose(exp.r, model.predict(x, u)[1], atol=1e-5)

    eps = 1e-3
    fd_next = np.empty((6, n, n + m))
    fd_reward = np.empty((6, n + m))
    fd_grad = np.empty((6, n + m, n + m))
    for k in range(n + m):
        d = np.zeros(n + m)
        d[k] = eps
        plus, minus = model.predict(x + d[:n], u + d[n:]), model.predict(x - d[:n], u - d[n:])
        fd_next[:, :, k] = (plus[0] - minus[0]) / (2 * eps)
        fd_reward[:, k] = (plus[1] - minus[1]) / (2 * eps)
        ep, em = model.reward_expansion(x + d[:n], u + d[n:]), model.reward_expansion(x - d[:n], u - d[n:])
        fd_grad[:, :, k] = (np.concatenate([ep.rx, ep.ru], 1) - np.concatenate([em.rx, em.ru], 1)) / (2 * eps)
    # predict runs in float32 (rounding / eps ~ 1e-4), the derivatives in float64.
    np.testing.assert_allclose(a_mat, fd_next[:, :, :n], atol=2e-3)
    np.testing.assert_allclose(b_mat, fd_next[:, :, n:], atol=2e-3)
    assert np.abs(a_mat - np.eye(n)).max() > 1e-2  # not the identity: the model moves the state
    np.testing.assert_allclose(np.concatenate([exp.rx, exp.ru], 1), fd_reward, atol=2e-3)
    hess = np.block([[exp.rxx, exp.rux.transpose(0, 2, 1)], [exp.rux, exp.ruu]])
    np.testing.assert_allclose(hess, hess.transpose(0, 2, 1), atol=1e-10)
    np.testing.assert_allclose(hess, fd_grad, atol=1e-4, rtol=1e-4)


def test_ilqg_plans_on_the_learned_model(reacher_data, reacher_model, tmp_path) -> None:
    planner_model = copy_of(reacher_model[0], tmp_path)
    planner_model.deterministic = True  # the line search compares rollouts
    x0 = reacher_data[1]["obs"][0]
    result = ILQG(planner_model, horizon=10, max_iterations=5).solve(x0, np.zeros((10, 2)))
    assert result.states.shape == (11, 10) and result.actions.shape == (10, 2)
    assert not result.failed_backward
    assert np.all(np.diff(result.reward_history) >= 0)
    assert result.total_reward > result.reward_history[0]
    assert np.all(np.abs(result.actions) <= 1.0)


# ---------------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "env_id, make_kwargs",
    [
        ("InvertedPendulum-v5", {}),
        ("Hopper-v5", {}),
        ("Hopper-v5", {"healthy_angle_range": (-0.1, 0.1), "exclude_current_positions_from_observation": False}),
        ("Walker2d-v5", {}),
        ("Ant-v5", {"healthy_z_range": (0.5, 1.0)}),
    ],
)
def test_termination_rules_match_the_envs(env_id: str, make_kwargs: dict) -> None:
    data = collect(env_id, 300, seed=0, **make_kwargs)
    model = EnsembleModel.from_env(gym.make(env_id, **make_kwargs), **SMALL)
    assert data["terminated"].sum() >= 3  # the rule is exercised
    np.testing.assert_array_equal(model.termination_fn(data["next_obs"]), data["terminated"])


def test_termination_table() -> None:
    for env_id in ("Reacher-v5", "Pendulum-v1", "HalfCheetah-v5", "Swimmer-v5"):
        assert observation_termination_fn(env_id) is never_terminates
    assert observation_termination_fn("Hopper-v5", {"terminate_when_unhealthy": False}) is never_terminates
    assert observation_termination_fn("InvertedDoublePendulum-v5") is None
    rule = observation_termination_fn("InvertedPendulum-v5")
    assert rule is not None
    np.testing.assert_array_equal(rule(np.array([[0, 0.2, 0, 0], [0, -0.21, 0, 0], [np.nan, 0, 0, 0]])), [0, 1, 1])


def test_the_papers_domains_never_terminate(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every sb3_naf/ domain (none overrides the base class's rule) gets never_terminates, and an ensemble builds."""
    import sb3_naf.envs.peg as peg_module

    domains = [env_id for env_id in gym.registry if env_id.startswith("sb3_naf/")]
    assert {"sb3_naf/Peg-v0", "sb3_naf/CartpoleSwingup-v0", "sb3_naf/Reacher3FixedTarget-v0"} <= set(domains)
    for env_id in domains:
        assert observation_termination_fn(env_id) is never_terminates, env_id
    EnsembleModel.from_env(gym.make("sb3_naf/Reacher3FixedTarget-v0"), **SMALL)
    # a domain with a rule of its own is not assumed never to terminate
    subclass = type("TerminatingPeg", (peg_module.PegEnv,), {"terminated": lambda self, next_states: next_states[:, 0] > 0})
    monkeypatch.setattr(peg_module, "PegEnv", subclass)
    assert observation_termination_fn("sb3_naf/Peg-v0") is None


# ---------------------------------------------------------------------------------------------------------------------
def test_fit_replay_buffer_unscales_actions() -> None:
    # Pendulum-v1 (actions in [-2, 2]), two envs, a buffer of 150 rows filled with 200: it has wrapped.
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    agent = TD3("MlpPolicy", env, buffer_size=300, learning_starts=10_000, policy_kwargs={"net_arch": [8]}, seed=0)
    agent.learn(400)
    buffer = agent.replay_buffer
    assert buffer.full and buffer.pos == 50
    obs, actions, next_obs, rewards = EnsembleModel.replay_buffer_arrays(buffer)
    assert obs.shape == next_obs.shape == (300, 3) and actions.shape == (300, 1) and rewards.shape == (300,)
    assert np.abs(actions).max() <= 2.0 and np.abs(actions).max() > 1.5

    # Pendulum-v1: thdot' = thdot + (3 g / (2 l) sin th + 3 / (m l^2) u) dt, g = 10, m = l = 1, dt = 0.05.
    theta = np.arctan2(obs[:, 1], obs[:, 0])
    u = ((next_obs[:, 2] - obs[:, 2]) / 0.05 - 15.0 * np.sin(theta)) / 3.0
    free = np.abs(next_obs[:, 2]) < 7.99  # the speed clip at 8 hides u
    assert free.sum() > 200
    np.testing.assert_allclose(u[free], actions[free, 0], atol=1e-3)
    angle = (theta + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(rewards, -(angle**2 + 0.1 * obs[:, 2] ** 2 + 0.001 * actions[:, 0] ** 2), atol=1e-4)

    # Oldest row first, env columns inside a row: within each env's column the transitions chain up.
    per_env_obs, per_env_next = obs.reshape(150, 2, 3), next_obs.reshape(150, 2, 3)
    np.testing.assert_array_equal(per_env_obs[1:], per_env_next[:-1])
    recent = EnsembleModel.replay_buffer_arrays(buffer, n_recent=20)
    np.testing.assert_array_equal(recent[1], actions[-40:])

    model = EnsembleModel.from_env(env, **SMALL, seed=0)
    stats = model.fit_replay_buffer(buffer, max_epochs=2)
    assert stats["n_train"] + stats["n_holdout"] == 300 and model.fitted
    assert model.step(obs[:5], actions[:5]).next_states.shape == (5, 3)


def test_constant_outputs_are_left_out_of_the_fit() -> None:
    """An output that never changes in the data (Reacher-v5's target position) is not fitted: predicted as its
    constant with variance 0 (the loss side: test_reacher_one_step_error_beats_no_change)."""
    rng = np.random.default_rng(0)
    n = 2000
    obs = np.column_stack([rng.normal(size=n), rng.normal(size=n), np.full(n, 0.3)])
    act = rng.uniform(-1, 1, size=(n, 1))
    next_obs = obs + np.column_stack([0.1 * obs[:, 1] * act[:, 0], 0.1 * act[:, 0], np.zeros(n)])
    rewards = -obs[:, 0] ** 2
    model = EnsembleModel(
        spaces.Box(-np.inf, np.inf, (3,)),
        spaces.Box(-1, 1, (1,)),
        n_members=2,
        n_elites=2,
        hidden_sizes=(32, 32),
        termination_fn=never_terminates,
        seed=0,
    )
    model.fit(obs, act, next_obs, rewards, max_epochs=15)
    np.testing.assert_array_equal(model.learned_outputs.numpy(), [True, True, False, True])
    mean, _, var, _ = model.predict(obs[:50], act[:50], return_variance=True)
    np.testing.assert_array_equal(mean[:, 2], obs[:50, 2])
    assert np.all(var[:, 2] == 0) and np.all(var[:, :2] > 0)
    assert model.disagreement(obs[:50], act[:50]).min() > 0  # averaged over the varying outputs only
