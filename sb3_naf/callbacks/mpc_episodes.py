"""
MPC episodes mixed into NAF's replay data (the paper's "MPC-x", appendix 1.5 and Algorithm 2): a fraction x of all
episodes comes from an MPC controller on the true simulator. For x < 1 they run on a private copy of the training env
beside the algorithm's own episodes; for x = 1 (MPC-1) every episode is an MPC episode, collected by NAF's own loop
on the training env with the controller as its behaviour policy.
"""

import os
import warnings
from collections import deque
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit

from sb3_naf.common.buffers import ImaginationReplayBuffer
from sb3_naf.common.env_util import EnvFactory, rebuild_env
from sb3_naf.common.utils import derive_seed, in_process_envs

ControllerFactory = Callable[[gym.Env], Any]
#: (env, observation, env-unit action or None after the reset, first step of the episode, episode ended) -> None
StepListener = Callable[[gym.Env, Any, "np.ndarray | None", bool, bool], None]

# Keys of the streams derived from the callback's seed (sb3_naf.common.utils.derive_seed).
_SEED_PRIVATE_ENV, _SEED_CONTROLLER_NOISE = 1, 2

#: Version of the file written by :meth:`MPCEpisodeCallback.save` (files without one: LearnedILQGCallback's first
#: format, which holds only its store, controller, KL bound and counters).
CALLBACK_SAVE_FORMAT = 1


def default_mpc_factory(
    horizon: int = 20,
    iterations: int = 1,
    noise_scale: float = 0.0,
    seed: int | None = None,
    ilqg_kwargs: dict[str, Any] | None = None,
    **model_kwargs: Any,
) -> ControllerFactory:
    """
    :param horizon: MPC horizon H in env steps
    :param iterations: iLQG iterations per control step
    :param noise_scale: c of Eq. (2): MPC episodes sample their actions from N(u, -c Q_uu^-1) (0: no noise)
    :param seed: seed of the noise; the i-th controller made gets the stream (seed, i). None: the callback seeds
        them from its own seed (by default the algorithm's)
    :param ilqg_kwargs: more :class:`~sb3_naf.control.ILQG` arguments (e.g. ``alphas``, the line-search step sizes)
    :param model_kwargs: :class:`~sb3_naf.dynamics.MujocoModel` arguments (``nthread``, ``fd_method``, ...)
    :return: a factory env -> ``MPCController(MujocoModel(env, **model_kwargs), env, horizon, iterations, ...)``
    """
    made = 0

    def factory(env: gym.Env) -> Any:
        from sb3_naf.control.mpc import MPCController
        from sb3_naf.dynamics.mujoco_model import MujocoModel

        nonlocal made
        stream = derive_seed(seed, made)
        made += 1
        return MPCController(
            MujocoModel(env, **model_kwargs),
            env,
            horizon=horizon,
            iterations=iterations,
            ilqg_kwargs=ilqg_kwargs,
            noise_scale=noise_scale,
            seed=stream,
        )

    return factory


class _ControllerPool:
    """One controller per training env, as one SB3-style policy over the VecEnv (NAF's ``behavior_policy``)."""

    #: NAF drops a transient behaviour policy at the next learn(): it belongs to one run of the callback
    transient = True

    def __init__(self, controllers: list[Any]) -> None:
        self.controllers = controllers

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """:param observation: (n_envs, ...) or a dict of such :return: actions (n_envs, m) in env units"""
        actions = []
        for i, controller in enumerate(self.controllers):
            obs_i = (
                {key: value[i] for key, value in observation.items()}
                if isinstance(observation, dict)
                else np.asarray(observation)[i]
            )
            action, _ = controller.predict(obs_i, episode_start=np.array([False]), deterministic=deterministic)
            actions.append(np.asarray(action, dtype=np.float32).reshape(-1))
        return np.stack(actions), None


class SavedCallbackState:
    """The arrays of a saved callback file, with the keys asked for but absent (an older format) recorded."""

    def __init__(self, path: str, arrays: dict[str, np.ndarray]) -> None:
        self.path = path
        self.arrays = arrays
        #: keys :meth:`get` was asked for with a default and did not find (other than the format keys)
        self.missing: set[str] = set()

    def __contains__(self, key: str) -> bool:
        return key in self.arrays

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self.arrays:
            raise ValueError(f"{self.path} lacks {key!r}: is it a file written by a callback's save()?")
        return self.arrays[key]

    def get(self, key: str, default: Any) -> Any:
        if key in self.arrays:
            value = self.arrays[key]
            return value.item() if value.ndim == 0 else value
        if key not in ("format", "callback", "mpc_only"):
            self.missing.add(key)
        return default

    def optional(self, key: str) -> np.ndarray | None:
        """:return: the array, or None where the saved state had none (not a missing key)"""
        return self.arrays.get(key)

    def items(self) -> Any:
        return self.arrays.items()


