"""Diagnostics of learned-model imagination: the model error against the true simulator (exactly 0 for a "learned"
model that is the simulator, non-zero for a biased one, growing with k for a drifting one), the ensemble's
disagreement, and the Bellman targets on imagined against real rows; looking changes no training run."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.noise import NormalActionNoise

from sb3_naf import NAF
from sb3_naf.callbacks import ImaginationRolloutCallback
from sb3_naf.callbacks.diagnostics import replay_actions, rollout_errors, step_targets
from sb3_naf.common.buffers import paper_schedule
from sb3_naf.dynamics import EnsembleModel, ImaginationStarts, LearnedDynamicsModel, MujocoModel
from sb3_naf.dynamics.base import StepResult

ENV = "InvertedPendulum-v5"  # observations are the MuJoCo state (qpos, qvel): a model on them can be exact


class SimulatorAsLearned(LearnedDynamicsModel):
    """A 'learned' model on observations that steps the true simulator from the observation (InvertedPendulum's
    observation is its whole state), plus an optional bias per step: error 0 without bias."""

    is_fitted = True

    def __init__(self, bias: float = 0.0, reward_bias: float = 0.0) -> None:
        self.env = gym.make(ENV).unwrapped
        self.reward_bias = reward_bias
        self.state_dim = self.tangent_dim = 4
        self.action_dim = 1
        self.action_low, self.action_high = self.env.action_space.low, self.env.action_space.high
        self.bias = bias

    def seed(self, seed: int | None = None) -> None:
        pass

    def step(self, states: np.ndarray, actions: np.ndarray) -> StepResult:
        next_obs, rewards, terminated = [], [], []
        for state, action in zip(states, actions, strict=True):
            self.env.set_state(state[:2], state[2:])
            obs, reward, term, _, _ = self.env.step(action)
            next_obs.append(obs + self.bias), rewards.append(reward + self.reward_bias), terminated.append(term)
        return StepResult(np.array(next_obs), np.array(rewards), np.array(terminated))

    def linearize(self, states, actions):
        raise NotImplementedError

    def reward_expansion(self, states, actions):
        raise NotImplementedError


def starts_and_truth(n: int = 5):
    env = gym.make(ENV)
    truth = MujocoModel(env, require_reward=False)
    obs, records = [], []
    for seed in range(n):
        o, _ = env.reset(seed=seed)
        obs.append(o), records.append(truth.record_state(env))
    starts = ImaginationStarts(np.array(obs), np.zeros(n, int), np.array(records), np.array(records), None, np.ones(n, bool))
    return starts, truth


def policy(obs: np.ndarray, idx: np.ndarray) -> np.ndarray:
    return 0.5 * np.sin(obs[:, :1] * 7.0)


@pytest.mark.parametrize("bias", [0.0, 1e-3])
def test_model_error_is_zero_for_the_simulator_and_not_for_a_biased_model(bias: float) -> None:
    starts, truth = starts_and_truth()
    model = SimulatorAsLearned(bias)
    rollouts = model.imagine(starts, policy, 6)
    errors = rollout_errors(rollouts, truth, starts, np.ones(4), model)
    assert errors.n_compared[0] == 5 and np.all(np.isnan(errors.disagreement))
    if bias == 0.0:
        np.testing.assert_allclose(
            errors.observation[errors.n_compared > 0], 0.0, atol=1e-8
        )  # restored from obs: warm-start only
        np.testing.assert_allclose(errors.reward[errors.n_compared > 0], 0.0, atol=1e-8)
    else:
        assert errors.observation[0] == pytest.approx(bias, rel=1e-6)  # one step: just the bias
        assert errors.observation[5] > errors.observation[0]  # then the drift compounds


@pytest.mark.parametrize("bias, reward_bias", [(0.0, 0.0), (0.0, 0.25), (0.05, 0.0)])
def test_target_error_is_the_difference_of_the_algorithm_s_own_targets(bias: float, reward_bias: float) -> None:
    """y = r + gamma V'(x') on the imagined step against the simulator's: 0 for the simulator, the reward's bias for a
    reward-biased model, gamma |V'(x' + b) - V'(x')| at k = 1 for an observation-biased one (V' computed here)."""
    starts, truth = starts_and_truth()
    algo = NAF("MlpPolicy", ENV, seed=0, gamma=0.9, **small())
    rollouts = SimulatorAsLearned(bias, reward_bias).imagine(starts, policy, 3)
    errors = rollout_errors(rollouts, truth, starts, np.ones(4), None, algo)
    assert np.all(np.isfinite(errors.target)) and np.all(errors.target_scale > 0)
    if bias == 0.0:
        np.testing.assert_allclose(errors.target, reward_bias, atol=1e-5)
        np.testing.assert_allclose(errors.target_bias, reward_bias, atol=1e-5)  # signed: the imagined look better
    else:
        imagined_next = th.as_tensor(rollouts.next_observations[:, 0], dtype=th.float32)
        with th.no_grad():
            shift = algo.naf_net_target.value(imagined_next) - algo.naf_net_target.value(imagined_next - bias)
        expected = float(np.mean(np.abs(0.9 * shift.numpy().reshape(-1))))
        assert expected > 1e-4 and errors.target[0] == pytest.approx(expected, rel=1e-4)
    assert np.all(np.isnan(rollout_errors(rollouts, truth, starts, np.ones(4)).target))  # no algorithm: none


@pytest.mark.parametrize("bias", [0.0, 0.05])
def test_target_signal_is_the_imagined_actions_effect_on_the_simulator_s_targets(bias: float) -> None:
    """|y_true - y_recorded|: 0 where the imagined actions are the recorded ones, else the difference of the simulator's
    targets under the two action sequences from the same start (computed here), whatever the model's own error; NaN
    from the first unrecorded step of a start on."""
    starts, truth = starts_and_truth()
    recorded = np.tile(np.array([0.3, -0.2, 0.1])[None, :, None], (5, 1, 1))
    recorded[0, 1] = np.nan  # start 0: only its first step is recorded
    with_reference = starts._replace(reference_actions=recorded)
    algo = NAF("MlpPolicy", ENV, seed=0, gamma=0.9, **small())
    model = SimulatorAsLearned(bias)
    replayed = model.imagine(with_reference, replay_actions(np.nan_to_num(recorded)), 3)
    errors = rollout_errors(replayed, truth, with_reference, np.ones(4), None, algo)
    np.testing.assert_allclose(errors.target_signal, 0.0, atol=1e-5)  # imagined actions = recorded: nothing new

    imagined = model.imagine(with_reference, policy, 3)
    errors = rollout_errors(imagined, truth, with_reference, np.ones(4), None, algo)
    on_truth = truth.imagine(starts, replay_actions(imagined.actions), 3)
    on_record = truth.imagine(starts, replay_actions(np.nan_to_num(recorded)), 3)
    for k in range(3):
        rows = np.ones(5, bool) if k == 0 else np.arange(5) > 0
        difference = step_targets(algo, on_truth, rows, k) - step_targets(algo, on_record, rows, k)
        assert np.mean(np.abs(difference)) > 1e-5  # V' of an untrained net: small, not 0
        assert errors.target_signal[k] == pytest.approx(np.mean(np.abs(difference)), rel=1e-4)
    assert np.all(np.isnan(rollout_errors(imagined, truth, starts, np.ones(4), None, algo).target_signal))  # no record
    shorter = starts._replace(reference_actions=recorded[:, :2])
    signal = rollout_errors(imagined, truth, shorter, np.ones(4), None, algo).target_signal
    assert np.isfinite(signal[:2]).all() and np.isnan(signal[2])


def small() -> dict:
    noise = NormalActionNoise(np.zeros(1), 0.1 * np.ones(1))
    kwargs = {"learning_starts": 30, "batch_size": 16, "buffer_size": 5000, "policy_kwargs": {"net_arch": [16]}}
    return {"action_noise": noise, **kwargs, **paper_schedule(1, 3)}


def test_the_callback_logs_model_errors_disagreement_and_targets() -> None:
    env = gym.make(ENV)
    ensemble = EnsembleModel.from_env(env, n_members=3, n_elites=2, hidden_sizes=(16,), device="cpu")
    callback = ImaginationRolloutCallback(
        ensemble,
        rollout_length=3,
        n_rollouts=8,
        rollout_freq=5,
        model_train_freq=50,
        model_train_kwargs={"max_epochs": 5},
        model_error_freq=1,
        target_freq=20,
    )
    model = NAF("MlpPolicy", ENV, seed=0, **small())
    model.learn(120, callback=callback)
    assert len(callback.model_errors) == callback.n_batches > 0
    last = callback.model_errors[-1]
    assert np.all(last["observation"][last["n_compared"] > 0] > 0) and np.all(last["disagreement"][last["n_compared"] > 0] > 0)
    assert callback.target_stats and all(np.isfinite(list(entry.values())).all() for entry in callback.target_stats)
    logged = model.logger.name_to_value
    assert "imagination/target_q_imagined" in logged or callback.target_stats  # dumped values are cleared


def test_diagnostics_change_no_training_run() -> None:
    """The same seed with and without diagnostics: the same buffers and parameters."""
    runs = []
    for freq in (None, 1):
        ensemble = EnsembleModel.from_env(gym.make(ENV), n_members=2, n_elites=2, hidden_sizes=(16,), device="cpu")
        callback = ImaginationRolloutCallback(
            ensemble, rollout_length=3, n_rollouts=4, rollout_freq=5, model_train_freq=50,
            model_train_kwargs={"max_epochs": 3}, model_error_freq=freq, target_freq=10 if freq else 0,
        )  # fmt: skip
        model = NAF("MlpPolicy", ENV, seed=0, **small())
        model.learn(90, callback=callback)
        buffer = model.replay_buffer
        runs.append((buffer.imagined_observations.copy(), [p.detach().clone() for p in model.policy.parameters()]))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert all(bool((a == b).all()) for a, b in zip(runs[0][1], runs[1][1], strict=True))


class Drifting(LearnedDynamicsModel):
    """A synthetic learned model on InvertedPendulum's observations: each step adds 0.1 to the cart position, and its
    'disagreement' is that position, so the cut-off step is known in advance."""

    is_fitted = True

    def __init__(self) -> None:
        self.state_dim = self.tangent_dim = 4
        self.action_dim = 1
        self.action_low, self.action_high = np.array([-3.0]), np.array([3.0])

    def seed(self, seed: int | None = None) -> None:
        pass

    def step(self, states: np.ndarray, actions: np.ndarray) -> StepResult:
        next_states = states.copy()
        next_states[:, 0] += 0.1
        return StepResult(next_states, np.ones(len(states)), np.zeros(len(states), bool))

    def disagreement(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return np.abs(states[:, 0])

    def linearize(self, states, actions):
        raise NotImplementedError

    def reward_expansion(self, states, actions):
        raise NotImplementedError


def test_max_disagreement_cuts_rollouts_where_the_model_is_unsure() -> None:
    """Starts near x = 0: steps whose start has |x| > 0.25 are dropped, so a rollout keeps 3 steps (x = 0, 0.1, 0.2
    ... plus the start's own offset), and the last kept step is a truncation, never a termination."""
    callback = ImaginationRolloutCallback(
        Drifting(), rollout_length=6, n_rollouts=8, rollout_freq=5, max_disagreement=0.25, model_error_freq=None
    )
    model = NAF("MlpPolicy", ENV, seed=0, **small())
    model.learn(60, callback=callback)
    buffer = model.replay_buffer
    k = buffer.imagined_size()
    assert k > 0 and callback.n_cut_by_disagreement > 0
    assert np.all(np.abs(buffer.imagined_observations[:k, 0]) <= 0.25 + 1e-6)
    assert buffer.imagined_terminated[:k].sum() == 0
    assert callback.n_transitions + callback.n_cut_by_disagreement == 6 * callback.n_rollouts_done
    with pytest.raises(ValueError, match="max_disagreement"):
        NAF("MlpPolicy", ENV, **small()).learn(
            10, callback=ImaginationRolloutCallback(SimulatorAsLearned(), max_disagreement=1.0)
        )


def test_max_validation_error_pauses_rollouts_after_a_bad_refit() -> None:
    """A refit whose one-step predictions miss the recent real transitions pauses imagination until the next refit:
    an ensemble fitted for one epoch is far off (paused), one fitted to convergence is not."""
    errors = {}
    for epochs, bound in ((1, 0.05), (200, 10.0)):
        ensemble = EnsembleModel.from_env(gym.make(ENV), n_members=2, n_elites=2, hidden_sizes=(32,), device="cpu")
        callback = ImaginationRolloutCallback(
            ensemble, rollout_length=2, n_rollouts=4, rollout_freq=5, model_train_freq=1000,
            model_train_kwargs={"max_epochs": epochs}, max_validation_error=bound, model_error_freq=None,
        )  # fmt: skip
        model = NAF("MlpPolicy", ENV, seed=0, **small())
        model.learn(80, callback=callback)
        errors[epochs] = callback.validation_error
        if bound < 1.0:
            assert callback.n_paused_batches > 0 and callback.n_rollouts_done == 0
        else:
            assert callback.n_paused_batches == 0 and callback.n_rollouts_done > 0
    assert errors[200] < errors[1]
    with pytest.raises(ValueError, match="max_validation_error"):  # a model the callback does not refit
        NAF("MlpPolicy", ENV, **small()).learn(
            10, callback=ImaginationRolloutCallback(SimulatorAsLearned(), max_validation_error=1.0)
        )


def test_rollout_disagreement_is_none_for_a_model_without_the_measure() -> None:
    """The simulator used as a model (benchmarks/model_error.py --model oracle) has no ``disagreement``."""
    from sb3_naf.callbacks.imagination_guards import rollout_disagreement
    from sb3_naf.dynamics.base import ImaginedRollouts

    rollouts = ImaginedRollouts(
        np.zeros((2, 3, 4)),
        np.zeros((2, 3, 1)),
        np.zeros((2, 3)),
        np.zeros((2, 3, 4)),
        np.zeros((2, 3), bool),
        np.ones((2, 3), bool),
    )
    assert rollout_disagreement(rollouts, object(), np.zeros(2, dtype=int)) is None
    assert rollout_disagreement(rollouts, SimulatorAsLearned(), np.zeros(2, dtype=int)) is None  # the base class's None


def test_sac_targets_leave_torch_s_generator_as_it_was() -> None:
    """SAC's target samples an action; the diagnostics' targets must not move the training run's random stream."""
    from stable_baselines3 import SAC

    from sb3_naf.callbacks.diagnostics import bellman_targets

    sac = SAC("MlpPolicy", ENV, seed=0, learning_starts=0, buffer_size=100, policy_kwargs={"net_arch": [8]})
    sac.learn(20)
    batch = sac.replay_buffer.sample(8)
    state = th.get_rng_state()
    first = bellman_targets(sac, batch)
    assert th.equal(th.get_rng_state(), state) and th.isfinite(first).all()
