"""What Algorithm 2's schedule trains on, counted from outside: every minibatch the algorithm samples is recorded and
each row classified as real or imagined by matching it against the buffer's two stores (as a user could), across the
moves users make: no imagined data yet, switch-off, save and load with and without the buffer, a plain model loading
an imagination buffer, two envs, MBPO's real_ratio, and MPC episodes beside imagination."""

import warnings
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3 import TD3
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise

from sb3_naf import NAF
from sb3_naf.callbacks import ImaginationRolloutCallback, MPCEpisodeCallback
from sb3_naf.common.buffers import ImaginationReplayBuffer, mbpo_schedule, paper_schedule
from sb3_naf.common.schedule import ImaginationSchedule

ENV = "Reacher-v5"
L = 4  # rollout length and imagined minibatches per real one


def small() -> dict:
    return {"learning_starts": 20, "batch_size": 16, "buffer_size": 5000, "policy_kwargs": {"net_arch": [16]}}


def imagination(**kwargs) -> ImaginationRolloutCallback:
    return ImaginationRolloutCallback("true", **{"rollout_length": L, "n_rollouts": 4, "rollout_freq": 5, **kwargs})


def _key(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> bytes:
    return np.concatenate([obs, action, next_obs]).astype(np.float32).tobytes()


class SampleRecorder:
    """Wraps the model's ``replay_buffer.sample`` (an instance attribute, so a loaded buffer is wrapped anew) and keeps
    every sampled minibatch with the env step it was sampled at."""

    def __init__(self, model) -> None:
        self.model = model
        self.batches: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        self.wrap()

    def wrap(self) -> None:
        buffer = self.model.replay_buffer
        original = type(buffer).sample.__get__(buffer)

        def sample(batch_size, env=None):
            batch = original(batch_size, env=env)
            self.batches.append(
                (
                    self.model.num_timesteps,
                    batch.observations.cpu().numpy().reshape(batch_size, -1),
                    batch.actions.cpu().numpy().reshape(batch_size, -1),
                    batch.next_observations.cpu().numpy().reshape(batch_size, -1),
                )
            )
            return batch

        buffer.sample = sample

    def per_step(self, since: int = 0) -> tuple[float, float]:
        """Real and imagined minibatch-equivalents per env step (rows / batch size), over the steps after ``since``."""
        buffer = self.model.replay_buffer
        n = buffer.size() * buffer.n_envs
        real = {
            _key(o, a, no)
            for o, a, no in zip(
                buffer.observations[: buffer.size()].reshape(n, -1),
                buffer.actions[: buffer.size()].reshape(n, -1),
                buffer.next_observations[: buffer.size()].reshape(n, -1),
                strict=True,
            )
        }
        imagined: set[bytes] = set()
        if isinstance(buffer, ImaginationReplayBuffer):
            k = buffer.imagined_size()
            imagined = {
                _key(o, a, no)
                for o, a, no in zip(
                    buffer.imagined_observations[:k],
                    buffer.imagined_actions[:k],
                    buffer.imagined_next_observations[:k],
                    strict=True,
                )
            }
        n_real = n_imagined = 0
        batch_size = self.model.batch_size
        for step, obs, actions, next_obs in self.batches:
            if step <= since:
                continue
            for row in zip(obs, actions, next_obs, strict=True):
                key = _key(*row)
                if key in real:
                    n_real += 1
                else:
                    assert key in imagined, "a sampled row is in neither store"
                    n_imagined += 1
        steps = self.model.num_timesteps - since
        return n_real / batch_size / steps, n_imagined / batch_size / steps


def test_before_any_imagined_row_the_schedule_is_plain_nafs() -> None:
    """No callback, or a callback whose first rollouts come late: I = 1 real minibatch per env step (not I * (1 + l))."""
    model = NAF("MlpPolicy", ENV, seed=0, **small(), **paper_schedule(1, L))
    recorder = SampleRecorder(model)
    model.learn(60)
    assert recorder.per_step(since=20) == (1.0, 0.0)
    late = NAF("MlpPolicy", ENV, seed=0, **small(), **paper_schedule(1, L))
    recorder = SampleRecorder(late)
    late.learn(50, callback=imagination(rollout_freq=45))  # first batch of rollouts at step 45
    recorder.batches = [b for b in recorder.batches if b[0] <= 44]
    assert late.num_timesteps == 50
    real, imagined = recorder.per_step(since=20)
    assert real * 30 == 24 and imagined == 0.0  # steps 21..44: one real minibatch each


def test_the_paper_schedule_with_imagined_rows_and_its_counters() -> None:
    model = NAF("MlpPolicy", ENV, seed=0, **small(), **paper_schedule(1, L))
    recorder = SampleRecorder(model)
    callback = imagination()
    model.learn(60, callback=callback)
    assert recorder.per_step(since=20) == (1.0, float(L))
    schedule = model.replay_buffer.schedule
    assert schedule.n_real_sampled == 40 * 16 and schedule.n_imagined_sampled == L * 40 * 16
    assert model.gradient_steps == 1 and not schedule.attached  # the algorithm's own value; detached after learn()


def test_switch_off_save_load_without_buffer_then_a_new_callback(tmp_path: Path) -> None:
    """The switch-off is saved with the model: loaded without its buffer, a new imagination callback is refused with
    what to do; switched on again, the full schedule (1 real + l imagined) is back."""
    model = NAF("MlpPolicy", ENV, seed=0, **small(), **paper_schedule(1, L))
    model.learn(60, callback=imagination(stop_after_episodes=1))
    model.save(tmp_path / "model")
    loaded = NAF.load(tmp_path / "model", env=make_vec_env(ENV, n_envs=1, seed=1))
    assert loaded.replay_buffer.schedule.switched_off and loaded.gradient_steps == 1
    with pytest.raises(ValueError, match=r"switched off.*switch_on"):
        loaded.learn(10, callback=imagination(), reset_num_timesteps=False)
    loaded.replay_buffer.schedule.switch_on()
    recorder = SampleRecorder(loaded)
    start = loaded.num_timesteps
    loaded.learn(40, callback=imagination(), reset_num_timesteps=False)
    real, imagined = recorder.per_step(since=start + 5)  # the first rollouts come once a start is recorded
    assert real == 1.0 and imagined == float(L)


def test_a_plain_model_loading_an_imagination_buffer_trains_on_its_real_rows(tmp_path: Path) -> None:
    model = NAF("MlpPolicy", ENV, seed=0, **small(), **paper_schedule(1, L))
    model.learn(60, callback=imagination())
    model.save_replay_buffer(tmp_path / "buffer")
    plain = NAF("MlpPolicy", ENV, seed=0, **small(), gradient_steps=1)
    plain.load_replay_buffer(tmp_path / "buffer")
    recorder = SampleRecorder(plain)
    with pytest.warns(UserWarning, match="no imagination callback runs"):
        plain.learn(40)
    assert recorder.per_step(since=20) == (1.0, 0.0)


@pytest.mark.parametrize("algo", ["naf", "td3"])
def test_resume_with_the_buffer_and_a_new_callback(tmp_path: Path, algo: str) -> None:
    cls = {"naf": NAF, "td3": TD3}[algo]
    # exploration noise: a noise-free imagined first step from a real start would repeat the real row exactly
    noise = NormalActionNoise(np.zeros(2), 0.1 * np.ones(2))
    model = cls("MlpPolicy", ENV, seed=0, action_noise=noise, **small(), **paper_schedule(1, L))
    model.learn(60, callback=imagination())
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = cls.load(tmp_path / "model", env=make_vec_env(ENV, n_envs=1, seed=1))
    loaded.load_replay_buffer(tmp_path / "buffer")
    assert loaded.replay_buffer.schedule.state_equal(model.replay_buffer.schedule)
    recorder = SampleRecorder(loaded)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the model's and the buffer's schedules agree: no warning
        loaded.learn(40, callback=imagination(), reset_num_timesteps=False)
    assert recorder.per_step(since=60) == (1.0, float(L))
    assert loaded.replay_buffer.schedule is loaded.replay_buffer_kwargs["schedule"]  # one owner after the load


def test_switch_off_then_resume_with_its_own_buffer(tmp_path: Path) -> None:
    model = NAF("MlpPolicy", ENV, seed=0, **small(), **paper_schedule(1, L))
    callback = imagination(stop_after_episodes=1)
    model.learn(60, callback=callback)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    callback.save(str(tmp_path / "callback"))
    loaded = NAF.load(tmp_path / "model", env=make_vec_env(ENV, n_envs=1, seed=1))
    loaded.load_replay_buffer(tmp_path / "buffer")
    recorder = SampleRecorder(loaded)
    restored = imagination(stop_after_episodes=1).load(str(tmp_path / "callback"))
    assert not restored.active
    loaded.learn(40, callback=restored, reset_num_timesteps=False)
    assert recorder.per_step(since=60) == (1.0, 0.0)


def test_two_envs_count_per_vectorised_step() -> None:
    """SB3's unit: one train() call per vectorised step takes I real and I * l imagined minibatches, whatever n_envs;
    rollout_freq counts vectorised steps too, so the imagined rows written per imagined row trained on are the same
    with one env and with two."""
    written = {}
    for n_envs in (1, 2):
        model = NAF("MlpPolicy", make_vec_env(ENV, n_envs=n_envs, seed=0), seed=0, **small(), **paper_schedule(1, L))
        recorder = SampleRecorder(model)
        callback = imagination()
        model.learn(60 * n_envs, callback=callback)
        real, imagined = recorder.per_step(since=20)
        calls = len({b[0] for b in recorder.batches if b[0] > 20})
        assert len([b for b in recorder.batches if b[0] > 20]) == calls * (1 + L)  # I (1 + l) minibatches per call
        assert imagined / real == pytest.approx(L)
        written[n_envs] = callback.n_transitions / ((model.num_timesteps - model.learning_starts) / n_envs)
    assert written[1] == pytest.approx(written[2], rel=0.1)


def test_real_ratio_mixes_every_minibatch() -> None:
    model = NAF("MlpPolicy", ENV, seed=0, **small(), **mbpo_schedule(real_ratio=0.25, gradient_steps=2))
    recorder = SampleRecorder(model)
    model.learn(60, callback=imagination())
    real, imagined = recorder.per_step(since=20)
    assert real == pytest.approx(2 * 0.25) and imagined == pytest.approx(2 * 0.75)
    with pytest.raises(ValueError, match="real_ratio"):
        ImaginationSchedule(real_ratio=1.5)
    with pytest.raises(ValueError, match="gradient_steps=-1"):  # the paper schedule needs a fixed I, refused at set-up
        NAF("MlpPolicy", ENV, **{**small(), **paper_schedule(1, L), "gradient_steps": -1}).learn(10, callback=imagination())


def test_mpc_steps_are_trained_on_with_the_schedule() -> None:
    """MPC-0.5 beside imagination: the gradient steps for injected MPC steps follow the schedule too (1 real and l
    imagined per step), and the algorithm's gradient_steps / tau are its own after every call."""

    class Fixed:
        def reset(self) -> None:
            pass

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.full(2, 0.3, dtype=np.float32), None

    model = NAF("MlpPolicy", ENV, seed=0, **small(), **paper_schedule(1, L, tau=0.005))
    recorder = SampleRecorder(model)
    mpc = MPCEpisodeCallback(0.5, lambda env: Fixed())
    model.learn(100, callback=CallbackList([mpc, imagination()]))
    assert mpc.n_mpc_gradient_steps == 100  # two MPC episodes of 50 steps, after the agent's episodes at 50 and 100
    real, imagined = recorder.per_step(since=20)
    assert real * 80 == 80 + 100 and imagined == pytest.approx(L * real)  # I per step of both kinds, l imagined each
    assert model.gradient_steps == 1 and model.tau == 0.005
