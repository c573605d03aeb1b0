"""Replay-buffer helpers."""

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples


class FastReplaySampler:
    """
    Samples a plain SB3 :class:`~stable_baselines3.common.buffers.ReplayBuffer` through zero-copy torch views.

    ``ReplayBuffer.sample`` indexes every numpy array, then copies each result into a new tensor (``to_torch``).
    Here the buffer's arrays are wrapped once with ``torch.from_numpy`` (shared memory, so rows added later are
    seen) and each minibatch is one ``index_select`` per field: the same rows, values and random draws as SB3
    (``np.random.randint`` for the rows, then for the envs), about 4x faster for a 256-batch of Reacher-v5
    (0.05 ms instead of 0.23 ms, measured with ``benchmarks/throughput.py --profile``).

    Only exact ``ReplayBuffer`` instances are handled; subclasses (n-step, HER, Dict buffers) and VecNormalize
    go through their own ``sample``, see :meth:`supports`.

    :param device: device of the returned tensors
    """

    def __init__(self, device: th.device | str = "cpu") -> None:
        self.device = th.device(device)
        self._buffer: ReplayBuffer | None = None
        self._arrays: tuple[np.ndarray | None, ...] = ()

    @staticmethod
    def supports(buffer: object, vec_normalize_env: object | None) -> bool:
        """Whether ``buffer`` can be sampled here (a plain ReplayBuffer, no observation normalisation)."""
        return type(buffer) is ReplayBuffer and vec_normalize_env is None

    def _views(self, buffer: ReplayBuffer) -> None:
        # `next_observations` does not exist with optimize_memory_usage=True (next obs = the following row)
        arrays = (
            buffer.observations,
            getattr(buffer, "next_observations", None),
            buffer.actions,
            buffer.rewards,
            buffer.dones,
            buffer.timeouts,
        )
        # Rebuild when the buffer or one of its arrays was replaced (e.g. `load_replay_buffer`).
        if self._buffer is buffer and all(a is b for a, b in zip(arrays, self._arrays, strict=True)):
            return
        rows = buffer.buffer_size * buffer.n_envs
        self._obs = th.from_numpy(buffer.observations).view(rows, -1)
        self._next_obs = None if buffer.optimize_memory_usage else th.from_numpy(buffer.next_observations).view(rows, -1)
        self._actions = th.from_numpy(buffer.actions).view(rows, -1)
        self._rewards = th.from_numpy(buffer.rewards).view(rows)
        self._dones = th.from_numpy(buffer.dones).view(rows)
        self._timeouts = th.from_numpy(buffer.timeouts).view(rows)
        self._buffer = buffer
        self._arrays = arrays

    def sample(self, buffer: ReplayBuffer, batch_size: int) -> ReplayBufferSamples:
        """
        :param buffer: a plain ReplayBuffer (see :meth:`supports`)
        :param batch_size: number of transitions ``B``
        :return: samples with the buffer's dtypes: observations ``B x *obs_shape``, actions ``B x n``,
            rewards and dones ``B x 1`` (``dones`` exclude time-limit truncations, as in SB3)
        """
        self._views(buffer)
        # Same draws as ReplayBuffer.sample / _get_samples, so seeded runs match SB3's sampler.
        if not buffer.optimize_memory_usage:
            upper_bound = buffer.buffer_size if buffer.full else buffer.pos
            batch_inds = np.random.randint(0, upper_bound, size=batch_size)
        elif buffer.full:
            batch_inds = (np.random.randint(1, buffer.buffer_size, size=batch_size) + buffer.pos) % buffer.buffer_size
        else:
            batch_inds = np.random.randint(0, buffer.pos, size=batch_size)
        env_inds = np.random.randint(0, high=buffer.n_envs, size=(batch_size,))
        idx = th.from_numpy(batch_inds * buffer.n_envs + env_inds)
        if self._next_obs is None:
            next_idx = th.from_numpy(((batch_inds + 1) % buffer.buffer_size) * buffer.n_envs + env_inds)
            next_obs = self._obs.index_select(0, next_idx)
        else:
            next_obs = self._next_obs.index_select(0, idx)
        dones = self._dones.index_select(0, idx) * (1.0 - self._timeouts.index_select(0, idx))
        obs_shape = buffer.obs_shape
        data = (
            self._obs.index_select(0, idx).view(batch_size, *obs_shape),
            self._actions.index_select(0, idx),
            next_obs.view(batch_size, *obs_shape),
            dones.unsqueeze(1),
            self._rewards.index_select(0, idx).unsqueeze(1),
        )
        # dtypes as stored, like SB3's sampler (observations are cast by the policy's preprocessing)
        return ReplayBufferSamples(*(tensor.to(self.device) for tensor in data))
