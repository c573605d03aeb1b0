"""Minimal gymnasium environments used by the tests (deterministic given the seed; the registered ones render blank
``rgb_array`` frames)."""

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class SpaceEnv(gym.Env):
    """
    Env with arbitrary observation/action spaces; observations are samples of the observation space, the reward
    is 0. Episodes are truncated after ``max_steps`` steps, and terminate earlier with probability
    ``terminate_prob`` at each step.
    """

    def __init__(
        self,
        observation_space: spaces.Space | None = None,
        action_space: spaces.Space | None = None,
        max_steps: int = 20,
        terminate_prob: float = 0.0,
    ) -> None:
        super().__init__()
        self.observation_space = observation_space if observation_space is not None else spaces.Box(-1, 1, (3,), np.float32)
        self.action_space = action_space if action_space is not None else spaces.Box(-1, 1, (2,), np.float32)
        self.max_steps = max_steps
        self.terminate_prob = terminate_prob
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.observation_space.seed(seed)
        self._t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self._t += 1
        terminated = bool(self.np_random.random() < self.terminate_prob)
        return self.observation_space.sample(), 0.0, terminated, self._t >= self.max_steps, {}


class BanditEnv(gym.Env):
    """
    One-step continuous bandit: random observation ``x`` in [-1, 1]^obs_dim, reward ``-sum((a - target)^2)``,
    terminated after one step. The optimal scaled action is ``target`` whatever ``x`` is.
    """

    def __init__(self, target: float = 0.3, obs_dim: int = 2, action_dim: int = 1) -> None:
        super().__init__()
        self.target = float(target)
        self.observation_space = spaces.Box(-1.0, 1.0, (obs_dim,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (action_dim,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        return self.np_random.uniform(-1, 1, self.observation_space.shape).astype(np.float32), {}

    def step(self, action):
        reward = -float(np.sum((np.asarray(action, dtype=np.float64) - self.target) ** 2))
        obs = self.np_random.uniform(-1, 1, self.observation_space.shape).astype(np.float32)
        return obs, reward, True, False, {}


class BlankFramesEnv(gym.Env):
    """
    Base of the registered test envs: they take ``render_mode="rgb_array"``, which SB3 passes when it makes an env from
    its id (``maybe_make_env``, ``make_vec_env``), and render blank frames (there is nothing to draw).
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, render_mode: str | None = None) -> None:
        super().__init__()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode

    def render(self) -> np.ndarray | None:
        return np.zeros((32, 32, 3), np.uint8) if self.render_mode == "rgb_array" else None


class LinearQuadraticEnv(BlankFramesEnv):
    """
    Discrete-time linear-quadratic regulator: ``x' = A x + B u``, reward ``-(x^T Q x + u^T R u)``.

    Initial states are uniform in ``init_center + [-init_scale, init_scale]^d``; episodes are truncated (never terminated)
    after ``horizon`` steps, so the infinite-horizon discounted optimum applies (SB3 bootstraps on truncation).
    The observation is the state itself.
    """

    def __init__(
        self,
        a: np.ndarray,
        b: np.ndarray,
        q: np.ndarray,
        r: np.ndarray,
        action_bound: float = 2.0,
        init_scale: float = 1.0,
        state_bound: float = 5.0,
        horizon: int = 20,
        init_center: Any = None,
        render_mode: str | None = None,
    ) -> None:
        super().__init__(render_mode)
        self.a, self.b, self.q, self.r = (np.atleast_2d(np.asarray(m, dtype=np.float64)) for m in (a, b, q, r))
        self.state_dim, self.action_dim = self.b.shape
        self.init_scale = init_scale
        self.state_bound = state_bound
        self.horizon = horizon
        self.observation_space = spaces.Box(-state_bound, state_bound, (self.state_dim,), np.float32)
        self.action_space = spaces.Box(-action_bound, action_bound, (self.action_dim,), np.float32)
        self._x = np.zeros(self.state_dim)
        self._t = 0
        self.init_center = np.zeros(self.state_dim) if init_center is None else np.asarray(init_center, np.float64)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._x = self.init_center + self.np_random.uniform(-self.init_scale, self.init_scale, self.state_dim)
        self._t = 0
        return self._x.astype(np.float32), {}

    def step(self, action):
        u = np.clip(np.asarray(action, dtype=np.float64), self.action_space.low, self.action_space.high)
        x = self._x
        reward = -float(x @ self.q @ x + u @ self.r @ u)
        self._x = np.clip(self.a @ x + self.b @ u, -self.state_bound, self.state_bound)
        self._t += 1
        return self._x.astype(np.float32), reward, False, self._t >= self.horizon, {}


class NaNRewardWrapper(gym.Wrapper):
    """Returns ``bad_value`` (NaN by default) as reward from step ``after`` on."""

    def __init__(self, env: gym.Env, after: int = 0, bad_value: float = float("nan")) -> None:
        super().__init__(env)
        self.after = after
        self.bad_value = bad_value
        self._n = 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._n += 1
        if self._n > self.after:
            reward = self.bad_value
        return obs, reward, terminated, truncated, info


def discounted_lqr_gain(
    a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray, gamma: float, n_iter: int = 10_000
) -> np.ndarray:
    """
    Optimal gain ``K`` (``u* = -K x``) of the discounted infinite-horizon LQR, by iterating the Riccati recursion

        P <- Q + gamma A^T P A - gamma^2 A^T P B (R + gamma B^T P B)^-1 B^T P A

    to its fixed point (numpy only; the discount is the same as scaling A and B by sqrt(gamma)).
    """
    a, b, q, r = (np.atleast_2d(np.asarray(m, dtype=np.float64)) for m in (a, b, q, r))
    p = q.copy()
    for _ in range(n_iter):
        gain = np.linalg.solve(r + gamma * b.T @ p @ b, gamma * b.T @ p @ a)
        p_new = q + gamma * a.T @ p @ (a - b @ gain)
        if np.max(np.abs(p_new - p)) < 1e-12:
            p = p_new
            break
        p = p_new
    return np.linalg.solve(r + gamma * b.T @ p @ b, gamma * b.T @ p @ a)


class EpisodeTagEnv(BlankFramesEnv):
    """
    Observations ``[episode_id, t]``: a random id drawn at each reset and the step count, so that every stored
    transition names its episode and step. Episodes terminate with probability ``terminate_prob`` per step and are
    truncated by the registered TimeLimit; the reward is ``t`` (non-zero, distinct per step).
    """

    def __init__(self, terminate_prob: float = 0.1, render_mode: str | None = None) -> None:
        super().__init__(render_mode)
        self.observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.terminate_prob = terminate_prob
        self._id = 0.0
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._id = float(self.np_random.uniform(1.0, 2.0))
        self._t = 0
        return np.array([self._id, 0.0]), {}

    def step(self, action):
        self._t += 1
        terminated = bool(self.np_random.random() < self.terminate_prob)
        return np.array([self._id, float(self._t)]), float(self._t), terminated, False, {}


EPISODE_TAG_ID = "sb3_naf_tests/EpisodeTag-v0"
if EPISODE_TAG_ID not in gym.envs.registry:
    gym.register(EPISODE_TAG_ID, entry_point=EpisodeTagEnv, max_episode_steps=12)

#: A 2-D double integrator (LinearQuadraticEnv) from a nearly fixed start, 20 steps: the kind of task local linear
#: models fit (tests/test_learned_models.py)
LINEAR_QUADRATIC_ID = "sb3_naf_tests/LinearQuadratic-v0"
if LINEAR_QUADRATIC_ID not in gym.envs.registry:
    gym.register(
        LINEAR_QUADRATIC_ID,
        entry_point=LinearQuadraticEnv,
        max_episode_steps=20,
        kwargs={
            "a": [[1.0, 0.1], [0.0, 1.0]],
            "b": [[0.005], [0.1]],
            "q": [[1.0, 0.0], [0.0, 0.1]],
            "r": [[0.01]],
            "init_scale": 0.05,
            "init_center": [1.0, 0.0],
            "horizon": 20,
        },
    )
