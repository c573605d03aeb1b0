"""
Resume is go-on for the callbacks that collect real episodes beside the algorithm (MPCEpisodeCallback for MPC-x,
x < 1 and x = 1; LearnedILQGCallback for iLQG-x on TVLG fits): ``learn(N)`` then ``learn(M, reset_num_timesteps=False)``
on the same objects (run A) collects, stores and trains exactly what ``learn(N)``, saving the algorithm, its replay
buffer and the callback, loading all of it into new objects and ``learn(M, reset_num_timesteps=False)`` does (run B).

Both runs continue from the same global numpy / torch / random states: SB3 does not save them (they are the
process's) and its ``load`` re-seeds them with the algorithm's seed, while the replay sampling and SB3's action noises
draw from them. N ends at an episode boundary, and the envs reset deterministically: the loaded algorithm resets its
env (as in SB3), which equals run A's automatic reset only when every reset gives the same start.
"""

import random
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from envs import LINEAR_QUADRATIC_ID
from stable_baselines3.common.noise import NormalActionNoise

from sb3_naf import NAF
from sb3_naf.callbacks import LearnedILQGCallback, MPCEpisodeCallback, default_mpc_factory
from sb3_naf.common.trajectories import TrajectoryStore
from sb3_naf.dynamics import TVLGModel
from sb3_naf.dynamics.tvlg import no_terminations

#: sb3_naf's fixed-target 3-link Reacher, started at rest from the nominal joints (start_noise=0): every reset gives
#: the same observation; short episodes (MPC on the true model costs ~15 ms per step here)
REACHER_ID, REACHER_KWARGS = "sb3_naf/Reacher3FixedTarget-v0", {"start_noise": 0.0, "max_episode_steps": 10}
#: the double integrator of tests/envs.py from its fixed centre (init_scale=0)
LQ_KWARGS = {"init_scale": 0.0}


def make_reacher() -> gym.Env:
    return gym.make(REACHER_ID, **REACHER_KWARGS)


def make_lq() -> gym.Env:
    return gym.make(LINEAR_QUADRATIC_ID, **LQ_KWARGS)


def make_naf(env: gym.Env) -> NAF:
    # train_freq 4 with 10-step MPC episodes: half a gradient step is carried over from one to the next
    action_dim = env.action_space.shape[0]
    return NAF(
        "MlpPolicy",
        env,
        seed=0,
        learning_starts=15,
        batch_size=16,
        buffer_size=2_000,
        train_freq=4,
        gradient_steps=1,
        action_noise=NormalActionNoise(np.zeros(action_dim), 0.2 * np.ones(action_dim)),
        policy_kwargs={"net_arch": [16, 16]},
    )


def global_rng_state() -> tuple[Any, ...]:
    return np.random.get_state(), th.get_rng_state(), random.getstate()


def set_global_rng_state(state: tuple[Any, ...]) -> None:
    np.random.set_state(state[0])
    th.set_rng_state(state[1])
    random.setstate(state[2])


def at_episode_boundary(model: NAF) -> bool:
    return int(model.get_env().env_method("get_wrapper_attr", "_elapsed_steps")[0]) == 0


