"""MBPO's recipe as one call: its schedule, its ensemble, its rollout-length schedule."""

import pytest
from stable_baselines3 import SAC

from sb3_naf import NAF
from sb3_naf.callbacks import mbpo, mbpo_rollout_length, mbpo_task_kwargs
from sb3_naf.dynamics import EnsembleModel


def test_mbpo_rollout_length_grows_linearly_between_its_epochs() -> None:
    length = mbpo_rollout_length(20, 100, 1, 15)
    assert [length(t) for t in (0, 20_000, 60_000, 100_000, 500_000)] == [1, 1, 8, 15, 15]
    with pytest.raises(ValueError):
        mbpo_rollout_length(first_length=0)


@pytest.mark.parametrize("algorithm", [SAC, NAF])
def test_mbpo_builds_the_recipe_and_trains_on_mixed_minibatches(algorithm) -> None:
    model, callback = mbpo(
        "InvertedPendulum-v5",
        algorithm=algorithm,
        rollout_length=2,
        n_rollouts=8,
        gradient_steps=2,
        model_train_freq=50,
        learning_starts=40,
        ensemble_kwargs={"n_members": 3, "n_elites": 2, "hidden_sizes": (16,)},
        seed=0,
        batch_size=20,
        policy_kwargs={"net_arch": [16]},
    )
    assert model.gradient_steps == 2 and model.replay_buffer.schedule.real_ratio == 0.05
    assert isinstance(callback.dynamics, EnsembleModel) and callback.dynamics.n_members == 3
    model.learn(100, callback=callback)
    schedule = model.replay_buffer.schedule
    assert callback.n_model_fits >= 1 and schedule.n_imagined_sampled > 0
    # every minibatch: round(0.05 * 20) = 1 real row and 19 imagined ones, once imagined rows exist (all real before)
    mixed, remainder = divmod(schedule.n_imagined_sampled, 19)
    assert remainder == 0 and schedule.n_imagined_minibatches == 0
    assert schedule.n_real_sampled == mixed * 1 + schedule.n_real_minibatches * 20
    # the wall-time counters of the benchmarks' "model fit s" columns
    assert callback.fit_seconds > 0 and callback.rollout_seconds > 0


def test_fit_and_rollout_seconds_survive_save_and_load(tmp_path) -> None:
    from sb3_naf.callbacks import ImaginationRolloutCallback

    model, callback = mbpo(
        "InvertedPendulum-v5",
        rollout_length=1,
        n_rollouts=4,
        gradient_steps=1,
        model_train_freq=30,
        learning_starts=30,
        ensemble_kwargs={"n_members": 2, "n_elites": 1, "hidden_sizes": (8,)},
        seed=0,
        batch_size=16,
        policy_kwargs={"net_arch": [8]},
    )
    model.learn(70, callback=callback)
    callback.save(str(tmp_path / "imagination"))
    fresh = ImaginationRolloutCallback(EnsembleModel.from_env(model.get_env(), n_members=2, n_elites=1, hidden_sizes=(8,)))
    fresh.load(str(tmp_path / "imagination"))
    assert fresh.fit_seconds == callback.fit_seconds > 0
    assert fresh.rollout_seconds == callback.rollout_seconds > 0


def test_mbpo_task_settings_are_mbpos_per_task_configs() -> None:
    """MBPO's examples/config/inverted_pendulum.py: 10 updates per step, target entropy -0.05, 500 initial steps,
    rollouts of 1 step, an imagined store of one 250-step epoch of 400 rollouts per step."""
    kwargs = mbpo_task_kwargs("InvertedPendulum-v5")
    model, callback = mbpo("InvertedPendulum-v5", seed=0, **kwargs)
    assert isinstance(model, SAC) and model.gradient_steps == 10 and model.learning_starts == 500
    assert model.target_entropy == -0.05 and callback.rollout_length == 1
    assert model.replay_buffer.imagined_buffer_size == 250 * 400
    hopper = mbpo_task_kwargs("Hopper-v5")
    assert hopper["gradient_steps"] == 20 and [hopper["rollout_length"](t) for t in (0, 60_000, 10**6)] == [1, 8, 15]
    assert mbpo_task_kwargs("Walker2d-v5") == {}


def test_naf_imagination_builds_the_measured_ensemble_configuration_and_imagines() -> None:
    from sb3_naf.callbacks import naf_imagination

    model, callback = naf_imagination(
        "Reacher-v5",
        ensemble_kwargs={"n_members": 3, "n_elites": 2, "hidden_sizes": (16,)},
        callback_kwargs={"model_train_freq": 60},
        seed=0,
        learning_starts=60,
        batch_size=16,
        policy_kwargs={"net_arch": [16]},
    )
    assert isinstance(model, NAF) and model.gradient_steps == 1
    schedule = model.replay_buffer.schedule
    assert schedule.imagined_per_real == 5 and schedule.spread_tau and model.tau == pytest.approx(0.005)
    ensemble = callback.dynamics
    assert isinstance(ensemble, EnsembleModel) and ensemble.deterministic and ensemble.reward_source == "known"
    assert callback.rollout_length == callback.n_rollouts == callback.rollout_freq == 5
    assert callback.max_disagreement == 0.05
    model.learn(150, callback=callback)
    assert callback.n_model_fits >= 1 and callback.n_transitions > 0 and schedule.n_imagined_sampled > 0


def test_naf_imagination_on_the_true_model_and_on_an_env_without_a_known_reward() -> None:
    from sb3_naf.callbacks import naf_imagination

    model, callback = naf_imagination("Reacher-v5", dynamics="true", seed=0)
    assert callback.dynamics_arg == "true" and callback.rollout_length == 10 and callback.max_disagreement is None
    assert model.replay_buffer.schedule.imagined_per_real == 10
    _, learned = naf_imagination("Pendulum-v1", ensemble_kwargs={"hidden_sizes": (8,)}, seed=0)
    assert learned.dynamics.reward_source is None  # Pendulum's reward is not a function of its observations here
    with pytest.raises(ValueError, match="dynamics"):
        naf_imagination("Reacher-v5", dynamics="tvlg")
