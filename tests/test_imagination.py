"""Imagination rollouts (Algorithm 2): imagined data apart from real data, the true model's transitions equal to the
env's, honest sample counts, and the same run from the same seed."""

import itertools

import gymnasium as gym
import numpy as np
import pytest
from envs import SpaceEnv
from gymnasium.wrappers import RescaleAction, TimeAwareObservation
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import SubprocVecEnv, VecNormalize

import sb3_naf  # noqa: F401  (registers the sb3_naf/ envs)
from sb3_naf import NAF
from sb3_naf.callbacks import ImaginationRolloutCallback, MPCEpisodeCallback
from sb3_naf.common.buffers import ImaginationReplayBuffer, paper_schedule
from sb3_naf.dynamics import ImaginationStarts, MujocoModel


def small() -> dict:
    """Small settings (a fresh dict each time: SB3's SAC writes into policy_kwargs)."""
    return {"learning_starts": 20, "batch_size": 16, "buffer_size": 5000, "policy_kwargs": {"net_arch": [16]}}


def real_trajectory(env: gym.Env, model: MujocoModel, n_steps: int, seed: int):
    """Random-action steps of a real env: observations, actions, rewards, terminations and the recorded states."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    observations, records, actions, rewards, terminated = [obs], [model.record_state(env)], [], [], []
    for _ in range(n_steps):
        action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
        obs, reward, term, _, _ = env.step(action)
        observations.append(obs), records.append(model.record_state(env)), actions.append(action)
        rewards.append(reward), terminated.append(term)
    return np.array(observations), np.array(records), np.array(actions), np.array(rewards), np.array(terminated)


def replay_policy(actions: np.ndarray, starts: list[int]):
    """A rollout policy that takes, at rollout step t, the real action of step start + t (its call count is t)."""
    calls = [0]

    def policy(obs: np.ndarray, idx: np.ndarray) -> np.ndarray:
        t = calls[0]
        calls[0] += 1
        return actions[np.array(starts)[idx] + t]

    return policy


@pytest.mark.parametrize(
    "env_id", ["Reacher-v5", "HalfCheetah-v5", "Walker2d-v5", "sb3_naf/Reacher3-v0", "sb3_naf/Canada2d-v0"]
)
def test_imagined_transitions_equal_the_real_ones(env_id: str) -> None:
    """From recorded states (after a reset and after steps), replaying the real actions in imagination gives the
    real observations, rewards and terminations to 1e-10 (Reacher-v5's reward reads body positions left by the
    previous RK4 step, outside the state vector: the model replays that step first). Reacher-v5 steps through its
    batched replica (env_steps.py) as HalfCheetah-v5 does, Walker2d-v5 through its own step, the sb3_naf/ domains in
    mujoco.rollout."""
    env = gym.make(env_id)
    model = MujocoModel(env, require_reward=False)  # imagination steps the env (or its replica), not a reward_fn
    obs, records, actions, rewards, terminated = real_trajectory(env, model, 30, seed=3)
    starts, length = [0, 5, 17], 8
    prev = [max(s - 1, 0) for s in starts]
    rollouts = model.imagine(
        ImaginationStarts(
            obs[starts], np.array(starts), records[starts], records[prev], actions[prev], np.array([s == 0 for s in starts])
        ),
        replay_policy(actions, starts),
        length,
    )
    assert rollouts.valid.all()
    for i, s in enumerate(starts):
        np.testing.assert_allclose(rollouts.observations[i], obs[s : s + length], rtol=0, atol=1e-10)
        np.testing.assert_allclose(rollouts.next_observations[i], obs[s + 1 : s + 1 + length], rtol=0, atol=1e-10)
        np.testing.assert_allclose(rollouts.rewards[i], rewards[s : s + length], rtol=0, atol=1e-10)
        np.testing.assert_array_equal(rollouts.terminated[i], terminated[s : s + length])


def test_half_cheetah_imagination_from_recorded_states_alone_is_bit_exact() -> None:
    """HalfCheetah-v5's starts are its recorded integration states alone (no replay of the step before): replaying
    the real actions gives the real observations and rewards bit for bit, from a reset and from mid-episode starts."""
    env = gym.make("HalfCheetah-v5")
    model = MujocoModel(env, require_reward=False)
    obs, records, actions, rewards, _ = real_trajectory(env, model, 40, seed=5)
    starts, length = [0, 1, 9, 30], 10
    prev = [max(s - 1, 0) for s in starts]
    for _ in range(2):  # the second call reuses the model's MjDatas
        resets = np.array([s == 0 for s in starts])
        points = ImaginationStarts(obs[starts], np.array(starts), records[starts], records[prev], actions[prev], resets)
        rollouts = model.imagine(points, replay_policy(actions, starts), length)
        for i, s in enumerate(starts):
            np.testing.assert_array_equal(rollouts.next_observations[i], obs[s + 1 : s + 1 + length])
            np.testing.assert_array_equal(rollouts.rewards[i], rewards[s : s + length])


@pytest.mark.parametrize("env_id", ["Reacher-v5", "HalfCheetah-v5"])
@pytest.mark.parametrize("action_dtype", [np.float32, np.float64])
def test_replica_steps_as_the_env_does(env_id: str, action_dtype: type) -> None:
    """An env's batched replica of step (env_steps.py) against the env's own step from the same MjData, over 40 steps
    of 3 rollouts: the same state afterwards (qpos, qvel, warm start), the same observations and rewards bit for bit
    (Reacher-v5: the control cost in the action's dtype, the distance by the env's 1-D norm)."""
    from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv
    from gymnasium.envs.mujoco.reacher_v5 import ReacherEnv

    from sb3_naf.dynamics.env_steps import exact_step_function

    env = gym.make(env_id).unwrapped
    replica = exact_step_function(env)
    assert replica is not None
    rng = np.random.default_rng(0)
    datas, own = [], env.data
    for seed in range(3):
        env.reset(seed=seed)
        datas.append(mujoco_copy(env))
    twins = [mujoco_copy(env, data) for data in datas]
    nu = env.action_space.shape[0]
    for _ in range(40):
        actions = rng.uniform(-1.5, 1.5, size=(3, nu)).astype(action_dtype)  # beyond ctrlrange too: MuJoCo clamps
        obs, rewards, terminated = replica(datas, actions)
        for i, twin in enumerate(twins):
            env.data = twin
            o, r, term, _, _ = env.step(actions[i])
            np.testing.assert_array_equal(obs[i], o)
            assert rewards[i] == r and terminated[i] == term
            np.testing.assert_array_equal(datas[i].qpos, twin.qpos)
            np.testing.assert_array_equal(datas[i].qvel, twin.qvel)
            np.testing.assert_array_equal(datas[i].qacc_warmstart, twin.qacc_warmstart)
    env.data = own

    class CustomReacher(ReacherEnv):  # a subclass may change step: no replica, the env's own step is used
        pass

    class CustomCheetah(HalfCheetahEnv):
        pass

    assert exact_step_function(CustomReacher()) is None
    assert exact_step_function(CustomCheetah()) is None
    assert exact_step_function(gym.make("Hopper-v5").unwrapped) is None


def mujoco_copy(env, data=None):
    """A new MjData holding a copy of ``data`` (default: the env's)."""
    import copy

    return copy.copy(data if data is not None else env.data)


def naf_with_imagination(env, seed: int = 0, schedule: dict | None = None, **callback_kwargs):
    schedule = schedule or paper_schedule(1, 3)
    n_actions = int(np.prod(gym.make("Reacher-v5").action_space.shape)) if env == "Reacher-v5" else None
    noise = NormalActionNoise(np.zeros(n_actions), 0.1 * np.ones(n_actions)) if n_actions else None
    model = NAF("MlpPolicy", env, seed=seed, action_noise=noise, **small(), **schedule)
    callback = ImaginationRolloutCallback(**{"rollout_length": 3, "n_rollouts": 4, "rollout_freq": 5, **callback_kwargs})
    return model, callback


def test_imagination_keeps_real_and_imagined_data_apart_and_counts_honestly() -> None:
    model, callback = naf_with_imagination("Reacher-v5")
    model.learn(120, callback=callback)
    buffer = model.replay_buffer
    assert isinstance(buffer, ImaginationReplayBuffer)
    # the real part holds env steps only, num_timesteps counts them only
    assert buffer.size() == model.num_timesteps == 120
    # batches every 5 steps from step 20 on: 4 rollouts x 3 steps each (Reacher never terminates)
    n_batches = len(range(20, 121, 5))
    assert callback.n_rollouts_done == 4 * n_batches
    assert buffer.imagined_size() == callback.n_transitions == 12 * n_batches
    n = buffer.imagined_size()
    # cut-offs are truncations, never terminations: every third row ends a rollout
    assert buffer.imagined_terminated[:n].sum() == 0
    np.testing.assert_array_equal(buffer.imagined_truncated[:n].reshape(-1, 4, 3)[..., -1], 1)
    np.testing.assert_array_equal(buffer.imagined_truncated[:n].reshape(-1, 4, 3)[..., :-1], 0)
    # actions stored scaled to [-1, 1], observations float32 copies of the env's
    assert np.all(np.abs(buffer.imagined_actions[:n]) <= 1.0)
    # the paper's schedule, I = 1, l = 3: per env step after learning_starts 1 real and 3 imagined minibatches (the
    # first batch of rollouts comes at step 20, before the first update)
    assert buffer.n_real_sampled == 16 * 100 and buffer.n_imagined_sampled == 3 * 16 * 100


def test_imagined_starts_are_real_observations_of_recent_episodes() -> None:
    model, callback = naf_with_imagination("Reacher-v5", recent_episodes=1)
    model.learn(130, callback=callback)
    real = model.replay_buffer.observations[: model.replay_buffer.size(), 0]
    pool = np.array([start.observation for _, starts in callback._episodes for start in starts])
    # only the last finished episode (steps 50..99 obs) and the current one (100..130) are kept
    assert len(pool) == 50 + 31
    starts = model.replay_buffer.imagined_observations  # the first row of every imagined rollout is a start
    n = model.replay_buffer.imagined_size()
    firsts = starts[:n].reshape(-1, 3, starts.shape[1])[:, 0]
    distances = np.abs(firsts[:, None, :] - real[None, :, :].astype(np.float32)).max(axis=2).min(axis=1)
    assert np.all(distances < 1e-6)


def test_real_ratio_mixes_minibatches() -> None:
    schedule = {"replay_buffer_class": ImaginationReplayBuffer, "replay_buffer_kwargs": {"real_ratio": 0.25}}
    model, callback = naf_with_imagination("Reacher-v5", schedule=schedule)
    model.learn(60, callback=callback)
    buffer = model.replay_buffer
    buffer.schedule.attach()  # sampled by hand, outside learn(): as an imagination callback would
    before = buffer.n_real_sampled, buffer.n_imagined_sampled
    for _ in range(10):
        batch = buffer.sample(16)
        assert batch.observations.shape == (16, 10)
    assert buffer.n_real_sampled - before[0] == 40 and buffer.n_imagined_sampled - before[1] == 120


def test_terminations_end_rollouts_and_are_stored() -> None:
    """InvertedPendulum-v5 terminates when the pole falls: imagined rollouts stop there, stored as terminations."""
    model = NAF("MlpPolicy", "InvertedPendulum-v5", seed=0, **{**small(), "learning_starts": 5}, **paper_schedule(1, 20))
    callback = ImaginationRolloutCallback(rollout_length=20, n_rollouts=8, rollout_freq=10)
    model.learn(60, callback=callback)
    buffer = model.replay_buffer
    n = buffer.imagined_size()
    assert callback.n_terminations > 0
    assert buffer.imagined_terminated[:n].sum() == callback.n_terminations
    # a terminated row is never also a truncation
    assert np.all(buffer.imagined_terminated[:n] * buffer.imagined_truncated[:n] == 0)


def buffers_of(seed: int) -> dict[str, np.ndarray]:
    model, callback = naf_with_imagination("Reacher-v5", seed=seed)
    model.learn(80, callback=callback)
    buffer = model.replay_buffer
    n, k = buffer.size(), buffer.imagined_size()
    return {
        "obs": buffer.observations[:n].copy(),
        "actions": buffer.actions[:n].copy(),
        "imagined_obs": buffer.imagined_observations[:k].copy(),
        "imagined_actions": buffer.imagined_actions[:k].copy(),
        "imagined_rewards": buffer.imagined_rewards[:k].copy(),
    }


def test_same_seed_same_buffers_with_imagination() -> None:
    first, second, other = buffers_of(0), buffers_of(0), buffers_of(1)
    for key in first:
        np.testing.assert_array_equal(first[key], second[key])
    assert not np.array_equal(first["imagined_actions"], other["imagined_actions"])


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_imagination_for_sb3_algorithms(algo: str) -> None:
    cls = {"td3": TD3, "sac": SAC}[algo]
    model = cls("MlpPolicy", "Reacher-v5", seed=0, **small(), **paper_schedule(1, 2))
    callback = ImaginationRolloutCallback(rollout_length=2, n_rollouts=4, rollout_freq=10)
    model.learn(60, callback=callback)
    assert model.replay_buffer.imagined_size() > 0 and model.replay_buffer.n_imagined_sampled > 0
    assert model.replay_buffer.size() == 60


@pytest.mark.parametrize("mpc_fraction", [0.5, 1.0])
def test_imagination_beside_mpc_episodes_and_a_progress_bar(mpc_fraction: float) -> None:
    class Fixed:
        def reset(self) -> None:
            pass

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.full(2, 0.3, dtype=np.float32), None

    model, callback = naf_with_imagination("Reacher-v5")
    mpc = MPCEpisodeCallback(mpc_fraction, lambda env: Fixed())
    model.learn(100, callback=CallbackList([mpc, callback]), progress_bar=True)
    buffer = model.replay_buffer
    assert buffer.imagined_size() > 0
    assert buffer.size() == model.num_timesteps + (mpc.n_mpc_timesteps if mpc_fraction < 1 else 0)


def test_stop_after_episodes_and_schedules() -> None:
    model, callback = naf_with_imagination("Reacher-v5", stop_after_episodes=1, rollout_length=lambda t: 2 if t < 40 else 3)
    model.learn(120, callback=callback)
    # rollouts from step 20 until the first episode ends (at step 50: no batch there)
    assert callback.n_real_episodes == 2 and not callback.active
    lengths = model.replay_buffer.imagined_truncated[: model.replay_buffer.imagined_size()]
    assert lengths.sum() == callback.n_rollouts_done
    assert callback.n_transitions == sum(4 * (2 if t < 40 else 3) for t in range(20, 50, 5))


@pytest.mark.parametrize("tau", [None, 0.005])
def test_switched_off_imagination_is_no_longer_trained_on(tau: float | None) -> None:
    """After stop_after_episodes: every minibatch real (the imagined store is kept but not sampled), I updates per
    train() call at the algorithm's own tau; the algorithm's gradient_steps and tau are never rewritten."""
    schedule = paper_schedule(1, 3, tau=tau)
    model, callback = naf_with_imagination("Reacher-v5", schedule=schedule, stop_after_episodes=1)
    assert model.gradient_steps == 1 and model.tau == 0.005
    model.learn(60, callback=callback)  # the first episode ends at step 50
    buffer = model.replay_buffer
    assert not callback.active and buffer.schedule.switched_off and buffer.imagined_size() > 0
    assert model.gradient_steps == 1 and model.tau == 0.005
    imagined_sampled, real_sampled = buffer.n_imagined_sampled, buffer.n_real_sampled
    model.learn(40, callback=callback, reset_num_timesteps=False)
    assert buffer.n_imagined_sampled == imagined_sampled  # not one more imagined row
    assert buffer.n_real_sampled == real_sampled + 40 * model.batch_size  # I = 1 update per env step
    # a new, active imagination callback on that model would write rows nobody samples: refused
    with pytest.raises(ValueError, match="switched off"):
        model.learn(10, callback=ImaginationRolloutCallback(rollout_length=3, n_rollouts=4, rollout_freq=5))
    # save_replay_buffer / load_replay_buffer keep the switch-off; a buffer pickled with the schedule's fields on itself
    # (no schedule object) gets one
    import pickle

    assert pickle.loads(pickle.dumps(buffer)).schedule.switched_off
    state = {k: v for k, v in buffer.__dict__.items() if k not in ("schedule", "_warned_detached")}
    state.update(sample_imagined=False, imagined_per_real=3, real_ratio=None, tau_without_imagination=None, _calls=7)
    state.update(n_real_sampled=5, n_imagined_sampled=15)
    old = ImaginationReplayBuffer.__new__(ImaginationReplayBuffer)
    old.__setstate__(state)
    assert old.schedule.switched_off and old.imagined_per_real == 3 and old.n_imagined_sampled == 15


def test_imagination_under_vecnormalize_stores_raw_observations() -> None:
    env = VecNormalize(make_vec_env("Reacher-v5", n_envs=2, seed=0))
    model = NAF("MlpPolicy", env, seed=0, **small(), **paper_schedule(1, 2))
    callback = ImaginationRolloutCallback(rollout_length=2, n_rollouts=4, rollout_freq=10)
    model.learn(60, callback=callback)
    buffer = model.replay_buffer
    n = buffer.imagined_size()
    # raw Reacher observations: cos/sin entries in [-1, 1] (normalised ones would leave them)
    assert n > 0 and np.all(np.abs(buffer.imagined_observations[:n, :4]) <= 1.0 + 1e-6)
    assert not np.allclose(env.normalize_obs(buffer.imagined_observations[:n]), buffer.imagined_observations[:n])


def test_imagination_setup_errors() -> None:
    plain = NAF("MlpPolicy", "Reacher-v5", **small())
    with pytest.raises(TypeError, match="ImaginationReplayBuffer"):
        plain.learn(10, callback=ImaginationRolloutCallback())
    subproc = SubprocVecEnv([lambda: gym.make("Reacher-v5")])
    try:
        model = NAF("MlpPolicy", subproc, **small(), **paper_schedule(1, 2))
        with pytest.raises(TypeError, match="DummyVecEnv"):
            model.learn(10, callback=ImaginationRolloutCallback("true"))
    finally:
        subproc.close()
    non_mujoco = NAF("MlpPolicy", SpaceEnv(), **small(), **paper_schedule(1, 2))
    with pytest.raises(TypeError, match="MujocoEnv"):
        non_mujoco.learn(10, callback=ImaginationRolloutCallback("true"))
    other = MujocoModel(gym.make("InvertedPendulum-v5"), require_reward=False)
    with pytest.raises(ValueError, match="action_dim"):
        NAF("MlpPolicy", "Reacher-v5", **small(), **paper_schedule(1, 2)).learn(10, callback=ImaginationRolloutCallback(other))
    with pytest.raises(ValueError, match="schedule"):
        ImaginationReplayBuffer(
            10, gym.spaces.Box(-1, 1, (2,)), gym.spaces.Box(-1, 1, (1,)), imagined_per_real=2, real_ratio=0.5
        )
    with pytest.raises(ValueError, match="Box observations"):
        ImaginationReplayBuffer(10, gym.spaces.Dict({"a": gym.spaces.Box(-1, 1, (2,))}), gym.spaces.Box(-1, 1, (1,)))
    time_aware = NAF("MlpPolicy", TimeAwareObservation(gym.make("Reacher-v5")), **small(), **paper_schedule(1, 2))
    with pytest.raises(ValueError, match="TimeAwareObservation"):
        time_aware.learn(10, callback=ImaginationRolloutCallback("true"))
    with pytest.warns(UserWarning, match="`n_steps=3` is ignored because a custom `replay_buffer_class`"):
        n_step = NAF("MlpPolicy", "Reacher-v5", n_steps=3, **small(), **paper_schedule(1, 2))
    with pytest.raises(ValueError, match="n_steps=1"):
        n_step.learn(10, callback=ImaginationRolloutCallback())


def test_true_imagination_reproduces_pure_wrappers() -> None:
    """A RescaleAction(-2, 2) training env: imagined actions are stored scaled in its space, the simulator gets them
    unscaled (the exact replay of the recorded step checks the recorded observation)."""
    # float32 bounds, as the action space's (float64 ones make gymnasium warn that it lowers their precision)
    env = RescaleAction(gym.make("Reacher-v5"), np.full(2, -2.0, np.float32), np.full(2, 2.0, np.float32))
    model = NAF("MlpPolicy", env, seed=0, **small(), **paper_schedule(1, 2))
    callback = ImaginationRolloutCallback("true", rollout_length=2, n_rollouts=4, rollout_freq=10)
    model.learn(60, callback=callback)
    n = model.replay_buffer.imagined_size()
    assert n > 0 and np.all(np.abs(model.replay_buffer.imagined_actions[:n]) <= 1.0)


def test_imagination_goes_on_when_learning_continues_mid_episode() -> None:
    """learn(..., reset_num_timesteps=False) with a new callback in the middle of an episode: rollouts start from the
    first step on (the step before the first observation is unknown, so that one is no start), with the TimeLimit's
    step index."""
    model, callback = naf_with_imagination("Reacher-v5")
    model.learn(60, callback=callback)
    before = model.replay_buffer.imagined_size()
    again = ImaginationRolloutCallback(rollout_length=3, n_rollouts=4, rollout_freq=5)
    model.learn(30, callback=again, reset_num_timesteps=False)  # steps 61..90, all inside the second episode
    assert again.n_rollouts_done > 0 and model.replay_buffer.imagined_size() > before
    time_steps = [start.time_step for _, starts in again._episodes for start in starts]
    assert min(time_steps) == 11 and max(time_steps) == 40  # the episode began at step 50: steps 11 .. 40 of it


def test_paper_schedule_spreads_a_given_tau_over_each_real_steps_updates() -> None:
    """With ``tau=``, the 1 + l Polyak updates of one train() call move the target as far as one update at ``tau``
    would: the schedule lends tau / (1 + l) for the call, the algorithm keeps its own tau."""
    paper = paper_schedule(2, 10)
    assert paper["gradient_steps"] == 2 and "tau" not in paper  # I; the paper's form: the algorithm's tau per update
    assert not paper["replay_buffer_kwargs"]["schedule"].spread_tau
    spread = paper_schedule(1, 10, tau=0.005)
    assert spread["tau"] == 0.005 and spread["replay_buffer_kwargs"]["schedule"].spread_tau
    model = NAF("MlpPolicy", "Pendulum-v1", **small(), **spread)
    schedule = model.replay_buffer.schedule
    assert model.tau == 0.005 and schedule is model.replay_buffer_kwargs["schedule"]
    schedule.attach()
    model.replay_buffer.add_imagined(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 1)), np.zeros(1), np.zeros(1))
    with schedule.lent(model, has_imagined=True):
        assert model.tau == pytest.approx(0.005 / 11) and model.gradient_steps == 11
    assert model.tau == 0.005 and model.gradient_steps == 1
    for bad in ({"tau": 0.0}, {"tau": 1.5}, {"updates_per_step": 0}, {"rollout_length": 0}):
        with pytest.raises(ValueError):
            paper_schedule(**bad)