class MPCEpisodeCallback(BaseCallback):
    """
    Makes a fraction ``mpc_fraction`` of all episodes MPC episodes (the paper's MPC-x) and adds their transitions to
    the algorithm's replay buffer the way SB3 stores its own: raw observations, actions scaled to [-1, 1], raw
    rewards, timeouts marked ``TimeLimit.truncated`` (so they are not terminations).

    - **x < 1**: after each episode of the algorithm ends, MPC episodes are run on a private copy of the training env
      until MPC episodes / all episodes >= x. The copy is built as the training env was: ``env_factory()``, or
      ``gym.make`` of the training env's full spec, which re-applies the wrappers added after ``gym.make``
      (``RescaleAction``, ``TimeLimit``, observation wrappers; SB3's ``Monitor`` is left out); a wrapper that cannot
      be re-applied, a VecEnv wrapper other than ``VecNormalize`` / ``VecMonitor``, or a copy whose spaces differ is
      refused at setup. The episodes are written exactly at the algorithm's episode boundary (after its terminal
      transition is stored, before the first transition of its next episode), so the n-step returns of one-step and
      n-step buffers never run from one episode into another, whatever ``train_freq``; and (``train_on_mpc_steps``)
      the algorithm then does the gradient steps it would have done for as many steps of its own (Algorithm 2
      updates I times per step of every episode, MPC or not). MPC steps are real environment samples but not
      counted in ``num_timesteps``. Works with any SB3 off-policy algorithm (NAF, TD3, SAC, DDPG), ``n_envs=1``,
      ``ReplayBuffer`` / ``NStepReplayBuffer``.
    - **x = 1** (MPC-1): there are no episodes of the algorithm, so the training envs themselves are the MPC envs:
      NAF collects with one controller per env as its ``behavior_policy`` (instead of ``mu + noise``, from the first
      step), so SB3's own loop stores the transitions and trains on them, every buffer type works (n-step, HER), and
      ``num_timesteps`` counts the MPC steps (``learn(total_timesteps)`` is the MPC sample budget). Needs NAF and
      in-process envs (a DummyVecEnv); the training envs are seeded by the algorithm.

    Controllers return actions in the units of the env they were made for, wrappers included (``MPCController``
    maps its plan through ``RescaleAction``); they are stored scaled with the algorithm's action space.

    Logged: ``mpc/episodes``, ``mpc/timesteps`` (MPC steps), ``mpc/ep_rew_mean`` (last 100 MPC episodes) and
    ``mpc/total_timesteps`` (all real env samples, the algorithm's and MPC's: what benchmarks charge to the budget).

    **Resume.** :meth:`save` / :meth:`load` carry what the callback accumulates (episode and step counters, the MPC
    returns, the fraction of a gradient step carried over, the run count that keys the private env's and the
    controllers' seeds), so that ``learn(N)``, saving the algorithm (``save``, ``save_replay_buffer``) and the callback,
    loading all of it into new objects and ``learn(M, reset_num_timesteps=False)`` collects what one
    ``learn(N)`` + ``learn(M, reset_num_timesteps=False)`` on the same objects collects (tests/test_resume_mpc.py),
    provided N ends at an episode boundary. Not carried: the env's mid-episode state (as in SB3, the loaded algorithm
    resets its env, so an episode in progress is cut short; with MPC-1 its return is not counted), and state kept by
    a ``controller_factory`` of its own (``default_mpc_factory(seed=s)`` counts the controllers it made: leave its
    seed None to have the callback seed them from the saved run count). Controllers are made afresh at each
    ``learn()`` in both cases, and reset at every episode.

    :param mpc_fraction: x in [0, 1]: the fraction of all episodes that are MPC episodes (MPC-0.5: one MPC episode per
        episode of the algorithm; MPC-1: only MPC episodes)
    :param controller_factory: env -> controller with ``reset()`` and SB3-style ``predict(obs, deterministic=...)``
        (env units; called with ``deterministic=False``, as for a behaviour policy); default
        :func:`default_mpc_factory` (iLQG MPC on the true MuJoCo model, noise-free unless given ``noise_scale``).
        Called once with the private env (x < 1) or once per training env (x = 1).
    :param seed: one seed for the callback's random streams: the private env's resets (x < 1) and the noise of
        every controller that was made without a seed of its own (``MPCController(seed=None)``, e.g. from
        ``default_mpc_factory(seed=None)``); a controller seeded by the user keeps its stream. Default: the algorithm's
        seed (None when that is None: OS entropy). Same seed, same run: the replay buffer, MPC episodes included, is
        reproduced bit for bit
    :param env_factory: x < 1: a function returning a fresh env built as the training env was (wrappers included), for
        training envs that ``gym.make`` cannot rebuild from their spec; its spaces are checked against the training env's
    :param train_on_mpc_steps: x < 1: do the algorithm's gradient steps for the injected MPC steps (as for its own
        steps, per its ``train_freq`` / ``gradient_steps``) once ``learning_starts`` is passed; ``False`` trains only
        per step of the algorithm. (x = 1: SB3's loop trains per MPC step.)
    :param verbose: 1 prints one line per MPC episode
    """

    #: namespace of the logged values (subclasses that run other controllers log under their own)
    log_prefix = "mpc"

    def __init__(
        self,
        mpc_fraction: float,
        controller_factory: ControllerFactory | None = None,
        seed: int | None = None,
        train_on_mpc_steps: bool = True,
        env_factory: EnvFactory | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if not 0.0 <= mpc_fraction <= 1.0:
            raise ValueError(f"mpc_fraction must be in [0, 1], got {mpc_fraction}")
        self.mpc_fraction = float(mpc_fraction)
        self.controller_factory = controller_factory or default_mpc_factory()
        self.seed = seed
        self.train_on_mpc_steps = train_on_mpc_steps
        self.env_factory = env_factory
        self.env: gym.Env | None = None
        #: the controller of the private env (x < 1), or the first training env's (x = 1)
        self.controller: Any = None
        #: x = 1: one controller per training env
        self.controllers: list[Any] = []
        self.n_agent_episodes = 0
        self.n_mpc_episodes = 0
        self.n_mpc_timesteps = 0
        #: gradient steps done for injected MPC steps (x < 1)
        self.n_mpc_gradient_steps = 0
        self.mpc_returns: deque[float] = deque(maxlen=100)
        #: x < 1: an episode of the algorithm ended and its MPC episodes are still to be written (at the boundary)
        self._boundary_pending = False
        self._first_reset = True
        self._n_runs = 0
        self._gradient_step_debt = 0.0
        self._running_returns: np.ndarray | None = None
        #: the algorithm's episodes that owe no controller episode (subclasses whose controller is not ready at once)
        self._agent_offset = 0
        #: functions called at each step of an x < 1 controller episode (:meth:`add_step_listener`); not saved
        self._step_listeners: list[StepListener] = []

    def add_step_listener(self, listener: StepListener) -> None:
        """
        Call ``listener(env, obs, action, first, done)`` at each step of every x < 1 controller episode: once after the
        reset (``first=True``, ``action=None``), then after each step with the env-unit action taken, the next
        observation and whether the episode ended there. ``env`` is the private env, in the state the observation
        was taken in (so a listener can record its simulator state). Adding a listener twice keeps one.
        (ImaginationRolloutCallback's ``controller_starts`` uses it; x = 1 episodes run on the training envs and are
        seen by every callback's ``_on_step``.)
        """
        if listener not in self._step_listeners:
            self._step_listeners.append(listener)

    @property
    def mpc_only(self) -> bool:
        """True for MPC-1 (x = 1): every episode is an MPC episode, collected on the training envs."""
        return self.mpc_fraction == 1.0

    @property
    def total_timesteps(self) -> int:
        """All real env samples so far: the algorithm's steps and the MPC steps (the same count for x = 1)."""
        model = getattr(self, "model", None)  # set by init_callback
        steps = model.num_timesteps if model is not None else 0
        return steps if self.mpc_only else steps + self.n_mpc_timesteps

    @property
    def base_seed(self) -> int | None:
        """The seed of the callback's streams: ``seed``, else the algorithm's seed (None: OS entropy)."""
        return self.seed if self.seed is not None else getattr(self.model, "seed", None)

    def _seed_controllers(self, controllers: list[Any]) -> None:
        """Seed the noise of the controllers made without a seed of their own, one stream each (run, index)."""
        for i, controller in enumerate(controllers):
            if callable(getattr(controller, "seed", None)) and getattr(controller, "user_seeded", True) is False:
                controller.seed(derive_seed(self.base_seed, _SEED_CONTROLLER_NOISE, self._n_runs, i))

    def _init_callback(self) -> None:
        model = self.model
        if not isinstance(model, OffPolicyAlgorithm):
            raise TypeError(
                f"MPCEpisodeCallback needs an off-policy algorithm with a replay buffer, got {type(model).__name__}"
            )
        self._n_runs += 1
        if self.mpc_only:
            self._init_mpc_only()
            return
        buffer = model.replay_buffer
        # Only a flat (or n-step) ReplayBuffer can take whole episodes written at an episode boundary: HER keeps its own
        # episode bookkeeping per env, and optimize_memory_usage stores next_obs as the following row.
        # (ImaginationReplayBuffer stores its real part as a ReplayBuffer does: MPC episodes are real data.)
        if type(buffer) not in (ReplayBuffer, NStepReplayBuffer, ImaginationReplayBuffer):
            raise TypeError(
                "MPCEpisodeCallback writes MPC episodes into a ReplayBuffer, NStepReplayBuffer or ImaginationReplayBuffer, "
                f"not {type(buffer).__name__}"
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
        if self.env is not None:
            self.env.close()
        self.env = rebuild_env(training_env, "MPCEpisodeCallback", self.env_factory)
        self._first_reset = True
        self.controller = self.controller_factory(self.env)
        self._seed_controllers([self.controller])

    def _init_mpc_only(self) -> None:
        """MPC-1: one controller per training env, installed as NAF's behaviour policy for the run."""
        if not hasattr(self.model, "behavior_policy"):
            raise TypeError(
                "MPCEpisodeCallback(mpc_fraction=1) collects every episode with the controller as the algorithm's "
                f"behavior_policy, which sb3_naf.NAF has and {type(self.model).__name__} has not: use mpc_fraction < 1"
            )
        training_env = self.model.get_env()
        assert training_env is not None
        envs = in_process_envs(training_env, "MPCEpisodeCallback(mpc_fraction=1), which runs MPC on the training envs,")
        self.controllers = [self.controller_factory(env) for env in envs]
        self._seed_controllers(self.controllers)
        self.controller = self.controllers[0]
        self._running_returns = np.zeros(len(envs))

    def _on_training_start(self) -> None:
        if self.mpc_only:
            for controller in self.controllers:
                controller.reset()
            self.model.behavior_policy = _ControllerPool(self.controllers)  # type: ignore[attr-defined]

    def _on_step(self) -> bool:
        if self.mpc_only:
            self._count_mpc_step()
            return True
        # on_step runs after env.step, before SB3 stores the transition. An episode that ended at the previous step
        # has its terminal transition stored by now, and this step (the first of the next episode) is not stored
        # yet: this is the boundary. (Written at the end of the rollout instead, with train_freq > 1, the n-step
        # return of the next episode's first rows would run on into the MPC episode.)
        if self._boundary_pending:
            self._write_mpc_episodes()
        if np.any(self.locals["dones"]):
            self.n_agent_episodes += int(np.sum(self.locals["dones"]))
            self._boundary_pending = True
        return True

    def _count_mpc_step(self) -> None:
        """MPC-1: count the step SB3 just took with the controllers; a finished episode resets its controller."""
        assert self._running_returns is not None
        dones, rewards, infos = self.locals["dones"], self.locals["rewards"], self.locals["infos"]
        self.n_mpc_timesteps += len(dones)
        self._running_returns += rewards
        for i in np.flatnonzero(dones):
            # Monitor's return is the raw one (the rewards seen here are normalised under VecNormalize).
            episode = infos[i].get("episode")
            self.mpc_returns.append(float(episode["r"]) if episode is not None else float(self._running_returns[i]))
            self._running_returns[i] = 0.0
            self.n_mpc_episodes += 1
            self.controllers[i].reset()
            if self.verbose >= 1:
                print(f"MPC episode {self.n_mpc_episodes}: return {self.mpc_returns[-1]:.3f}")

    def _write_mpc_episodes(self) -> None:
        """x < 1, at an episode boundary: MPC episodes until MPC / all episodes >= x, then their gradient steps."""
        self._boundary_pending = False
        n_steps, n_episodes = self.n_mpc_timesteps, self.n_mpc_episodes
        while self.n_mpc_episodes < self.mpc_fraction * (self.n_mpc_episodes + self.n_agent_episodes - self._agent_offset):
            self.run_episode()
        if self.train_on_mpc_steps:
            self._train_on_mpc_steps(self.n_mpc_timesteps - n_steps, self.n_mpc_episodes - n_episodes)

    def _on_rollout_end(self) -> None:
        if self._boundary_pending:  # the episode ended at the rollout's last step, which is stored by now
            self._write_mpc_episodes()
        prefix = self.log_prefix
        self.logger.record(f"{prefix}/episodes", self.n_mpc_episodes)
        self.logger.record(f"{prefix}/timesteps", self.n_mpc_timesteps)
        self.logger.record(f"{prefix}/total_timesteps", self.total_timesteps)
        if self.mpc_returns:
            self.logger.record(f"{prefix}/ep_rew_mean", float(np.mean(self.mpc_returns)))

    def _train_on_mpc_steps(self, n_steps: int, n_episodes: int) -> None:
        """
        The gradient steps the algorithm does for ``n_steps`` steps (``n_episodes`` episodes) of its own, by its
        ``train_freq`` and ``gradient_steps`` (fractions carried over), once past ``learning_starts`` as in SB3.
        """
        model = self.model
        assert isinstance(model, OffPolicyAlgorithm)
        if n_steps == 0 or model.num_timesteps <= model.learning_starts:
            return
        if model.gradient_steps < 0:  # SB3: as many gradient steps as env steps collected
            self._gradient_step_debt += n_steps
        else:
            train_freq = model.train_freq
            assert isinstance(train_freq, TrainFreq)  # SB3 converts int / tuple in _setup_model
            units = n_steps if train_freq.unit == TrainFrequencyUnit.STEP else n_episodes
            self._gradient_step_debt += units * model.gradient_steps / train_freq.frequency
        gradient_steps = int(self._gradient_step_debt)
        self._gradient_step_debt -= gradient_steps
        if gradient_steps <= 0:
            return
        buffer = model.replay_buffer
        if isinstance(buffer, ImaginationReplayBuffer):
            # Algorithm 2 updates I real and I * l imagined times per step of every episode, MPC or not: the schedule
            # sets this call's updates and target rate as for SB3's own train() calls
            schedule, has_imagined = buffer.schedule, buffer.imagined_size() > 0
            with schedule.lent(model, has_imagined):
                model.train(gradient_steps=schedule.updates(gradient_steps, has_imagined), batch_size=model.batch_size)
        else:
            model.train(gradient_steps=gradient_steps, batch_size=model.batch_size)
        self.n_mpc_gradient_steps += gradient_steps

    def run_episode(self) -> float:
        """Run one MPC episode on the private env and write it into the replay buffer. :return: its return"""
        assert self.env is not None and isinstance(self.model, OffPolicyAlgorithm)
        env, buffer, policy = self.env, self.model.replay_buffer, self.model.policy
        assert buffer is not None
        if self._first_reset:
            obs, _ = env.reset(seed=derive_seed(self.base_seed, _SEED_PRIVATE_ENV, self._n_runs))
            self._first_reset = False
        else:
            obs, _ = env.reset()
        self.controller.reset()
        for listener in self._step_listeners:
            listener(env, obs, None, True, False)
        total, done = 0.0, False
        while not done:
            # Behaviour, not evaluation: a controller with exploration noise (MPCController's noise_scale) uses it.
            # The action is in the private env's units, which are the training env's (checked by rebuild_env).
            action, _ = self.controller.predict(obs, episode_start=np.array([False]), deterministic=False)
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
            self._controller_transition(obs, action, float(reward), next_obs, bool(terminated))
            for listener in self._step_listeners:
                listener(env, next_obs, action, False, done)
            obs = next_obs
            total += float(reward)
            self.n_mpc_timesteps += 1
        self.n_mpc_episodes += 1
        self.mpc_returns.append(total)
        self._episode_finished(total)
        if self.verbose >= 1:
            print(f"{self.log_prefix} episode {self.n_mpc_episodes}: return {total:.3f}")
        return total

    def _controller_transition(self, obs: Any, action: np.ndarray, reward: float, next_obs: Any, terminated: bool) -> None:
        """Hook after each x < 1 controller step (raw observations, the action in the env's units); none by default."""

    def _episode_finished(self, episode_return: float) -> None:
        """Hook after each x < 1 episode of the controller was written; none by default."""

    def _on_training_end(self) -> None:
        if self.mpc_only:
            self.model.behavior_policy = None  # type: ignore[attr-defined]
        if self.env is not None:
            self.env.close()

    # ----------------------------------------------------------------------------------------------------------------
    # save / load
    def _state_dict(self) -> dict[str, Any]:
        """:return: the accumulated state as named numpy-storable values (subclasses add theirs)"""
        return {
            "format": CALLBACK_SAVE_FORMAT,
            "callback": type(self).__name__,
            "mpc_only": self.mpc_only,
            "n_agent_episodes": self.n_agent_episodes,
            "n_mpc_episodes": self.n_mpc_episodes,
            "n_mpc_timesteps": self.n_mpc_timesteps,
            "n_mpc_gradient_steps": self.n_mpc_gradient_steps,
            "mpc_returns": np.asarray(self.mpc_returns, dtype=np.float64),
            "gradient_step_debt": self._gradient_step_debt,
            # the run count keys the private env's first reset and the controllers' noise streams of the next run
            "n_runs": self._n_runs,
            "agent_offset": self._agent_offset,
            # MPC episodes owed at a boundary when a run stopped early (a callback returned False)
            "boundary_pending": self._boundary_pending,
        }

    def _load_state_dict(self, data: SavedCallbackState) -> None:
        """Restore :meth:`_state_dict`'s values (subclasses restore theirs after calling this)."""
        saved_only = bool(data.get("mpc_only", self.mpc_only))
        if saved_only != self.mpc_only:
            raise ValueError(
                f"{data.path} was saved by a callback with mpc_fraction {'=' if saved_only else '<'} 1, this one has "
                f"mpc_fraction={self.mpc_fraction}: MPC-1 counts its steps in num_timesteps and x < 1 does not, so the "
                "counters cannot be carried over; build the callback with the fraction it was saved with"
            )
        self.n_agent_episodes = int(data["n_agent_episodes"])
        self.n_mpc_episodes, self.n_mpc_timesteps = int(data["n_mpc_episodes"]), int(data["n_mpc_timesteps"])
        self.n_mpc_gradient_steps = int(data.get("n_mpc_gradient_steps", 0))
        self.mpc_returns = deque((float(r) for r in data.get("mpc_returns", [])), maxlen=self.mpc_returns.maxlen)
        self._gradient_step_debt = float(data.get("gradient_step_debt", 0.0))
        self._n_runs = int(data.get("n_runs", 0))
        self._agent_offset = int(data["agent_offset"])
        self._boundary_pending = bool(data.get("boundary_pending", False))

    def save(self, path: str) -> None:
        """
        Save what the callback accumulated to ``<path>.npz`` (the algorithm is saved with its own ``save`` and
        ``save_replay_buffer``: callbacks are not part of it in SB3). Save after ``learn()`` returns; see the class
        docstring for what resuming restores and what it cannot.

        :param path: file stem
        """
        folder = os.path.dirname(path)
        if folder:
            os.makedirs(folder, exist_ok=True)
        arrays: dict[str, Any] = {key: np.asarray(value) for key, value in self._state_dict().items()}
        np.savez(path + ".npz", **arrays)

    def load(self, path: str) -> "MPCEpisodeCallback":
        """
        Restore what :meth:`save` wrote into this callback, before ``learn(..., reset_num_timesteps=False)`` of the
        loaded algorithm. Build the callback with the arguments it was saved with (its ``mpc_fraction``, controller
        factory, seed): those are not in the file.

        :param path: the stem given to :meth:`save`
        :return: self
        """
        with np.load(path + ".npz", allow_pickle=False) as file:
            data = SavedCallbackState(path + ".npz", {key: file[key] for key in file.files})
        saved_format = int(data.get("format", 0))
        if saved_format > CALLBACK_SAVE_FORMAT:
            raise ValueError(
                f"{data.path} has format {saved_format}, newer than this sb3_naf reads ({CALLBACK_SAVE_FORMAT}): "
                "update sb3_naf"
            )
        saved_class = str(data.get("callback", "LearnedILQGCallback"))  # format 0: written by LearnedILQGCallback only
        if saved_class != type(self).__name__:
            raise ValueError(
                f"{data.path} was saved by {saved_class}, not {type(self).__name__}: load it into a {saved_class}"
            )
        self._load_state_dict(data)
        if data.missing:
            warnings.warn(
                f"{data.path} was written by an earlier sb3_naf and lacks {sorted(data.missing)}: they start from their "
                "defaults, so the resumed run is not exactly the uninterrupted one",
                UserWarning,
                stacklevel=2,
            )
        return self
