"""
What Algorithm 2 trains on, replayed on the simulator: the data path imagination callback -> ImaginationReplayBuffer
-> sampled minibatch. Every row (s, a, r, s', done) an algorithm samples, imagined or real, must be a transition of
the env: a fresh copy of the env set to the state that s encodes and stepped with a (unscaled from SB3's [-1, 1]) must
give s', r, and a termination equal to ``done``. The cut-off of a rollout after l steps is a truncation, never a done.

The state is rebuilt from the observation (InvertedPendulum-v5: obs = [qpos, qvel]; Reacher-v5: qpos from the
cos / sin of the joint angles and the target, qvel from obs; an elbow past its +-3 rad limit is known only up to
2 pi, and both lifts are tried), so a row that lies about s, a or s' (s' := s, actions
stored unscaled, s and s' swapped, truncations as dones) fails the replay, whatever the buffer's bookkeeping says.

Rows are classified as real or imagined by matching (s, a, s') against the real store (as a user could); the count
must equal the schedule's own count of real rows, so the classification and the schedule agree.
"""

from collections.abc import Callable
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_naf import NAF
from sb3_naf.callbacks import ImaginationRolloutCallback
from sb3_naf.common.buffers import ImaginationReplayBuffer, mbpo_schedule, paper_schedule

PENDULUM, REACHER = "InvertedPendulum-v5", "Reacher-v5"
#: Tolerance of the replay. Imagined rows are float32: restoring the state from a float32 s and rounding s' to
#: float32 give errors of about 1e-7 (measured here: at most 2e-7 of 1 + |x| on s', 1.2e-7 on r; real rows, float64
#: observations, 4e-15); s' := s, unscaled actions or swapped s / s' give errors of 1e-3 .. 1 on some row.
RTOL = ATOL = 1e-5
#: InvertedPendulum-v5 terminates at |angle| > 0.2: a replayed row this close to the boundary may flip by rounding
TERMINATION_MARGIN = 1e-5
#: Reacher-v5's elbow joint range (reacher.xml: range="-3.0 3.0")
REACHER_ELBOW_LIMIT = 3.0


class Rows(NamedTuple):
    """Transitions as numpy arrays: observations (n, d), actions scaled to [-1, 1] (n, k), rewards (n,), next
    observations (n, d), dones = terminations (n,)."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    dones: np.ndarray

    @property
    def n(self) -> int:
        """Number of rows."""
        return len(self.observations)

    def take(self, mask: np.ndarray) -> "Rows":
        """The rows where ``mask`` holds."""
        return Rows(*(np.asarray(column)[mask] for column in self))

    @staticmethod
    def concatenate(parts: list["Rows"]) -> "Rows":
        """All rows of ``parts``, in order."""
        return Rows(*(np.concatenate([getattr(part, name) for part in parts]) for name in Rows._fields))


# ----------------------------------------------------------------------------------------------------------------------
# Replay on the simulator


def simulator_states(env_id: str, obs: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """
    The (qpos, qvel) that an observation encodes: one, or two where the observation leaves it open.

    Reacher-v5's observation holds the joint angles as cos / sin, so an angle is known up to 2 pi. That is the state
    for the unlimited shoulder, but the elbow is limited to +-3 rad by a soft constraint that a fast arm overshoots:
    past pi, the angles 3.1 and 3.1 - 2 pi are different states (the limit pushes them opposite ways). Both lifts
    are then candidates, and the replay takes the one that reproduces s'.

    :param env_id: InvertedPendulum-v5 or Reacher-v5
    :param obs: (d,) raw observation
    :return: candidates [(qpos (nq,), qvel (nv,)), ...]
    """
    obs = np.asarray(obs, dtype=np.float64)
    if env_id == PENDULUM:  # _get_obs: [qpos (cart, pole angle), qvel]
        return [(obs[:2].copy(), obs[2:].copy())]
    if env_id == REACHER:  # _get_obs: [cos th, sin th, qpos[2:] (target), qvel[:2], fingertip - target]
        angles = np.arctan2(obs[2:4], obs[0:2])
        qvel = np.concatenate([obs[6:8], np.zeros(2)])  # the target's slide joints carry no force: at rest
        lifts = (
            [angles[1]] if abs(angles[1]) <= REACHER_ELBOW_LIMIT else [angles[1], angles[1] - np.sign(angles[1]) * 2 * np.pi]
        )
        return [(np.concatenate([[angles[0], elbow], obs[4:6]]), qvel.copy()) for elbow in lifts]
    raise ValueError(f"no state reconstruction for {env_id}")


def termination_margin(env_id: str, next_obs: np.ndarray) -> float:
    """How far a replayed next observation is from the env's termination boundary (inf: the env never terminates)."""
    return abs(abs(float(next_obs[1])) - 0.2) if env_id == PENDULUM else float("inf")


