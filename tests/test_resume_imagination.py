"""Resume is go-on for imagination: learn(N), then save the model, its buffer and the callback, load all of it into
new objects and learn(M, reset_num_timesteps=False); against the same run continued in place. SB3's ``load`` resets
the env and re-seeds the global generators with the model's seed (its own behaviour, not carried by any save), so the
in-place run is given the same env reset (``set_env`` of a fresh env seeded alike) and both continuations start from
the same global generator states. Everything else must be carried: the schedule, the callback's counters and recent
episodes, its start-sampling stream, the ensemble's weights and stream, the buffers, and so the network parameters."""

import random
from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise

from sb3_naf import NAF
from sb3_naf.callbacks import ImaginationRolloutCallback
from sb3_naf.common.buffers import mbpo_schedule, paper_schedule
from sb3_naf.dynamics import EnsembleModel

ENV = "Reacher-v5"


def make_env():
    return make_vec_env(ENV, n_envs=1, seed=0)


def make_model(algo: str, schedule: dict):
    cls = {"naf": NAF, "td3": TD3}[algo]
    noise = NormalActionNoise(np.zeros(2), 0.1 * np.ones(2))
    kwargs = {"learning_starts": 20, "batch_size": 16, "buffer_size": 5000, "policy_kwargs": {"net_arch": [16]}}
    return cls("MlpPolicy", make_env(), seed=0, action_noise=noise, **kwargs, **schedule)


def make_callback(dynamics: str) -> ImaginationRolloutCallback:
    common = {"rollout_length": 3, "n_rollouts": 4, "rollout_freq": 5, "recent_episodes": 2}
    if dynamics == "true":
        return ImaginationRolloutCallback("true", **common)
    env = make_env()
    ensemble = EnsembleModel(
        env.observation_space,
        env.action_space,
        n_members=2,
        n_elites=2,
        hidden_sizes=(16,),
        env_id=ENV,
        device="cpu",
    )
    return ImaginationRolloutCallback(ensemble, model_train_freq=40, model_train_kwargs={"max_epochs": 3}, **common)


def same_generators() -> None:
    np.random.seed(123)
    th.manual_seed(123)
    random.seed(123)


def state_of(model, callback: ImaginationRolloutCallback) -> dict:
    buffer = model.replay_buffer
    k = buffer.imagined_size()
    starts = [
        (eid, [(s.observation.tobytes(), s.time_step, s.is_reset) for s in starts]) for eid, starts in callback._episodes
    ]
    return {
        "num_timesteps": model.num_timesteps,
        "n_updates": model._n_updates,
        "schedule": buffer.schedule.__getstate__(),
        "counters": (callback.n_transitions, callback.n_rollouts_done, callback.n_real_episodes, callback.n_model_fits),
        "episodes": starts,
        "imagined": buffer.imagined_observations[:k].tobytes() + buffer.imagined_actions[:k].tobytes(),
        "real": buffer.observations[: buffer.size()].tobytes() + buffer.actions[: buffer.size()].tobytes(),
        "params": [p.detach().clone() for p in model.policy.parameters()],
    }


def assert_same(first: dict, second: dict) -> None:
    for key in first:
        if key == "params":
            for a, b in zip(first[key], second[key], strict=True):
                assert th.equal(a, b), "network parameters differ"
        else:
            assert first[key] == second[key], key


@pytest.mark.parametrize(
    "algo,dynamics,schedule",
    [
        ("naf", "true", "paper"),
        ("td3", "true", "paper"),
        ("naf", "ensemble", "mbpo"),
    ],
)
def test_resumed_imagination_goes_on_as_the_uninterrupted_run(tmp_path: Path, algo: str, dynamics: str, schedule: str) -> None:
    schedules = {"paper": lambda: paper_schedule(1, 3, tau=0.005), "mbpo": lambda: mbpo_schedule(0.5, gradient_steps=2)}
    n, m = 100, 60  # two Reacher episodes, then a bit more than one

    # in place: learn(N), the env reset that a load does, learn(M) going on
    model = make_model(algo, schedules[schedule]())
    callback = make_callback(dynamics)
    model.learn(n, callback=callback)
    model.set_env(make_env())
    same_generators()
    model.learn(m, callback=callback, reset_num_timesteps=False)
    in_place = state_of(model, callback)

    # saved and loaded into new objects
    model = make_model(algo, schedules[schedule]())
    callback = make_callback(dynamics)
    model.learn(n, callback=callback)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    callback.save(str(tmp_path / "callback"))
    del model, callback
    cls = {"naf": NAF, "td3": TD3}[algo]
    loaded = cls.load(tmp_path / "model", env=make_env())
    loaded.load_replay_buffer(tmp_path / "buffer")
    restored = make_callback(dynamics).load(str(tmp_path / "callback"))
    same_generators()
    loaded.learn(m, callback=restored, reset_num_timesteps=False)
    resumed = state_of(loaded, restored)

    assert in_place["n_updates"] > 0 and in_place["counters"][1] > 0
    assert_same(in_place, resumed)


