"""
MPC episodes mixed into NAF's replay data (the paper's "MPC-x", appendix 1.5 and Algorithm 2): a fraction x of all
episodes comes from an MPC controller on the true simulator, run on a private copy of the training env.
"""

import dataclasses
from collections import deque
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

ControllerFactory = Callable[[gym.Env], Any]


def default_mpc_factory(horizon: int = 20, iterations: int = 1, **model_kwargs: Any) -> ControllerFactory:
    """
    :return: a factory env -> ``MPCController(MujocoModel(env, **model_kwargs), env, horizon, iterations)``
    """

    def factory(env: gym.Env) -> Any:
        from sb3_naf.control.mpc import MPCController
        from sb3_naf.dynamics.mujoco_model import MujocoModel

        return MPCController(MujocoModel(env, **model_kwargs), env, horizon=horizon, iterations=iterations)

    return factory


def _training_env_spec(env: VecEnv) -> gym.envs.registration.EnvSpec:
    """The Gymnasium spec of the (first) training env, without the wrappers added after ``gym.make`` (SB3's Monitor)."""
    spec = env.get_attr("spec")[0]
    if spec is None:
        raise ValueError("MPCEpisodeCallback recreates the training env from its Gymnasium spec: make it with gym.make")
    return dataclasses.replace(spec, additional_wrappers=())


class MPCEpisodeCallback(BaseCallback):
    """
    Makes a fraction ``mpc_fraction`` of all episodes MPC episodes and adds their transitions to the algorithm's
    replay buffer the way SB3 stores its own: raw observations, actions scaled to [-1, 1], raw rewards, timeouts
    marked ``TimeLimit.truncated`` (so they are not terminations).

    After each episode of the algorithm ends, MPC episodes are run on a private copy of the training env (made from
    its Gymnasium spec, seeded from ``seed``) until MPC episodes / all episodes >= ``mpc_fraction``; they are written
    at that episode boundary, so one-step and n-step buffers stay consistent. MPC steps are real environment samples
    but not counted in ``num_timesteps``: they are logged as ``mpc/timesteps`` (with ``mpc/episodes``,
    ``mpc/ep_rew_mean``) so that benchmarks can charge them to the sample budget.

    :param mpc_fraction: x in [0, 1): the fraction of all episodes that are MPC episodes (MPC-0.5: one MPC episode per
        episode of the algorithm). x = 1 would leave no episodes of the algorithm, which a callback cannot arrange.
    :param controller_factory: private env -> controller with ``reset()`` and SB3-style ``predict(obs)`` (env
        units); default :func:`default_mpc_factory` (iLQG MPC on the true MuJoCo model)
    :param seed: seed of the private env's first reset (default: the algorithm's seed, or 0)
    :param verbose: 1 prints one line per MPC episode
    """

    def __init__(
        self,
        mpc_fraction: float,
        controller_factory: ControllerFactory | None = None,
        seed: int | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if not 0.0 <= mpc_fraction < 1.0:
            raise ValueError(f"mpc_fraction must be in [0, 1), got {mpc_fraction}")
        self.mpc_fraction = float(mpc_fraction)
        self.controller_factory = controller_factory or default_mpc_factory()
        self.seed = seed
        self.env: gym.Env | None = None
        self.controller: Any = None
        self.n_agent_episodes = 0
        self.n_mpc_episodes = 0
        self.n_mpc_timesteps = 0
        self.mpc_returns: deque[float] = deque(maxlen=100)
        self._episode_ended = False
        self._first_reset = True

    def _init_callback(self) -> None:
        model = self.model
        if not isinstance(model, OffPolicyAlgorithm):
            raise TypeError(
                f"MPCEpisodeCallback needs an off-policy algorithm with a replay buffer, got {type(model).__name__}"
            )
        buffer = model.replay_buffer
        # Only a flat (or n-step) ReplayBuffer can take whole episodes written at an episode boundary: HER keeps its own
        # episode bookkeeping per env, and optimize_memory_usage stores next_obs as the following row.
        if type(buffer) not in (ReplayBuffer, NStepReplayBuffer):
            raise TypeError(
                f"MPCEpisodeCallback writes MPC episodes into a ReplayBuffer or NStepReplayBuffer, not {type(buffer).__name__}"
            )
        assert buffer is not None
        if buffer.optimize_memory_usage:
            raise ValueError("MPCEpisodeCallback cannot inject episodes into a buffer with optimize_memory_usage=True")
        if model.n_envs != 1:
            raise ValueError(
                f"MPCEpisodeCallback needs n_envs=1 (it writes whole episodes into one buffer column), got {model.n_envs}"
            )
        training_env = model.get_env()
        assert training_env is not None
        spec = _training_env_spec(training_env)
        self.env = gym.make(spec)
        self.controller = self.controller_factory(self.env)
        if self.seed is None:
            self.seed = model.seed if model.seed is not None else 0

    def _on_step(self) -> bool:
        # on_step runs before SB3 stores the transition: remember the boundary, inject at the end of the rollout.
        if np.any(self.locals["dones"]):
            self.n_agent_episodes += int(np.sum(self.locals["dones"]))
            self._episode_ended = True
        return True

    def _on_rollout_end(self) -> None:
        if not self._episode_ended:
            return
        self._episode_ended = False
        while self.n_mpc_episodes < self.mpc_fraction * (self.n_mpc_episodes + self.n_agent_episodes):
            self.run_episode()
        self.logger.record("mpc/episodes", self.n_mpc_episodes)
        self.logger.record("mpc/timesteps", self.n_mpc_timesteps)
        if self.mpc_returns:
            self.logger.record("mpc/ep_rew_mean", float(np.mean(self.mpc_returns)))

    def run_episode(self) -> float:
        """Run one MPC episode on the private env and write it into the replay buffer. :return: its return"""
        assert self.env is not None and isinstance(self.model, OffPolicyAlgorithm)
        env, buffer, policy = self.env, self.model.replay_buffer, self.model.policy
        assert buffer is not None
        if self._first_reset:
            obs, _ = env.reset(seed=self.seed)
            self._first_reset = False
        else:
            obs, _ = env.reset()
        self.controller.reset()
        total, done = 0.0, False
        while not done:
            action, _ = self.controller.predict(obs, episode_start=np.array([False]))
            action = np.asarray(action, dtype=np.float32).reshape(env.action_space.shape)
            next_obs, reward, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
            # SB3's storage: scaled action in [-1, 1], raw observations, and a timeout that is not a termination.
            buffer_action = np.clip(policy.scale_action(action), -1.0, 1.0)
            buffer.add(
                np.asarray(obs)[None],
                np.asarray(next_obs)[None],
                buffer_action[None],
                np.array([reward], dtype=np.float32),
                np.array([done]),
                [{"TimeLimit.truncated": bool(truncated and not terminated)}],
            )
            obs = next_obs
            total += float(reward)
            self.n_mpc_timesteps += 1
        self.n_mpc_episodes += 1
        self.mpc_returns.append(total)
        if self.verbose >= 1:
            print(f"MPC episode {self.n_mpc_episodes}: return {total:.3f}")
        return total

    def _on_training_end(self) -> None:
        if self.env is not None:
            self.env.close()