class Replay(NamedTuple):
    """The simulator's answer to a set of rows: next observations, rewards, terminations, termination margins."""

    next_observations: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    margins: np.ndarray


def replay(env_id: str, rows: Rows, unscale_action: Callable[[np.ndarray], np.ndarray]) -> Replay:
    """
    Step a fresh unwrapped env from the state of each row's observation with the row's action in env units (where
    the observation leaves the state open, :func:`simulator_states`, from the candidate whose step is closest to s').

    Rewards of Reacher-v5 read body positions after the step: those come from the step itself, so a state restored
    with ``set_state`` (which runs ``mj_forward``) gives the env's reward.

    :param env_id: the env
    :param rows: the rows (raw observations, scaled actions)
    :param unscale_action: [-1, 1] -> env units (the model's ``policy.unscale_action``)
    """
    env: Any = gym.make(env_id).unwrapped
    env.reset(seed=0)
    dtype = env.action_space.dtype
    next_obs, rewards, terminated, margins = [], [], [], []
    for obs, action, target in zip(rows.observations, rows.actions, rows.next_observations, strict=True):
        env_action = np.asarray(unscale_action(np.asarray(action, dtype=np.float32))).astype(dtype)
        outcomes = []
        for qpos, qvel in simulator_states(env_id, obs):
            env.set_state(qpos, qvel)
            outcomes.append(env.step(env_action)[:3])
        o, r, term = min(outcomes, key=lambda outcome: float(np.max(np.abs(outcome[0] - target))))
        next_obs.append(o), rewards.append(r), terminated.append(term), margins.append(termination_margin(env_id, o))
    env.close()
    return Replay(np.array(next_obs), np.array(rewards, dtype=np.float64), np.array(terminated), np.array(margins))


def assert_rows_replay(env_id: str, rows: Rows, model: Any, what: str) -> None:
    """
    Each row's s', r and done against the simulator from s with a (``what`` names the rows in failure messages).

    :param env_id: the env
    :param rows: raw rows (observations and rewards as the env produces them)
    :param model: the SB3 model (its ``policy.unscale_action``)
    :param what: e.g. "imagined rows sampled by the paper schedule"
    """
    assert rows.n > 0, f"no {what}"
    result = replay(env_id, rows, model.policy.unscale_action)
    np.testing.assert_allclose(
        rows.next_observations, result.next_observations, rtol=RTOL, atol=ATOL, err_msg=f"{what}: s' is not the step from s"
    )
    np.testing.assert_allclose(rows.rewards, result.rewards, rtol=RTOL, atol=ATOL, err_msg=f"{what}: r is not the step's")
    decided = result.margins > TERMINATION_MARGIN
    np.testing.assert_array_equal(
        rows.dones[decided].astype(bool), result.terminated[decided], err_msg=f"{what}: done is not the step's termination"
    )


# ----------------------------------------------------------------------------------------------------------------------
# Rows of the stores and of sampled minibatches


def stored_imagined_rows(buffer: ImaginationReplayBuffer) -> tuple[Rows, np.ndarray]:
    """The imagined store as written (raw), and its truncation flags."""
    n = buffer.imagined_size()
    rows = Rows(
        buffer.imagined_observations[:n],
        buffer.imagined_actions[:n],
        buffer.imagined_rewards[:n],
        buffer.imagined_next_observations[:n],
        buffer.imagined_terminated[:n],
    )
    return rows, buffer.imagined_truncated[:n].astype(bool)


def stored_real_rows(buffer: ImaginationReplayBuffer) -> Rows:
    """The real store (raw), with SB3's dones (terminations: a timeout is no done)."""
    n = buffer.size()
    flat = lambda x: x[:n].reshape(n * buffer.n_envs, *x.shape[2:])  # noqa: E731
    return Rows(
        flat(buffer.observations),
        flat(buffer.actions),
        flat(buffer.rewards),
        flat(buffer.next_observations),
        flat(buffer.dones * (1 - buffer.timeouts)),
    )


def row_keys(rows: Rows) -> list[bytes]:
    """One key per row: (s, a, s') in float32 (the imagined store's dtype)."""
    joined = np.concatenate([rows.observations, rows.actions, rows.next_observations], axis=1).astype(np.float32)
    return [row.tobytes() for row in joined]


def rows_of(batch: ReplayBufferSamples) -> Rows:
    """A sampled minibatch as :class:`Rows`."""
    n = len(batch.observations)
    values = [x.cpu().numpy().astype(np.float64) for x in batch[:5]]
    return Rows(
        values[0].reshape(n, -1),
        values[1].reshape(n, -1),
        values[4].reshape(n),
        values[2].reshape(n, -1),
        values[3].reshape(n),
    )


