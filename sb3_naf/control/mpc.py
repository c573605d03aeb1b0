"""
Model-predictive control with iLQG (appendix 1.5): at every step, a few iLQG iterations over a receding horizon H
from the env's current simulator state, warm-started with the previous plan shifted by one step; the first action is
applied. On the true model (:class:`~sb3_naf.dynamics.MujocoModel`) this is the paper's "MPC" controller.
"""

from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from sb3_naf.common.env_util import MPC_DIRECTIONS, WrapperChain
from sb3_naf.common.utils import in_process_envs
from sb3_naf.control.ilqg import ILQG, ILQGResult
from sb3_naf.dynamics.base import DynamicsModel


def _envs(env: gym.Env | VecEnv) -> list[gym.Env]:
    """The envs a controller acts on (a DummyVecEnv's, or one env), wrappers included."""
    if isinstance(env, VecEnv):
        return in_process_envs(env, "MPCController")
    return [env]


class MPCController:
    """
    Receding-horizon iLQG, usable like an SB3 policy: ``predict(obs, state, episode_start)`` returns actions in
    the env's units, so ``evaluate_policy(mpc, env)`` works.

    :param model: a dynamics model that can read an env's state (``model.get_state(env)``), e.g. ``MujocoModel``,
        or a model on observations with ``states_from_observations`` (``TVLGModel``: it plans from the observation
        passed to ``predict`` and the episode's step index, read from the env's ``TimeLimit``)
    :param env: the env (or DummyVecEnv) being controlled: its simulator state is read at every ``predict``, and
        ``predict`` returns actions in its (wrapped) action units. Action wrappers other than ``RescaleAction`` and
        ``ClipAction`` cannot be inverted and are refused (ValueError)
    :param horizon: H, the planning horizon in env steps
    :param iterations: iLQG iterations per control step (the appendix: 1-3)
    :param initial_action: (m,) action the first plan is filled with (default: the middle of the action bounds)
    :param ilqg_kwargs: more :class:`ILQG` arguments (regularisation schedule, line search, tolerances)
    :param noise_scale: c of the appendix's Eq. (2): ``predict(deterministic=False)`` samples the first action from
        N(u_0, -c Q_uu,0^-1) (the maximum-entropy linear-Gaussian controller at the current state, with the Q_uu of
        the step's last backward pass), clipped to the bounds: exploration in MPC episodes. 0 (default): no noise.
        c absorbs the reward scale (Reacher-v5, H = 20: c = 0.02 gives a standard deviation of about 0.09 per action
        dimension, c = 0.05 about 0.15; ``last_noise_std`` reports it)
    :param seed: seed of the noise generator (None: ``MPCEpisodeCallback`` seeds it from the algorithm's seed)
    """

    def __init__(
        self,
        model: DynamicsModel,
        env: gym.Env | VecEnv,
        horizon: int = 20,
        iterations: int = 1,
        initial_action: np.ndarray | None = None,
        ilqg_kwargs: dict[str, Any] | None = None,
        noise_scale: float = 0.0,
        seed: int | None = None,
    ) -> None:
        if iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {iterations}")
        if noise_scale < 0:
            raise ValueError(f"noise_scale must be >= 0, got {noise_scale}")
        self.noise_scale = float(noise_scale)
        self.rng = np.random.default_rng(seed)
        #: whether the noise stream was chosen by the user (``seed``); callbacks seed only unseeded controllers
        self.user_seeded = seed is not None
        #: per-dimension standard deviation of the last sampled action's noise, (m,) (zeros when none was added)
        self.last_noise_std = np.zeros(model.action_dim)
        self.model = model
        envs = _envs(env)
        #: a model on observations (``TVLGModel``: state [x, t]) plans from the observation and the step index of each
        #: env's episode, in the (wrapped) env's own action units; a simulator model from the simulator state
        self.observation_model = callable(getattr(model, "states_from_observations", None))
        #: the envs as given (their TimeLimit counts the step index for an observation model)
        self.wrapped_envs = envs
        #: the unwrapped envs whose simulator state is read at every ``predict``
        self.envs = [e.unwrapped for e in envs]
        #: per env: simulator action units (what iLQG plans in) -> the units of the env's own (wrapped) action
        #: space, which ``predict`` returns (e.g. through a ``RescaleAction``); identity for an observation model
        self.action_units = [
            (lambda u: u) if self.observation_model else WrapperChain(e, "MPCController", MPC_DIRECTIONS).action_from_simulator
            for e in envs
        ]
        self.horizon = int(horizon)
        self.iterations = int(iterations)
        self.ilqg = ILQG(model, self.horizon, max_iterations=self.iterations, **(ilqg_kwargs or {}))
        middle = 0.5 * (model.action_low + model.action_high)
        self.initial_action = middle if initial_action is None else np.asarray(initial_action, dtype=np.float64)
        self.plans = [self._initial_plan() for _ in self.envs]
        self.mus = [self.ilqg.mu_init for _ in self.envs]
        #: the last iLQG result per env
        self.last_results: list[ILQGResult | None] = [None for _ in self.envs]
        #: control steps whose backward pass failed (the shifted last good plan was applied)
        self.n_failures = 0
        #: control steps taken
        self.n_steps = 0

    def seed(self, seed: int | None) -> None:
        """Re-seed the Eq. (2) noise generator (a callback does this from the algorithm's seed when ``seed`` was None)."""
        self.rng = np.random.default_rng(seed)

    def _initial_plan(self) -> np.ndarray:
        return np.tile(self.initial_action, (self.horizon, 1))

    def reset(self, index: int | None = None) -> None:
        """Forget the plan of one env (``index``) or of all: the next step plans from scratch."""
        for i in range(len(self.envs)) if index is None else [index]:
            self.plans[i] = self._initial_plan()
            self.mus[i] = self.ilqg.mu_init
            self.last_results[i] = None

    def act(self, state: np.ndarray, index: int = 0, deterministic: bool = True) -> np.ndarray:
        """
        One MPC step from a model state.

        :param state: (state_dim,)
        :param index: which env's plan to warm-start from and update
        :param deterministic: False adds the Eq. (2) noise of ``noise_scale`` (none after a failed backward pass)
        :return: (m,) action in env units
        """
        result = self.ilqg.solve(state, self.plans[index], mu=self.mus[index], compute_gains=False)
        self.n_steps += 1
        fell_back = result.failed_backward or not np.all(np.isfinite(result.actions))
        if fell_back:
            # Fall back to the last good plan (the shifted one iLQG started from), and regularise more next time.
            self.n_failures += 1
            actions = np.clip(self.plans[index], self.model.action_low, self.model.action_high)
            self.mus[index] = min(self.ilqg.mu_max, max(self.mus[index], 1.0) * 10.0)
        else:
            actions = result.actions
            self.mus[index] = max(result.mu, self.ilqg.mu_min)
        self.last_results[index] = result
        # Warm start: shift by one step, repeat the last action at the end (the nominal plan, not the noisy action).
        self.plans[index] = np.concatenate([actions[1:], actions[-1:]])
        self.last_noise_std = np.zeros(self.model.action_dim)
        # No Eq. (2) noise around a fallback plan: its Q_uu is not negative definite (or not finite).
        if deterministic or self.noise_scale == 0.0 or fell_back:
            return actions[0].copy()
        return self.sample_action(actions[0], result.Quu[0])

    def sample_action(self, mean: np.ndarray, quu: np.ndarray) -> np.ndarray:
        """
        Eq. (2)'s maximum-entropy action: u ~ N(mean, -c quu^-1), clipped to the bounds.

        :param mean: (m,) the nominal action
        :param quu: (m, m) negative-definite Q_uu of the reward-to-go at this step
        :return: (m,) the sampled action
        """
        # -quu = L L^T  =>  cov = c (L L^T)^-1 = c L^-T L^-1: u = mean + sqrt(c) L^-T z has that covariance, and its
        # diagonal is c times the column sums of squares of L^-1.
        chol_inv = np.linalg.inv(np.linalg.cholesky(-0.5 * (quu + quu.T)))
        z = self.rng.standard_normal(len(mean))
        noise = np.sqrt(self.noise_scale) * (chol_inv.T @ z)
        self.last_noise_std = np.sqrt(self.noise_scale * np.sum(np.square(chol_inv), axis=0))
        return np.clip(mean + noise, self.model.action_low, self.model.action_high)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """
        SB3's policy API. The observation only gives the batch size: MPC plans from each env's simulator state.
        Actions come in the units of each env's own action space (through its ``RescaleAction`` wrappers, if any),
        so they can be stepped and stored as they are; :meth:`act` works in the simulator's units.

        :param observation: (n_envs, obs_dim) or (obs_dim,)
        :param episode_start: (n_envs,) True where an episode starts (its plan is reset)
        :param deterministic: False samples from Eq. (2)'s linear-Gaussian controller (``noise_scale`` > 0)
        :return: actions (n_envs, m) (or (m,) for one unbatched observation) and no recurrent state
        """
        obs = next(iter(observation.values())) if isinstance(observation, dict) else np.asarray(observation)
        batched = obs.ndim > 1
        n = obs.shape[0] if batched else 1
        if n != len(self.envs):
            raise ValueError(f"{n} observations for {len(self.envs)} envs")
        actions = np.empty((n, self.model.action_dim), dtype=np.float32)
        rows = obs.reshape(n, -1)
        for i, env in enumerate(self.envs):
            if episode_start is not None and episode_start[i]:
                self.reset(i)
            if self.observation_model:  # [x, t]: the observation and its step index in the episode (the TimeLimit's)
                t = int(self.wrapped_envs[i].get_wrapper_attr("_elapsed_steps"))
                x = self.model.states_from_observations(rows[i : i + 1], np.array([t]))[0]  # type: ignore[attr-defined]
            else:
                x = self.model.get_state(env)  # type: ignore[attr-defined]
            actions[i] = self.action_units[i](self.act(x, i, deterministic=deterministic))
        return (actions if batched else actions[0]), None