def test_rollouts_start_from_the_controller_episodes_only() -> None:
    """``controller_starts`` + ``agent_starts=False``: every start is a state of an MPC episode (the private env's),
    at its own step index, with the simulator record of that state: one true-model step from it under the
    controller's action gives that episode's next observation in the buffer."""

    class Fixed:
        def reset(self) -> None:
            pass

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.full(2, 0.3, dtype=np.float32), None

    model, callback = naf_with_imagination("Reacher-v5", recent_episodes=2)
    mpc = MPCEpisodeCallback(0.5, lambda env: Fixed())
    callback = ImaginationRolloutCallback(
        rollout_length=3, n_rollouts=4, rollout_freq=5, recent_episodes=2, controller_starts=mpc, agent_starts=False
    )
    model.learn(200, callback=CallbackList([mpc, callback]))
    buffer = model.replay_buffer
    n = buffer.size()
    controller_rows = np.flatnonzero(np.all(np.abs(buffer.actions[:n, 0] - 0.3) < 1e-6, axis=1))
    assert mpc.n_mpc_episodes == 4 and len(controller_rows) == 200  # Reacher's episodes: 50 steps
    episodes = controller_rows.reshape(4, 50)
    pool = [start for _, starts in callback._episodes for start in starts]
    assert len(pool) == 2 * 50  # the last two controller episodes, nothing of the agent's
    for start in pool:
        # the state of step t of one of the controller episodes, and the action that led to it
        assert start.is_reset == (start.time_step == 0)
        matches = [e for e in episodes[2:] if np.array_equal(buffer.observations[e[start.time_step], 0], start.observation)]
        assert len(matches) == 1
        if start.time_step > 0:
            np.testing.assert_array_equal(start.previous_action, np.full(2, 0.3, dtype=np.float32))
    # each start's record is the state the next step started from (the next start's previous record)
    for before, after in itertools.pairwise(pool):
        if after.time_step == before.time_step + 1:
            np.testing.assert_array_equal(after.previous_record, before.record)
    # the records are those states: the true model steps each one as the env did
    picked = [pool[i] for i in (0, 1, 17, 49, 50, 83)]
    starts = ImaginationStarts(
        np.stack([s.observation for s in picked]),
        np.array([s.time_step for s in picked]),
        np.stack([s.record for s in picked]),
        np.stack([s.record if s.previous_record is None else s.previous_record for s in picked]),
        np.stack([np.zeros(2, np.float32) if s.previous_action is None else s.previous_action for s in picked]),
        np.array([s.is_reset for s in picked]),
    )
    rollouts = callback.dynamics.imagine(starts, lambda obs, idx: np.full((len(idx), 2), 0.3, np.float32), 1)
    for i, s in enumerate(picked):
        rows = [e[s.time_step] for e in episodes[2:]]
        row = next(r for r in rows if np.array_equal(buffer.observations[r, 0], s.observation))
        np.testing.assert_allclose(rollouts.next_observations[i, 0], buffer.next_observations[row, 0], rtol=0, atol=1e-6)
    # every imagined rollout starts at one of them
    firsts = buffer.imagined_observations[: buffer.imagined_size()].reshape(-1, 3, buffer.observations.shape[-1])[:, 0]
    controller_obs = buffer.observations[controller_rows, 0]
    assert np.abs(firsts[:, None] - controller_obs[None]).max(axis=2).min(axis=1).max() < 1e-5