def unnormalize(rows: Rows, vec_normalize: VecNormalize) -> Rows:
    """Rows sampled through a VecNormalize, back in the env's units (its ``unnormalize_obs`` / ``_reward``)."""
    return rows._replace(
        observations=vec_normalize.unnormalize_obs(rows.observations),
        next_observations=vec_normalize.unnormalize_obs(rows.next_observations),
        rewards=vec_normalize.unnormalize_reward(rows.rewards),
    )


def sample_classified(
    buffer: ImaginationReplayBuffer, batch_size: int, n_batches: int, env: VecNormalize | None = None
) -> tuple[Rows, Rows]:
    """
    ``n_batches`` minibatches sampled as the algorithm samples them (the schedule attached, as during ``learn``),
    each row classified by matching (s, a, s') against the real store; the number of real rows must be the
    schedule's count.

    :return: (real rows, imagined rows), still normalised when ``env`` is given
    """
    real_store = stored_real_rows(buffer)
    if env is not None:
        real_store = real_store._replace(
            observations=env.normalize_obs(real_store.observations),
            next_observations=env.normalize_obs(real_store.next_observations),
        )
    real_keys = set(row_keys(real_store))
    schedule = buffer.schedule
    real_parts, imagined_parts = [], []
    schedule.attach()  # outside learn(): as an imagination callback does for the length of learn()
    try:
        for _ in range(n_batches):
            before = schedule.n_real_sampled
            rows = rows_of(buffer.sample(batch_size, env=env))
            is_real = np.array([key in real_keys for key in row_keys(rows)])
            assert is_real.sum() == schedule.n_real_sampled - before, "rows matching the real store != real rows counted"
            real_parts.append(rows.take(is_real)), imagined_parts.append(rows.take(~is_real))
    finally:
        schedule.detach()
    return Rows.concatenate(real_parts), Rows.concatenate(imagined_parts)


def truncation_flags(rows: Rows, buffer: ImaginationReplayBuffer) -> np.ndarray:
    """For raw imagined rows: whether each is stored as a truncation (the store looked up by (s, a, s'))."""
    stored, truncated = stored_imagined_rows(buffer)
    flag = dict(zip(row_keys(stored), truncated.tolist(), strict=True))
    return np.array([flag[key] for key in row_keys(rows)], dtype=bool)


# ----------------------------------------------------------------------------------------------------------------------
# Runs

L_PENDULUM, L_REACHER = 5, 3
BATCH = 16


def make_model(algo: str, env: Any, schedule: dict[str, Any]) -> Any:
    """A tiny NAF / TD3 / SAC; NAF and TD3 with Gaussian exploration noise, SAC samples its own (imagined actions then
    never equal real ones, so (s, a, s') tells the two stores apart)."""
    probe = env if not isinstance(env, str) else gym.make(env)
    n_actions = int(np.prod(probe.action_space.shape))
    kwargs: dict[str, Any] = {
        "seed": 0,
        "learning_starts": 20,
        "batch_size": BATCH,
        "buffer_size": 2000,
        "policy_kwargs": {"net_arch": [16]},
        **schedule,
    }
    if algo != "sac":
        kwargs["action_noise"] = NormalActionNoise(np.zeros(n_actions), 0.3 * np.ones(n_actions))
    cls = {"naf": NAF, "td3": TD3, "sac": SAC}[algo]
    return cls("MlpPolicy", env, **kwargs)


def imagination_run(
    algo: str, env_id: str, schedule: str, n_steps: int = 80, vec_normalize: bool = False
) -> tuple[Any, ImaginationRolloutCallback]:
    """Train briefly with true-model imagination; ``schedule`` is "paper" (I = 1, l) or "mbpo" (r = 0.25)."""
    length = L_PENDULUM if env_id == PENDULUM else L_REACHER
    if schedule == "paper":
        arguments = paper_schedule(1, length)
    else:
        arguments = mbpo_schedule(real_ratio=0.25, gradient_steps=1)
    env: Any = env_id
    if vec_normalize:  # large clips: the test un-normalises sampled rows, exact only without clipping
        env = VecNormalize(make_vec_env(env_id, n_envs=2, seed=0), clip_obs=1e6, clip_reward=1e6)
    model = make_model(algo, env, arguments)
    callback = ImaginationRolloutCallback("true", rollout_length=length, n_rollouts=6, rollout_freq=10)
    model.learn(n_steps, callback=callback)
    return model, callback