def resume(
    make_env: Any, make_callback: Any, n: int, m: int, tmp_path: Path, record: Any = None
) -> tuple[tuple[NAF, Any], tuple[NAF, Any]]:
    """
    Run B: learn(N), save the algorithm, its buffer and the callback. Run A: learn(N) and learn(M) on the same objects.
    Then run B loads everything into new objects and runs learn(M) from the global random state run A went on from
    (the same seeded run, so the state B's learn(N) left too; SB3's load re-seeds the global generators).

    :param record: callback -> None, called on each continuing callback before its learn(M) (to record its steps)
    :return: (model, callback) of run A and of run B
    """
    model, callback = make_naf(make_env()), make_callback()
    model.learn(n, callback=callback)
    assert at_episode_boundary(model) and model.num_timesteps == n
    model.save(tmp_path / "naf.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    callback.save(str(tmp_path / "callback"))
    del model, callback

    model, callback = make_naf(make_env()), make_callback()
    model.learn(n, callback=callback)
    state = global_rng_state()
    if record is not None:
        record(callback)
    model.learn(m, callback=callback, reset_num_timesteps=False)

    loaded = NAF.load(tmp_path / "naf.zip", env=make_env())
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    resumed = make_callback().load(str(tmp_path / "callback"))
    if record is not None:
        record(resumed)
    set_global_rng_state(state)
    loaded.learn(m, callback=resumed, reset_num_timesteps=False)
    return (model, callback), (loaded, resumed)


def assert_same_run(a: tuple[NAF, Any], b: tuple[NAF, Any]) -> None:
    """The same counters, replay buffer rows, network parameters and optimiser state."""
    (model_a, callback_a), (model_b, callback_b) = a, b
    counters = ("n_agent_episodes", "n_mpc_episodes", "n_mpc_timesteps", "n_mpc_gradient_steps", "_n_runs")
    assert [getattr(callback_b, name) for name in counters] == [getattr(callback_a, name) for name in counters]
    assert callback_b._gradient_step_debt == callback_a._gradient_step_debt
    assert list(callback_b.mpc_returns) == list(callback_a.mpc_returns)
    assert (model_b.num_timesteps, model_b._episode_num, model_b._n_updates) == (
        model_a.num_timesteps,
        model_a._episode_num,
        model_a._n_updates,
    )
    buffer_a, buffer_b = model_a.replay_buffer, model_b.replay_buffer
    assert (buffer_b.pos, buffer_b.full) == (buffer_a.pos, buffer_a.full)
    rows = buffer_a.size()
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        np.testing.assert_array_equal(getattr(buffer_b, name)[:rows], getattr(buffer_a, name)[:rows], err_msg=name)
    params_a, params_b = model_a.policy.state_dict(), model_b.policy.state_dict()
    assert params_a.keys() == params_b.keys()
    for name, value in params_a.items():
        assert th.equal(params_b[name], value), name
    state_a, state_b = model_a.policy.optimizer.state_dict()["state"], model_b.policy.optimizer.state_dict()["state"]
    for index, entry in state_a.items():
        for key, value in entry.items():
            assert th.equal(state_b[index][key], value), (index, key)


def test_the_resume_envs_reset_deterministically() -> None:
    """The premise of the tests below: every reset of these envs gives the same first observation."""
    for make_env in (make_reacher, make_lq):
        env = make_env()
        first = env.reset(seed=0)[0]
        for seed in (1, None):
            np.testing.assert_array_equal(env.reset(seed=seed)[0], first)


@pytest.mark.parametrize("fraction", [0.5, 1.0])
def test_mpc_episode_callback_resume_is_go_on(fraction: float, tmp_path: Path) -> None:
    """MPC-x on the true model (the default controller, a short horizon): x = 0.5 on a private env, x = 1 (MPC-1)
    with the controllers as NAF's behaviour policy."""

    def make_callback() -> MPCEpisodeCallback:
        # with Eq. (2) noise, whose streams the callback seeds from its run count (saved)
        return MPCEpisodeCallback(fraction, default_mpc_factory(horizon=5, noise_scale=0.05, fd_method="forward"))

    a, b = resume(make_reacher, make_callback, 20, 20, tmp_path)
    assert_same_run(a, b)
    model, callback = a
    if fraction < 1:
        assert callback.n_agent_episodes == 4 and callback.n_mpc_episodes == 4 and callback._n_runs == 2
        # the first MPC episode comes before learning_starts, the next three owe 2.5 gradient steps each
        assert callback.n_mpc_gradient_steps == 7 and callback._gradient_step_debt == 0.5
        assert model.replay_buffer.size() == 80
    else:
        assert callback.n_mpc_episodes == 4 and callback.n_mpc_timesteps == model.num_timesteps == 40


def test_learned_ilqg_callback_resume_is_go_on(tmp_path: Path) -> None:
    """iLQG-x on TVLG fits: the trajectory store, the controller, the KL bound's history and the TVLG fit too."""

    def make_callback() -> LearnedILQGCallback:
        # the test env never terminates: say so (TVLGModel.from_env warns that it knows no termination rule)
        tvlg = TVLGModel.from_env(make_lq(), termination_fn=no_terminations)
        return LearnedILQGCallback(tvlg, ilqg_fraction=0.5, refit_every=2, store_episodes=6)

    epsilons: list[list[float]] = []  # run A's, then run B's

    def record(callback: LearnedILQGCallback) -> None:
        """The bound each KL step of the continuation uses (read from outside: the step's own epsilon)."""
        step, used = callback.kl.step, []
        epsilons.append(used)

        def recording_step(*args: Any) -> Any:
            result = step(*args)
            used.append(result.epsilon)
            return result

        callback.kl.step = recording_step

    a, b = resume(make_lq, make_callback, 100, 100, tmp_path, record)
    (model_a, callback_a), (_, callback_b) = a, b
    used_a, used_b = epsilons
    assert len(used_a) >= 4 and used_b == used_a
    assert len(set(callback_a.epsilon_history)) > 2  # epsilon adapted during the run
    assert_same_run(a, b)
    assert callback_b.epsilon_history == callback_a.epsilon_history
    assert callback_b.n_adjust_skipped == callback_a.n_adjust_skipped
    assert (callback_b.n_fits, callback_b.kl.n_steps, callback_b.kl.n_failures, callback_b.kl.eta) == (
        callback_a.n_fits,
        callback_a.kl.n_steps,
        callback_a.kl.n_failures,
        callback_a.kl.eta,
    )
    for got, want in zip(callback_b.store.arrays(), callback_a.store.arrays(), strict=True):
        np.testing.assert_array_equal(got, want)
    for name in ("x_hat", "u_hat", "k", "K", "cov", "action_low", "action_high"):
        np.testing.assert_array_equal(getattr(callback_b.lg_controller, name), getattr(callback_a.lg_controller, name))
    for name in ("F", "f", "covariance", "x0_mean", "x0_covariance"):
        np.testing.assert_array_equal(getattr(callback_b.dynamics, name), getattr(callback_a.dynamics, name))
    assert callback_a.n_mpc_episodes >= 4 and model_a.replay_buffer.size() == 200 + callback_a.n_mpc_timesteps


def test_callback_files_are_checked_on_load(tmp_path: Path) -> None:
    """A file loads into the kind of callback that saved it, with its kind of fraction; a file of the first format
    (LearnedILQGCallback's, without MPCEpisodeCallback's counters) loads with a warning."""
    saved = MPCEpisodeCallback(0.5)
    saved.n_agent_episodes, saved._n_runs, saved._gradient_step_debt = 3, 2, 0.25
    saved.mpc_returns.extend([-1.0, -2.0])
    saved.save(str(tmp_path / "mpc"))
    loaded = MPCEpisodeCallback(0.5).load(str(tmp_path / "mpc"))
    assert (loaded.n_agent_episodes, loaded._n_runs, loaded._gradient_step_debt) == (3, 2, 0.25)
    assert list(loaded.mpc_returns) == [-1.0, -2.0] and loaded.mpc_returns.maxlen == saved.mpc_returns.maxlen
    with pytest.raises(ValueError, match="mpc_fraction"):
        MPCEpisodeCallback(1.0).load(str(tmp_path / "mpc"))
    with pytest.raises(ValueError, match="saved by MPCEpisodeCallback, not LearnedILQGCallback"):
        LearnedILQGCallback().load(str(tmp_path / "mpc"))

    store = TrajectoryStore(4, 5, 2, 1)
    store.add_episode(np.zeros((6, 2)), np.zeros((5, 1)), np.zeros(5), terminated=False)
    first_format = {f"store_{key}": value for key, value in store.state_dict().items()}
    first_format.update(
        epsilon=2.0,
        eta=0.5,
        n_fits=1,
        n_mpc_episodes=0,
        n_mpc_timesteps=0,
        n_agent_episodes=1,
        agent_offset=1,
        episodes_since_fit=1,
        current_returns=np.zeros(0),
        previous_actual=np.nan,
    )
    np.savez(tmp_path / "old.npz", **first_format)
    with pytest.warns(UserWarning, match=r"earlier sb3_naf and lacks .*'n_runs'.*'predicted_gain'"):
        old = LearnedILQGCallback().load(str(tmp_path / "old"))
    assert (old.kl.epsilon, old.kl.eta, old.n_fits, len(old.store)) == (2.0, 0.5, 1, 1)
    assert old._predicted_gain is None and old.lg_controller is None and old.epsilon_history == []
