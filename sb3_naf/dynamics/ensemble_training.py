"""
The training data and bookkeeping of :meth:`EnsembleModel.fit <sb3_naf.dynamics.EnsembleModel.fit>`: checking the
transitions, the held-out split and the members' bootstrap resamples, each epoch's minibatch order, the per-member
best weights and early stopping, and reading the transitions of an SB3 replay buffer.
"""

from dataclasses import dataclass

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from torch import nn

#: The floor of the fitted targets' std: an output whose std in the data is at most this is a constant (not learned).
CONSTANT_STD = 1e-6


def fit_arrays(
    observations: np.ndarray,
    actions: np.ndarray,
    next_observations: np.ndarray,
    rewards: np.ndarray,
    state_dim: int,
    action_dim: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    The transitions as float64 arrays, checked.

    :param observations: (N, state_dim)
    :param actions: (N, action_dim), env units
    :param next_observations: (N, state_dim)
    :param rewards: (N,) or (N, 1)
    :param state_dim: the model's observation dimension
    :param action_dim: the model's action dimension
    :return: observations (N, state_dim), actions (N, action_dim), next_observations (N, state_dim), rewards (N,)
    :raises ValueError: for other shapes, N = 0 or non-finite values
    """
    obs = np.asarray(observations, dtype=np.float64)
    act = np.asarray(actions, dtype=np.float64)
    next_obs = np.asarray(next_observations, dtype=np.float64)
    rew = np.asarray(rewards, dtype=np.float64)
    rew = rew[:, 0] if rew.ndim == 2 and rew.shape[1] == 1 else rew
    n = len(obs)
    if (
        n == 0
        or obs.shape != (n, state_dim)
        or act.shape != (n, action_dim)
        or next_obs.shape != obs.shape
        or rew.shape != (n,)
    ):
        raise ValueError(
            f"Expected observations and next_observations (N, {state_dim}), actions (N, {action_dim}) "
            f"and rewards (N,) with N >= 1, got {obs.shape}, {next_obs.shape}, {act.shape}, {rew.shape}"
        )
    if not (np.isfinite(obs).all() and np.isfinite(act).all() and np.isfinite(next_obs).all() and np.isfinite(rew).all()):
        raise ValueError("The training data contains non-finite values: drop those transitions first")
    return obs, act, next_obs, rew


def holdout_size(n: int, holdout_ratio: float, max_holdout: int | None) -> int:
    """
    :param n: number of transitions N
    :param holdout_ratio: fraction held out, in [0, 1)
    :param max_holdout: cap on the held-out size (None: no cap)
    :return: the held-out size, round(N x holdout_ratio) capped; 0 when ``holdout_ratio`` is 0
    :raises ValueError: when ``holdout_ratio`` is outside [0, 1) or leaves no held-out or no training transition
    """
    if not 0.0 <= holdout_ratio < 1.0:
        raise ValueError(f"holdout_ratio must be in [0, 1), got {holdout_ratio}")
    n_holdout = round(n * holdout_ratio)
    if max_holdout is not None:
        n_holdout = min(n_holdout, max_holdout)
    if holdout_ratio > 0 and not 1 <= n_holdout < n:
        raise ValueError(f"{n} transitions are too few for holdout_ratio={holdout_ratio}: need a held-out set")
    return n_holdout


@dataclass
class FitSplit:
    """The random part of a fit's data: which transitions are held out and what each member trains on."""

    #: (n_holdout,) indices of the held-out transitions
    holdout: np.ndarray
    #: (N_train,) indices of the training transitions
    train: np.ndarray
    #: (E, N_train) each member's resample, indices into the training transitions
    resample: np.ndarray


def split_data(rng: np.random.Generator, n: int, n_holdout: int, n_members: int, bootstrap: bool) -> FitSplit:
    """
    A random held-out set, the rest for training, and each member's resample of the training set: with replacement
    (bootstrap, PETS) or the whole set. Draws one permutation of N, then (bootstrap) E x N_train integers.

    :param rng: the model's generator
    :param n: number of transitions N
    :param n_holdout: held-out size
    :param n_members: E
    :param bootstrap: resample with replacement; False: every member gets all training transitions
    """
    perm = rng.permutation(n)
    hold_idx, train_idx = perm[:n_holdout], perm[n_holdout:]
    n_train = len(train_idx)
    if bootstrap:
        resample = rng.integers(n_train, size=(n_members, n_train))
    else:
        resample = np.tile(np.arange(n_train), (n_members, 1))
    return FitSplit(hold_idx, train_idx, resample)


def epoch_order(rng: np.random.Generator, resample: np.ndarray) -> np.ndarray:
    """
    One epoch's order: each member's resample in its own random order (one ``rng.permuted`` of an (E, N_train) array).

    :param rng: the model's generator
    :param resample: (E, N_train) each member's resample
    :return: (E, N_train) indices into the training transitions, cut into minibatches along axis 1
    """
    n_members, n_train = resample.shape
    return np.take_along_axis(resample, rng.permuted(np.tile(np.arange(n_train), (n_members, 1)), axis=1), axis=1)


class BestMembers:
    """
    Per-member best weights for early stopping: a member whose held-out MSE improves by more than ``threshold``
    (relative) saves its weights; :attr:`epochs_since_update` counts the epochs since any member improved.

    :param network: the ensemble being fitted (its weights now are each member's first best)
    :param mse: (E,) held-out MSE of the weights now (kept, and updated in place, as :attr:`best_mse`)
    :param threshold: relative decrease of the held-out MSE that counts as an improvement
    :param always_improves: every epoch counts as an improvement for every member (a fit without a held-out set)
    :param device: the device of the network's parameters
    """

    def __init__(
        self, network: nn.Module, mse: np.ndarray, threshold: float, always_improves: bool, device: th.device
    ) -> None:
        self.network = network
        self.threshold = threshold
        self.always_improves = always_improves
        self.device = device
        #: (E,) each member's best held-out MSE
        self.best_mse = mse
        #: (epochs + 1) arrays (E,): the held-out MSE before training and after each epoch
        self.history = [mse.copy()]
        #: the network's state with each member's slice at its best weights
        self.best_state = {k: v.detach().clone() for k, v in network.state_dict().items()}
        #: (E,) the epoch of each member's best weights (0: before training)
        self.best_epoch = np.zeros(len(mse), dtype=int)
        self.epochs_since_update = 0

    def update(self, mse: np.ndarray, epoch: int) -> None:
        """
        Record an epoch's held-out MSE and save the weights of the members that improved.

        :param mse: (E,) held-out MSE after the epoch
        :param epoch: the epoch's number, from 1
        """
        self.history.append(mse)
        if self.always_improves:
            improved = np.ones(len(mse), bool)
        else:
            improved = (self.best_mse - mse) / np.abs(self.best_mse) > self.threshold
        if improved.any():
            members = th.as_tensor(np.flatnonzero(improved), device=self.device)
            with th.no_grad():
                for name, value in self.network.state_dict().items():
                    self.best_state[name][members] = value[members]
            self.best_mse[improved] = mse[improved]
            self.best_epoch[improved] = epoch
            self.epochs_since_update = 0
        else:
            self.epochs_since_update += 1


def replay_buffer_arrays(
    buffer: ReplayBuffer, n_recent: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    The transitions of an SB3 ``ReplayBuffer`` in env units, oldest first, rows (time) then env columns.

    SB3's off-policy algorithms store Box actions scaled to [-1, 1]; they are unscaled with the buffer's action
    bounds. Only the filled part counts (``buffer.size()`` rows; when full, the order starts at ``buffer.pos``).

    :param buffer: an SB3 ``ReplayBuffer`` with a flat Box observation space (not ``optimize_memory_usage``,
        which overwrites the last observation of each episode with the next episode's first)
    :param n_recent: only the last ``n_recent`` rows (a row holds ``buffer.n_envs`` transitions); None: all
    :return: observations (N, obs_dim), actions (N, action_dim), next_observations (N, obs_dim), rewards (N,),
        N = rows x n_envs
    """
    if isinstance(buffer, DictReplayBuffer) or not isinstance(buffer, ReplayBuffer):
        raise ValueError(f"Expected an SB3 ReplayBuffer on flat Box observations, got {type(buffer).__name__}")
    if buffer.optimize_memory_usage:
        raise ValueError(
            "A buffer with optimize_memory_usage=True holds the next episode's first observation in place of each "
            "episode's last next_observation: use optimize_memory_usage=False"
        )
    space = buffer.action_space
    if not isinstance(space, spaces.Box) or not (np.isfinite(space.low).all() and np.isfinite(space.high).all()):
        raise ValueError(f"Unscaling actions needs a Box action space with finite bounds, got {space}")
    if len(buffer.obs_shape) != 1:
        raise ValueError(f"Expected flat observations, got shape {buffer.obs_shape}")
    size = buffer.size()
    rows = size if n_recent is None else min(int(n_recent), size)
    if rows < 1:
        raise ValueError("The replay buffer holds no transitions (or n_recent < 1)")
    # Chronological: without wrap rows 0..pos-1; after a wrap the oldest row is pos.
    idx = (buffer.pos - rows + np.arange(rows)) % buffer.buffer_size

    def flat(array: np.ndarray) -> np.ndarray:
        return np.asarray(array[idx], dtype=np.float64).reshape(rows * buffer.n_envs, *array.shape[2:])

    scaled = flat(buffer.actions)
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    actions = low + 0.5 * (scaled + 1.0) * (high - low)  # the inverse of BasePolicy.scale_action
    return flat(buffer.observations), actions, flat(buffer.next_observations), flat(buffer.rewards)