def test_controller_starts_arguments() -> None:
    with pytest.raises(ValueError, match="agent_starts=False needs controller_starts"):
        ImaginationRolloutCallback(agent_starts=False)
    with pytest.raises(TypeError, match="MPCEpisodeCallback"):
        ImaginationRolloutCallback(controller_starts=object())  # type: ignore[arg-type]
    model, _ = naf_with_imagination("Reacher-v5")
    mpc = MPCEpisodeCallback(1.0)
    callback = ImaginationRolloutCallback(controller_starts=mpc, agent_starts=False)
    with pytest.raises(ValueError, match="mpc_fraction < 1"):
        model.learn(10, callback=CallbackList([mpc, callback]))


def test_episodes_in_progress_are_kept_whatever_the_other_envs_finish() -> None:
    """Two envs whose episodes end at different steps (InvertedPendulum terminates): with recent_episodes=1, the
    episode each env is in stays recorded however many episodes the other env finishes meanwhile, and so do its
    starts (a trim by position dropped the older env's episode in progress, and its later starts with it)."""
    env = make_vec_env("InvertedPendulum-v5", n_envs=2, seed=0)
    model = NAF("MlpPolicy", env, seed=0, **small(), **paper_schedule(1, 2))
    from stable_baselines3.common.callbacks import BaseCallback

    callback = ImaginationRolloutCallback(rollout_length=2, n_rollouts=2, rollout_freq=5, recent_episodes=1)

    class Check(BaseCallback):  # after the imagination callback's step, at every step
        dropped = 0

        def _on_step(self) -> bool:
            kept = {eid for eid, _ in callback._episodes}
            self.dropped += sum(eid not in kept for eid in callback._episode_ids)
            return True

    check = Check()
    model.learn(300, callback=CallbackList([callback, check]))
    assert check.dropped == 0
    kept = dict(callback._episodes)
    for i, eid in enumerate(callback._episode_ids):
        assert eid in kept and len(kept[eid]) == callback._time_steps[i] + 1  # every step of it so far is a start
    finished = [eid for eid in kept if eid not in callback._episode_ids]
    assert len(finished) == 1 and callback.n_real_episodes > 4