def assert_rollout_structure(buffer: ImaginationReplayBuffer, length: int) -> None:
    """
    The imagined store holds whole rollouts in order: each row's s is the previous row's s' inside a rollout, a
    rollout ends at its first termination (done) or is cut off after ``length`` steps (truncation, not done), and no
    row is both.
    """
    rows, truncated = stored_imagined_rows(buffer)
    terminated = rows.dones.astype(bool)
    assert not np.any(terminated & truncated), "a row is both a termination and a truncation"
    ends = terminated | truncated
    assert ends[-1], "the store ends inside a rollout"
    starts = np.concatenate([[0], np.flatnonzero(ends)[:-1] + 1])
    for start, end in zip(starts, np.flatnonzero(ends), strict=True):
        steps = end - start + 1
        assert steps <= length, f"a rollout of {steps} > l = {length} steps"
        assert terminated[end] or steps == length, "a rollout stopped before l steps without a termination"
        np.testing.assert_array_equal(
            rows.observations[start + 1 : end + 1], rows.next_observations[start:end], err_msg="rollout steps do not chain"
        )


# ----------------------------------------------------------------------------------------------------------------------
# Tests


CASES = [
    pytest.param("naf", PENDULUM, "paper", id="naf-pendulum-paper"),
    pytest.param("td3", PENDULUM, "mbpo", id="td3-pendulum-mbpo"),
    pytest.param("naf", REACHER, "mbpo", id="naf-reacher-mbpo"),
    pytest.param("sac", REACHER, "paper", id="sac-reacher-paper"),
]


@pytest.mark.parametrize("algo, env_id, schedule", CASES)
def test_sampled_rows_replay_on_the_simulator(algo: str, env_id: str, schedule: str) -> None:
    """
    Every row of the minibatches the algorithm samples, imagined and real, is a transition of the simulator: s' and
    r of the step from s with the unscaled action, done = the step's termination (InvertedPendulum-v5's pole falls in
    imagined rollouts too; their cut-offs are sampled and must not be dones). Both schedules: the paper's (whole real
    or imagined minibatches) and MBPO's (mixed ones). InvertedPendulum's actions are +-3, so a stored unscaled action
    fails the replay; the stored store itself must replay and chain rollout by rollout.
    """
    model, callback = imagination_run(algo, env_id, schedule)
    buffer = model.replay_buffer
    length = L_PENDULUM if env_id == PENDULUM else L_REACHER
    stored, truncated = stored_imagined_rows(buffer)
    assert truncated.any() and (env_id != PENDULUM or stored.dones.any())  # cut-offs, and pole falls on the pendulum
    assert_rows_replay(env_id, stored, model, "stored imagined rows")
    assert_rollout_structure(buffer, length)

    n_batches = 4 * (1 + length) if schedule == "paper" else 12
    real, imagined = sample_classified(buffer, BATCH, n_batches)
    assert_rows_replay(env_id, imagined, model, f"imagined rows sampled by the {schedule} schedule")
    assert_rows_replay(env_id, real, model, f"real rows sampled by the {schedule} schedule")
    # the minibatches did exercise the cases that matter: cut-off rows (not dones) and, on the pendulum, terminations
    assert truncation_flags(imagined, buffer).any()
    assert env_id != PENDULUM or (imagined.dones.any() and real.dones.any())
    assert callback.n_terminations == int(stored.dones.sum())


@pytest.mark.parametrize(
    "algo, env_id, schedule",
    [
        pytest.param("naf", PENDULUM, "paper", id="naf-pendulum-paper"),
        pytest.param("td3", REACHER, "mbpo", id="td3-reacher-mbpo"),
    ],
)
def test_rows_sampled_under_vecnormalize_unnormalise_to_transitions(algo: str, env_id: str, schedule: str) -> None:
    """
    Under VecNormalize (two envs) the stores hold raw rows and sampling normalises both parts with the env's
    statistics: the raw stored rows replay, rows sampled raw (env=None) replay, and rows sampled normalised replay
    once un-normalised with the same VecNormalize (unnormalize_obs / unnormalize_reward).
    """
    model, _ = imagination_run(algo, env_id, schedule, n_steps=50, vec_normalize=True)
    buffer, vec_normalize = model.replay_buffer, model.get_vec_normalize_env()
    assert vec_normalize is not None
    length = L_PENDULUM if env_id == PENDULUM else L_REACHER
    stored, _ = stored_imagined_rows(buffer)
    assert_rows_replay(env_id, stored, model, "stored imagined rows (raw under VecNormalize)")
    n_batches = 2 * (1 + length) if schedule == "paper" else 6
    real, imagined = sample_classified(buffer, BATCH, n_batches)
    assert_rows_replay(env_id, imagined, model, "imagined rows sampled raw (env=None)")
    assert_rows_replay(env_id, real, model, "real rows sampled raw (env=None)")

    real, imagined = sample_classified(buffer, BATCH, n_batches, env=vec_normalize)
    assert not np.allclose(imagined.observations, unnormalize(imagined, vec_normalize).observations)  # were normalised
    assert_rows_replay(env_id, unnormalize(imagined, vec_normalize), model, "imagined rows sampled normalised")
    assert_rows_replay(env_id, unnormalize(real, vec_normalize), model, "real rows sampled normalised")