def test_a_callback_saved_and_loaded_keeps_its_state(tmp_path: Path) -> None:
    """The round trip itself: counters, the recent episodes with their simulator records, the start stream."""
    model = make_model("naf", paper_schedule(1, 3))
    callback = make_callback("true")
    model.learn(70, callback=callback)
    callback.save(str(tmp_path / "callback"))
    restored = make_callback("true").load(str(tmp_path / "callback"))
    assert restored.n_rollouts_done == callback.n_rollouts_done > 0
    assert restored.n_real_episodes == callback.n_real_episodes == 1
    for (eid_a, starts_a), (eid_b, starts_b) in zip(callback._episodes, restored._episodes, strict=True):
        assert eid_a == eid_b and len(starts_a) == len(starts_b)
        for a, b in zip(starts_a, starts_b, strict=True):
            np.testing.assert_array_equal(a.observation, b.observation)
            np.testing.assert_array_equal(a.record, b.record)
    assert restored.rng.integers(1 << 30) == callback.rng.integers(1 << 30)


@pytest.mark.parametrize("starts", ["agent", "controller"])
def test_resumed_tvlg_imagination_goes_on_as_the_uninterrupted_run(tmp_path: Path, starts: str) -> None:
    """ImR (TVLG): LearnedILQGCallback refits the TVLG model, ImaginationRolloutCallback imagines from it; both saved
    and loaded (the TVLG fit by the former, the model's sampling stream by the latter). ``controller``: iLQG-0.5
    episodes, and rollouts only from their states (controller_starts, agent_starts=False)."""
    import gymnasium as gym

    from sb3_naf.callbacks import LearnedILQGCallback
    from sb3_naf.dynamics import TVLGModel

    env_id, env_kwargs = "sb3_naf/Reacher3FixedTarget-v0", {"start_noise": 0.0, "max_episode_steps": 10}

    def env():
        return make_vec_env(env_id, n_envs=1, seed=0, env_kwargs=env_kwargs)

    def callbacks():
        tvlg = TVLGModel.from_env(gym.make(env_id, **env_kwargs))
        if starts == "agent":
            refit = LearnedILQGCallback(tvlg, ilqg_fraction=0.0, refit_every=2, store_episodes=4)
            return refit, ImaginationRolloutCallback(tvlg, rollout_length=3, n_rollouts=4, rollout_freq=2)
        refit = LearnedILQGCallback(tvlg, ilqg_fraction=0.5, refit_every=2, store_episodes=4)
        imagination = ImaginationRolloutCallback(
            tvlg, rollout_length=3, n_rollouts=4, rollout_freq=2, controller_starts=refit, agent_starts=False
        )
        return refit, imagination

    def model():
        noise = NormalActionNoise(np.zeros(3), 0.3 * np.ones(3))
        kwargs = {"learning_starts": 10, "batch_size": 16, "buffer_size": 5000, "policy_kwargs": {"net_arch": [16]}}
        return NAF("MlpPolicy", env(), seed=0, action_noise=noise, **kwargs, **paper_schedule(1, 3))

    n, m = 60, 40
    first = model()
    refit, imagination = callbacks()
    first.learn(n, callback=[refit, imagination])
    first.set_env(env())
    same_generators()
    first.learn(m, callback=[refit, imagination], reset_num_timesteps=False)
    in_place = state_of(first, imagination)

    second = model()
    refit, imagination = callbacks()
    second.learn(n, callback=[refit, imagination])
    second.save(tmp_path / "model")
    second.save_replay_buffer(tmp_path / "buffer")
    refit.save(str(tmp_path / "refit"))
    imagination.save(str(tmp_path / "imagination"))
    loaded = NAF.load(tmp_path / "model", env=env())
    loaded.load_replay_buffer(tmp_path / "buffer")
    refit, imagination = callbacks()
    refit.load(str(tmp_path / "refit"))
    imagination.load(str(tmp_path / "imagination"))
    same_generators()
    loaded.learn(m, callback=[refit, imagination], reset_num_timesteps=False)
    resumed = state_of(loaded, imagination)
    assert in_place["counters"][1] > 0
    if starts == "controller":
        assert refit.n_mpc_episodes > 0 and imagination.n_transitions > 0
    assert_same(in_place, resumed)
