"""
The last N real episodes, time-indexed (N x T x d), beside SB3's flat replay buffer: the data of time-varying
linear-Gaussian fits (:class:`~sb3_naf.dynamics.tvlg.TVLGModel`, Sec. 5.3 of Gu et al. 2016; Levine & Abbeel 2014),
which regress x_{t+1} on [x_t; u_t] separately at each time step t and so need every episode aligned on its time index.
"""

from typing import Any

import numpy as np


class TrajectoryStore:
    """
    A ring buffer of the last ``capacity`` episodes, each stored from its first step on and padded to ``horizon``.

    Arrays are preallocated in float64: observations (capacity, horizon + 1, obs_dim), actions (capacity, horizon,
    action_dim), rewards (capacity, horizon), lengths (capacity,) and terminated flags (capacity,). Entries past an
    episode's length are NaN (observations, actions, rewards), so a consumer that forgets the lengths fails loudly.
    When full, a new episode overwrites the oldest one.

    Actions are stored in whatever units the caller gives them; the package stores them in the env's action units
    (the action-space bounds, not SB3's scaled [-1, 1]), the units of every :class:`~sb3_naf.dynamics.DynamicsModel`.

    An episode longer than ``horizon`` keeps its first ``horizon`` steps (the time-indexed fits have no step beyond
    the horizon); such episodes are counted in :attr:`n_clipped` and stored as not terminated (their terminal step, if
    any, was cut off).

    :param capacity: N, the number of episodes kept
    :param horizon: T, the most transitions kept of an episode
    :param observation_dim: dx (flat observations)
    :param action_dim: du
    """

    def __init__(self, capacity: int, horizon: int, observation_dim: int, action_dim: int) -> None:
        for name, value in (
            ("capacity", capacity),
            ("horizon", horizon),
            ("observation_dim", observation_dim),
            ("action_dim", action_dim),
        ):
            if int(value) != value or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        self.capacity = int(capacity)
        self.horizon = int(horizon)
        self.observation_dim = int(observation_dim)
        self.action_dim = int(action_dim)
        self._observations = np.full((self.capacity, self.horizon + 1, self.observation_dim), np.nan)
        self._actions = np.full((self.capacity, self.horizon, self.action_dim), np.nan)
        self._rewards = np.full((self.capacity, self.horizon), np.nan)
        self._lengths = np.zeros(self.capacity, dtype=np.int64)
        self._terminated = np.zeros(self.capacity, dtype=bool)
        #: episodes ever added (the ring's write position is n_added % capacity)
        self.n_added = 0
        #: episodes ever added that were longer than the horizon (and kept their first ``horizon`` steps)
        self.n_clipped = 0

    def __len__(self) -> int:
        """:return: the number of episodes held, min(n_added, capacity)"""
        return min(self.n_added, self.capacity)

    def __repr__(self) -> str:
        return (
            f"TrajectoryStore(capacity={self.capacity}, horizon={self.horizon}, observation_dim={self.observation_dim}, "
            f"action_dim={self.action_dim}, len={len(self)}, n_added={self.n_added})"
        )

    # -----------------------------------------------------------------------------------------------------------------
    def add_episode(self, observations: np.ndarray, actions: np.ndarray, rewards: np.ndarray, terminated: bool) -> None:
        """
        Store one episode (oldest one overwritten when full).

        :param observations: (L + 1, obs_dim) x_0..x_L, the reset observation first
        :param actions: (L, action_dim) u_0..u_{L-1}
        :param rewards: (L,) r_0..r_{L-1}
        :param terminated: whether the episode ended by a termination (not a truncation) after its last step
        """
        observations = np.asarray(observations, dtype=np.float64)
        actions = np.asarray(actions, dtype=np.float64)
        rewards = np.asarray(rewards, dtype=np.float64)
        if actions.ndim != 2 or actions.shape[1] != self.action_dim or len(actions) < 1:
            raise ValueError(f"Expected actions of shape (L, {self.action_dim}) with L >= 1, got {actions.shape}")
        length = len(actions)
        if observations.shape != (length + 1, self.observation_dim):
            raise ValueError(
                f"Expected observations of shape (L + 1, obs_dim) = ({length + 1}, {self.observation_dim}) for "
                f"{length} actions, got {observations.shape}"
            )
        if rewards.shape != (length,):
            raise ValueError(f"Expected rewards of shape (L,) = ({length},), got {rewards.shape}")
        if length > self.horizon:
            self.n_clipped += 1
            length, terminated = self.horizon, False
        slot = self.n_added % self.capacity
        self._observations[slot] = np.nan
        self._actions[slot] = np.nan
        self._rewards[slot] = np.nan
        self._observations[slot, : length + 1] = observations[: length + 1]
        self._actions[slot, :length] = actions[:length]
        self._rewards[slot, :length] = rewards[:length]
        self._lengths[slot] = length
        self._terminated[slot] = bool(terminated)
        self.n_added += 1

    def _order(self) -> np.ndarray:
        """:return: slot indices of the held episodes, oldest first"""
        n = len(self)
        return (self.n_added - n + np.arange(n)) % self.capacity

    def _gather(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return (
            self._observations[idx].copy(),
            self._actions[idx].copy(),
            self._rewards[idx].copy(),
            self._lengths[idx].copy(),
        )

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        Copies of the held episodes in chronological order (oldest first), NaN past each length: the arguments of
        :meth:`TVLGModel.fit <sb3_naf.dynamics.tvlg.TVLGModel.fit>`.

        :return: observations (n, T + 1, obs_dim), actions (n, T, action_dim), rewards (n, T), lengths (n,)
        """
        return self._gather(self._order())

    def recent(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        :meth:`arrays` of the ``k`` newest episodes (all of them when fewer are held), oldest first.

        :param k: k >= 1
        :return: observations (k', T + 1, obs_dim), actions (k', T, action_dim), rewards (k', T), lengths (k',)
        """
        if int(k) != k or k < 1:
            raise ValueError(f"recent(k) needs an integer k >= 1, got {k!r}")
        return self._gather(self._order()[-int(k) :])

    @property
    def terminated(self) -> np.ndarray:
        """(n,) bool: whether each held episode ended by a termination, oldest first"""
        return self._terminated[self._order()].copy()

    @property
    def lengths(self) -> np.ndarray:
        """(n,) int: the transitions of each held episode, oldest first"""
        return self._lengths[self._order()].copy()

    def clear(self) -> None:
        """Forget every episode (the counters restart at 0)."""
        self._observations[:] = np.nan
        self._actions[:] = np.nan
        self._rewards[:] = np.nan
        self._lengths[:] = 0
        self._terminated[:] = False
        self.n_added = 0
        self.n_clipped = 0

    # -----------------------------------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """
        The store as numpy arrays and ints (only the held episodes, oldest first), e.g. for ``np.savez(path, **d)``.

        :return: a dict that :meth:`from_state_dict` turns back into an equal store
        """
        observations, actions, rewards, lengths = self.arrays()
        return {
            "capacity": self.capacity,
            "horizon": self.horizon,
            "observation_dim": self.observation_dim,
            "action_dim": self.action_dim,
            "n_added": self.n_added,
            "n_clipped": self.n_clipped,
            "observations": observations,
            "actions": actions,
            "rewards": rewards,
            "lengths": lengths,
            "terminated": self.terminated,
        }

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> "TrajectoryStore":
        """
        Rebuild a store from :meth:`state_dict` (its ints may be 0-d arrays, as ``np.load`` returns them).

        :param state: the dict of :meth:`state_dict`
        :return: a store with the same episodes, counters and ring position
        """
        store = cls(int(state["capacity"]), int(state["horizon"]), int(state["observation_dim"]), int(state["action_dim"]))
        n_added = int(state["n_added"])
        lengths = np.asarray(state["lengths"], dtype=np.int64)
        n = len(lengths)
        if n != min(n_added, store.capacity):
            raise ValueError(f"The state holds {n} episodes, but n_added={n_added} and capacity={store.capacity}")
        # The held episodes go back to the slots they had, so later adds overwrite the oldest first.
        slots = (n_added - n + np.arange(n)) % store.capacity
        store._observations[slots] = np.asarray(state["observations"], dtype=np.float64)
        store._actions[slots] = np.asarray(state["actions"], dtype=np.float64)
        store._rewards[slots] = np.asarray(state["rewards"], dtype=np.float64)
        store._lengths[slots] = lengths
        store._terminated[slots] = np.asarray(state["terminated"], dtype=bool)
        store.n_added = n_added
        store.n_clipped = int(state["n_clipped"])
        return store
