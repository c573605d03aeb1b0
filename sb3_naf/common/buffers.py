"""
Real and imagined data apart (Algorithm 2's R and R_f): a replay buffer that stores the real transitions exactly as
SB3's ``ReplayBuffer`` does and imagined ones (short model rollouts) in a separate store of their own capacity, and
whose ``sample()`` draws from both in a configured way. The algorithms' ``train()`` stays untouched, so NAF, TD3,
SAC and DDPG all train on imagined data through the same call they always make.
"""

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize


class ImaginationReplayBuffer(ReplayBuffer):
    """
    SB3's ``ReplayBuffer`` for the real transitions, plus a ring store for imagined ones that never evicts real data.

    Sampling, two schedules (imagined data is used only once some is stored; until then every minibatch is real):

    - ``imagined_per_real=l`` (the paper's Algorithm 2): ``sample()`` calls cycle through one real minibatch and
      ``l`` imagined ones. With ``gradient_steps = I * (1 + l)`` per env step the algorithm does the paper's I updates
      on real and I * l on imagined minibatches (:func:`paper_schedule` builds these arguments).
    - ``real_ratio=r`` (MBPO): every minibatch holds ``round(r * batch_size)`` real rows and the rest imagined.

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
    :param imagined_per_real: ``l``: imagined minibatches per real one (paper schedule); 0 with ``real_ratio``
    :param real_ratio: fraction of real rows in each minibatch (MBPO schedule), or None for the paper schedule
    :param tau_without_imagination: the per-update Polyak rate that :func:`paper_schedule` spread over each real
        step's 1 + l updates (``tau=``), restored when imagination is switched off; None: tau was not spread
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
        imagined_per_real: int = 0,
        real_ratio: float | None = 0.5,
        tau_without_imagination: float | None = None,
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
        if imagined_per_real < 0:
            raise ValueError(f"imagined_per_real must be >= 0, got {imagined_per_real}")
        if real_ratio is not None and not 0.0 <= real_ratio <= 1.0:
            raise ValueError(f"real_ratio must be in [0, 1] or None, got {real_ratio}")
        if (real_ratio is None) == (imagined_per_real == 0):
            raise ValueError(
                "choose one sampling schedule: imagined_per_real=l > 0 with real_ratio=None (the paper's: l imagined "
                "minibatches per real one), or real_ratio=r with imagined_per_real=0 (MBPO's mixed minibatches)"
            )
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
        self.imagined_per_real = int(imagined_per_real)
        self.real_ratio = real_ratio
        self.tau_without_imagination = tau_without_imagination
        #: False once imagination is switched off (``ImaginationRolloutCallback(stop_after_episodes=...)``): every
        #: minibatch is then real, the stored imagined rows are no longer trained on
        self.sample_imagined = True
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
        #: rows sampled from each part (what ``imagination/real_sampled`` / ``imagined_sampled`` report)
        self.n_real_sampled = 0
        self.n_imagined_sampled = 0
        self._calls = 0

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

        :param observations: (B, *obs_shape) raw observations
        :param next_observations: (B, *obs_shape)
        :param actions: (B, *action_shape) actions scaled to [-1, 1], as SB3 stores them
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

    def _imagined_samples(self, batch_size: int, env: VecNormalize | None) -> ReplayBufferSamples:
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
        A minibatch by the configured schedule: real only until imagined data exists, and again once imagination is
        switched off (:meth:`switch_off_imagination`).

        :param batch_size: rows
        :param env: the VecNormalize to normalise observations and rewards with, as in SB3
        :return: SB3's ``ReplayBufferSamples`` (``dones`` = terminations)
        """
        if self.imagined_size() == 0 or not self.sample_imagined:
            self.n_real_sampled += batch_size
            return super().sample(batch_size, env=env)
        if self.real_ratio is None:  # paper: 1 real minibatch, then imagined_per_real imagined ones
            phase = self._calls % (1 + self.imagined_per_real)
            self._calls += 1
            if phase == 0:
                self.n_real_sampled += batch_size
                return super().sample(batch_size, env=env)
            self.n_imagined_sampled += batch_size
            return self._imagined_samples(batch_size, env)
        n_real = round(self.real_ratio * batch_size)
        parts = []
        if n_real > 0:
            parts.append(super().sample(n_real, env=env))
        if batch_size - n_real > 0:
            parts.append(self._imagined_samples(batch_size - n_real, env))
        self.n_real_sampled += n_real
        self.n_imagined_sampled += batch_size - n_real
        if len(parts) == 1:
            return parts[0]
        real, imagined = parts
        # the real part keeps SB3's dtypes (float64 observations of MuJoCo envs): imagined rows are cast to them
        return ReplayBufferSamples(*(th.cat([a, b.to(a.dtype)]) for a, b in zip(real[:5], imagined[:5], strict=True)))

    def __setstate__(self, state: dict[str, Any]) -> None:
        # buffers pickled (save_replay_buffer) before the switch-off existed load as still imagining
        state.setdefault("sample_imagined", True)
        state.setdefault("tau_without_imagination", None)
        self.__dict__.update(state)

    def switch_off_imagination(self, algorithm: Any) -> None:
        """
        Algorithm 2 without imagination from now on: every minibatch real, and under the paper's schedule the
        algorithm's I * (1 + l) updates per env step back to I (``gradient_steps // (1 + l)``: the I * l imagined
        updates are dropped, not replaced by real ones) with the Polyak rate that :func:`paper_schedule` spread
        restored. Stored imagined rows are kept (their counters too) but no longer sampled.

        :param algorithm: the SB3 off-policy algorithm training on this buffer (its ``gradient_steps`` and ``tau``
            are set)
        """
        if not self.sample_imagined:
            return
        self.sample_imagined = False
        if self.real_ratio is None and algorithm.gradient_steps > 0:  # -1: as many updates as env steps, kept
            algorithm.gradient_steps = max(1, algorithm.gradient_steps // (1 + self.imagined_per_real))
        if self.tau_without_imagination is not None and hasattr(algorithm, "tau"):
            algorithm.tau = self.tau_without_imagination


def paper_schedule(
    updates_per_step: int = 1, rollout_length: int = 10, imagined_buffer_size: int = 100_000, tau: float | None = None
) -> dict[str, Any]:
    """
    Algorithm 2's update schedule as algorithm arguments: each env step, I updates on real minibatches and I * l on
    imagined ones (``NAF("MlpPolicy", env, **paper_schedule(1, 10))``; also for TD3 / SAC / DDPG).

    Algorithm 2 moves the target network after every update, so with imagination it moves 1 + l times as far per
    real step as without. ``tau=`` (the per-update rate the algorithm would use without imagination, e.g. 0.005)
    instead returns ``tau / (1 + l)``: the target network then moves per real step as it does without imagination
    (benchmarks/acceleration.py's ``naf_imr_tau`` row measures both).

    :param updates_per_step: I
    :param rollout_length: l
    :param imagined_buffer_size: capacity of the imagined store
    :param tau: the Polyak rate to spread over the 1 + l updates of each real step; ``None``: the algorithm's own
        ``tau`` after every update (the paper's form)
    :return: ``gradient_steps``, ``replay_buffer_class`` and ``replay_buffer_kwargs`` (and ``tau`` when given)
    """
    if updates_per_step < 1 or rollout_length < 0:
        raise ValueError(f"need updates_per_step >= 1 and rollout_length >= 0, got {updates_per_step}, {rollout_length}")
    schedule: dict[str, Any] = {
        "gradient_steps": updates_per_step * (1 + rollout_length),
        "replay_buffer_class": ImaginationReplayBuffer,
        "replay_buffer_kwargs": {
            "imagined_per_real": rollout_length,
            "real_ratio": None,
            "imagined_buffer_size": imagined_buffer_size,
        },
    }
    if tau is not None:
        if not 0.0 < tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {tau}")
        schedule["tau"] = tau / (1 + rollout_length)
        schedule["replay_buffer_kwargs"]["tau_without_imagination"] = tau
    return schedule
