"""
Real and imagined data apart (Algorithm 2's R and R_f): a replay buffer that stores the real transitions exactly as
SB3's ``ReplayBuffer`` does and imagined ones (short model rollouts) in a separate store of their own capacity, and
whose ``sample()`` draws from both in a configured way. The algorithms' ``train()`` stays untouched, so NAF, TD3,
SAC and DDPG all train on imagined data through the same call they always make.
"""

import warnings
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_naf.common.schedule import ImaginationSchedule


class ImaginationReplayBuffer(ReplayBuffer):
    """
    SB3's ``ReplayBuffer`` for the real transitions, plus a ring store for imagined ones that never evicts real data.

    Which minibatch is real and which imagined is its :class:`~sb3_naf.common.schedule.ImaginationSchedule`'s
    (Algorithm 2's ``imagined_per_real=l`` or MBPO's ``real_ratio=r``; :func:`paper_schedule` and
    :func:`mbpo_schedule` build the algorithm's arguments). Imagined rows are sampled only while an imagination
    callback is attached to the schedule and it is not switched off: a model without imagination that loads this
    buffer (``load_replay_buffer``) trains on its real rows only, with a warning.

    Imagined rows are float32 (whatever the observation dtype), written in bulk by :meth:`add_imagined` (SB3's
    ``extend`` is a Python loop over ``add``); ``dones`` there are terminations only: the cut-off of a rollout after
    ``l`` steps is a truncation and bootstraps, as SB3 treats time limits. Under ``VecNormalize`` both parts are
    normalised at sampling time with the same statistics. Only flat ``Box`` observations; no
    ``optimize_memory_usage`` (its ``next_obs`` is the following row).

    :param buffer_size: capacity of the real part (SB3's ``buffer_size``)
    :param observation_space: observation space
    :param action_space: action space
    :param device: PyTorch device
    :param n_envs: number of parallel envs (real part)
    :param optimize_memory_usage: must be False
    :param handle_timeout_termination: SB3's timeout handling for the real part
    :param imagined_buffer_size: capacity of the imagined part in transitions (oldest overwritten first)
    :param schedule: the update schedule (pass it in ``replay_buffer_kwargs``, so that the model saves it); None:
        one built from ``imagined_per_real`` / ``real_ratio``
    :param imagined_per_real: shorthand for ``schedule=ImaginationSchedule(imagined_per_real=l)``
    :param real_ratio: shorthand for ``schedule=ImaginationSchedule(real_ratio=r)``; neither given: ``real_ratio=0.5``
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        imagined_buffer_size: int = 100_000,
        schedule: ImaginationSchedule | None = None,
        imagined_per_real: int | None = None,
        real_ratio: float | None = None,
    ) -> None:
        if not isinstance(observation_space, spaces.Box):
            raise ValueError(
                f"ImaginationReplayBuffer stores flat Box observations, got {observation_space} (Dict observations / HER "
                "are not supported with imagination rollouts)"
            )
        if optimize_memory_usage:
            raise ValueError("ImaginationReplayBuffer does not support optimize_memory_usage=True")
        if imagined_buffer_size < 1:
            raise ValueError(f"imagined_buffer_size must be >= 1, got {imagined_buffer_size}")
        if schedule is None:
            if imagined_per_real is None and real_ratio is None:
                real_ratio = 0.5
            schedule = ImaginationSchedule(imagined_per_real or 0, real_ratio)
        elif imagined_per_real is not None or real_ratio is not None:
            raise ValueError("pass either schedule= or imagined_per_real / real_ratio, not both")
        if not isinstance(schedule, ImaginationSchedule):
            raise TypeError(f"schedule must be an ImaginationSchedule, got {type(schedule).__name__}")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=False,
            handle_timeout_termination=handle_timeout_termination,
        )
        self.imagined_buffer_size = int(imagined_buffer_size)
        self.schedule = schedule
        obs_dim, act_dim = int(np.prod(self.obs_shape)), self.action_dim
        self.imagined_observations = np.zeros((self.imagined_buffer_size, obs_dim), dtype=np.float32)
        self.imagined_next_observations = np.zeros((self.imagined_buffer_size, obs_dim), dtype=np.float32)
        self.imagined_actions = np.zeros((self.imagined_buffer_size, act_dim), dtype=np.float32)
        self.imagined_rewards = np.zeros(self.imagined_buffer_size, dtype=np.float32)
        self.imagined_terminated = np.zeros(self.imagined_buffer_size, dtype=np.float32)
        self.imagined_truncated = np.zeros(self.imagined_buffer_size, dtype=np.float32)
        self.imagined_pos = 0
        self.imagined_full = False
        #: imagined transitions written so far (also those overwritten since)
        self.n_imagined_added = 0
        self._warned_detached = False

    @property
    def imagined_per_real(self) -> int:
        """l of the paper schedule (0 under ``real_ratio``)."""
        return self.schedule.imagined_per_real

    @property
    def real_ratio(self) -> float | None:
        """r of the MBPO schedule (None under the paper schedule)."""
        return self.schedule.real_ratio

    @property
    def n_real_sampled(self) -> int:
        """Real rows sampled so far (the schedule's count)."""
        return self.schedule.n_real_sampled

    @property
    def n_imagined_sampled(self) -> int:
        """Imagined rows sampled so far (the schedule's count)."""
        return self.schedule.n_imagined_sampled

    def imagined_size(self) -> int:
        """Imagined transitions currently stored."""
        return self.imagined_buffer_size if self.imagined_full else self.imagined_pos

    def add_imagined(
        self,
        observations: np.ndarray,
        next_observations: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray | None = None,
    ) -> None:
        """
        Write a batch of imagined transitions in one vectorised call (oldest imagined rows are overwritten first).

        :param observations: ``(B, *obs_shape)`` raw observations
        :param next_observations: ``(B, *obs_shape)``
        :param actions: ``(B, *action_shape)`` actions scaled to [-1, 1], as SB3 stores them
        :param rewards: (B,) raw rewards
        :param terminated: (B,) true terminations (the only ``dones`` the target masks)
        :param truncated: (B,) rollouts cut off after this step (bootstrapped; kept for accounting)
        """
        n = len(observations)
        if n == 0:
            return
        columns: tuple[tuple[np.ndarray, np.ndarray], ...] = (
            (self.imagined_observations, np.reshape(observations, (n, -1))),
            (self.imagined_next_observations, np.reshape(next_observations, (n, -1))),
            (self.imagined_actions, np.reshape(actions, (n, -1))),
            (self.imagined_rewards, np.reshape(rewards, n)),
            (self.imagined_terminated, np.reshape(terminated, n)),
            (self.imagined_truncated, np.zeros(n) if truncated is None else np.reshape(truncated, n)),
        )
        for store, values in columns:
            if values.shape[1:] != store.shape[1:]:
                raise ValueError(f"imagined data of shape {values.shape[1:]} for a store of shape {store.shape[1:]}")
        if n > self.imagined_buffer_size:  # only the newest fit
            columns = tuple((store, values[-self.imagined_buffer_size :]) for store, values in columns)
            n = self.imagined_buffer_size
        idx = (self.imagined_pos + np.arange(n)) % self.imagined_buffer_size
        for store, values in columns:
            store[idx] = values
        self.n_imagined_added += len(observations)
        self.imagined_full = self.imagined_full or self.imagined_pos + n >= self.imagined_buffer_size
        self.imagined_pos = int((self.imagined_pos + n) % self.imagined_buffer_size)

    def peek(
        self, batch_size: int, imagined: bool, rng: np.random.Generator, env: VecNormalize | None = None
    ) -> ReplayBufferSamples:
        """
        A minibatch of one part, drawn with ``rng``, for diagnostics: neither the schedule's counters nor numpy's
        global generator (which SB3's sampling uses) are touched, so looking changes no training run.

        :param batch_size: rows
        :param imagined: the imagined part (else the real one)
        :param rng: the generator of the row indices
        :param env: the VecNormalize to normalise with, as in :meth:`sample`
        :return: the rows as :meth:`sample` returns them
        """
        if imagined:
            return self._imagined_samples(batch_size, env, rng.integers(0, self.imagined_size(), size=batch_size))
        inds = rng.integers(0, self.buffer_size if self.full else self.pos, size=batch_size)
        envs = rng.integers(0, self.n_envs, size=batch_size)
        dones = self.dones[inds, envs] * (1 - self.timeouts[inds, envs])  # SB3's: timeouts are not terminations
        data = (
            self._normalize_obs(self.observations[inds, envs], env),
            self.actions[inds, envs],
            self._normalize_obs(self.next_observations[inds, envs], env),
            dones.reshape(-1, 1),
            self._normalize_reward(self.rewards[inds, envs].reshape(-1, 1), env),
        )
        return ReplayBufferSamples(*(self.to_torch(np.asarray(array)) for array in data))  # (Box observations only)

    def _imagined_samples(
        self, batch_size: int, env: VecNormalize | None, inds: np.ndarray | None = None
    ) -> ReplayBufferSamples:
        if inds is None:
            inds = np.random.randint(0, self.imagined_size(), size=batch_size)
        obs_shape = (batch_size, *self.obs_shape)
        data = (
            self._normalize_obs(self.imagined_observations[inds].reshape(obs_shape), env),
            self.imagined_actions[inds],
            self._normalize_obs(self.imagined_next_observations[inds].reshape(obs_shape), env),
            self.imagined_terminated[inds].reshape(-1, 1),
            self._normalize_reward(self.imagined_rewards[inds].reshape(-1, 1), env),
        )
        return ReplayBufferSamples(*tuple(self.to_torch(np.asarray(x, dtype=np.float32)) for x in data))

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """
        A minibatch by the schedule: real rows only unless imagination is on and imagined rows exist.

        :param batch_size: rows
        :param env: the VecNormalize to normalise observations and rewards with, as in SB3
        :return: SB3's ``ReplayBufferSamples`` (``dones`` = terminations)
        """
        has_imagined = self.imagined_size() > 0
        if has_imagined and not self.schedule.attached and not self.schedule.switched_off and not self._warned_detached:
            self._warned_detached = True
            warnings.warn(
                f"This ImaginationReplayBuffer stores {self.imagined_size()} imagined transitions, but no imagination "
                "callback runs on the model that samples it: it trains on the real transitions only. (An "
                "ImaginationRolloutCallback attaches the schedule when it starts.)",
                UserWarning,
                stacklevel=2,
            )
        n_real, n_imagined = self.schedule.split(batch_size, has_imagined)
        if n_imagined == 0:
            return super().sample(batch_size, env=env)
        if n_real == 0:
            return self._imagined_samples(batch_size, env)
        real, imagined = super().sample(n_real, env=env), self._imagined_samples(n_imagined, env)
        # the real part keeps SB3's dtypes (float64 observations of MuJoCo envs): imagined rows are cast to them
        return ReplayBufferSamples(*(th.cat([a, b.to(a.dtype)]) for a, b in zip(real[:5], imagined[:5], strict=True)))

    def __setstate__(self, state: dict[str, Any]) -> None:
        if "schedule" not in state:  # the schedule's fields on the buffer itself (no schedule object): they become one
            ratio, per_real = state.pop("real_ratio", None), state.pop("imagined_per_real", 0)
            state.pop("tau_without_imagination", None)  # dropped: such a model's saved tau is already tau / (1 + l)
            schedule = ImaginationSchedule(per_real if ratio is None else 0, ratio)
            schedule.switched_off = not state.pop("sample_imagined", True)
            schedule.n_real_sampled = state.pop("n_real_sampled", 0)
            schedule.n_imagined_sampled = state.pop("n_imagined_sampled", 0)
            state.pop("_calls", None)
            state["schedule"] = schedule
        state.setdefault("_warned_detached", False)
        self.__dict__.update(state)


def bind_schedule(algorithm: Any) -> ImaginationSchedule:
    """
    The schedule the model owns, made the one its buffer samples by (an imagination callback calls this at set-up).

    The model's copy (``replay_buffer_kwargs["schedule"]``, saved with ``model.save``) is the owner. A buffer
    loaded with ``load_replay_buffer`` brings a pickled copy of its own: it is replaced by the model's (a warning
    says so when the two differ, e.g. a buffer saved at another time than the model). A buffer built from the
    ``imagined_per_real`` / ``real_ratio`` shorthand puts its schedule into the model's ``replay_buffer_kwargs``.

    :param algorithm: an SB3 off-policy algorithm with an :class:`ImaginationReplayBuffer`
    :return: the schedule
    """
    buffer = algorithm.replay_buffer
    assert isinstance(buffer, ImaginationReplayBuffer)
    kwargs = dict(algorithm.replay_buffer_kwargs or {})
    owner = kwargs.get("schedule")
    if owner is None:
        for key in ("imagined_per_real", "real_ratio"):
            kwargs.pop(key, None)
        kwargs["schedule"] = buffer.schedule
        algorithm.replay_buffer_kwargs = kwargs
        return buffer.schedule
    if owner is not buffer.schedule:
        if not owner.state_equal(buffer.schedule):
            warnings.warn(
                f"The replay buffer's schedule ({buffer.schedule!r}) is not the model's ({owner!r}): the buffer was "
                "saved at another time than the model. Training goes on with the model's",
                UserWarning,
                stacklevel=2,
            )
        buffer.schedule = owner
    return owner


def imagination_schedule(algorithm: Any) -> ImaginationSchedule | None:
    """
    :param algorithm: an SB3 off-policy algorithm
    :return: the schedule its buffer samples by (None without an :class:`ImaginationReplayBuffer`)
    """
    buffer = getattr(algorithm, "replay_buffer", None)
    return buffer.schedule if isinstance(buffer, ImaginationReplayBuffer) else None


def paper_schedule(
    updates_per_step: int = 1, rollout_length: int = 10, imagined_buffer_size: int = 100_000, tau: float | None = None
) -> dict[str, Any]:
    """
    Algorithm 2's update schedule as algorithm arguments: I real minibatches per ``train()`` call (SB3's
    ``gradient_steps``: one call per vectorised env step with ``train_freq=1``), and I * l imagined ones while an
    imagination callback runs and imagined rows exist (``NAF("MlpPolicy", env, **paper_schedule(1, 10))``; also for
    TD3 / SAC / DDPG). With one env that is the paper's I real and I * l imagined updates per env step; with ``n``
    envs a call follows ``n`` real transitions, as for SB3's own ``gradient_steps``.

    Algorithm 2 moves the target network after every update, so with imagination it moves 1 + l times as far per
    real step as without. ``tau=`` (the per-update rate the algorithm would use without imagination, e.g. 0.005)
    instead spreads it: ``tau / (1 + l)`` per update while imagining, so the target network moves per real step as it
    does without imagination (benchmarks/acceleration.py's ``naf_imr_tau`` row measures both).

    :param updates_per_step: I
    :param rollout_length: l
    :param imagined_buffer_size: capacity of the imagined store
    :param tau: the Polyak rate to spread over the 1 + l updates of each real step; ``None``: the algorithm's own
        ``tau`` after every update (the paper's form)
    :return: ``gradient_steps`` (= I), ``replay_buffer_class`` and ``replay_buffer_kwargs`` (with the
        :class:`~sb3_naf.common.schedule.ImaginationSchedule`), and ``tau`` when given
    """
    if updates_per_step < 1 or rollout_length < 1:
        raise ValueError(f"need updates_per_step >= 1 and rollout_length >= 1, got {updates_per_step}, {rollout_length}")
    if tau is not None and not 0.0 < tau <= 1.0:
        raise ValueError(f"tau must be in (0, 1], got {tau}")
    schedule: dict[str, Any] = {
        "gradient_steps": int(updates_per_step),
        "replay_buffer_class": ImaginationReplayBuffer,
        "replay_buffer_kwargs": {
            "imagined_buffer_size": imagined_buffer_size,
            "schedule": ImaginationSchedule(imagined_per_real=rollout_length, spread_tau=tau is not None),
        },
    }
    if tau is not None:
        schedule["tau"] = tau
    return schedule


def mbpo_schedule(real_ratio: float = 0.05, gradient_steps: int = 20, imagined_buffer_size: int = 400_000) -> dict[str, Any]:
    """
    MBPO's update schedule as algorithm arguments (Janner et al. 2019): ``gradient_steps`` updates per ``train()``
    call, each minibatch ``round(real_ratio * B)`` real rows and the rest imagined once imagined rows exist.

    :param real_ratio: fraction of real rows per minibatch [MBPO: 0.05]
    :param gradient_steps: updates per ``train()`` call [MBPO: 20 policy updates per env step]
    :param imagined_buffer_size: capacity of the imagined store [MBPO: rollouts of the last few model epochs; 400
        rollouts per step x 1000 steps]
    :return: ``gradient_steps``, ``replay_buffer_class`` and ``replay_buffer_kwargs`` (with the schedule)
    """
    if gradient_steps < 1:
        raise ValueError(f"gradient_steps must be >= 1, got {gradient_steps}")
    return {
        "gradient_steps": int(gradient_steps),
        "replay_buffer_class": ImaginationReplayBuffer,
        "replay_buffer_kwargs": {
            "imagined_buffer_size": imagined_buffer_size,
            "schedule": ImaginationSchedule(real_ratio=real_ratio),
        },
    }
