"""
Algorithm 2 without the true simulator (the paper's Sec. 5.3): time-varying linear-Gaussian (TVLG) dynamics fitted to
the most recent real episodes, a KL-constrained iLQG step on them (Levine & Abbeel 2014), and a fraction x of the
episodes run with the resulting linear-Gaussian controller (the paper's "iLQG-x"). Imagination rollouts from the
same TVLG model come from :class:`~sb3_naf.callbacks.ImaginationRolloutCallback` given the callback's model::

    tvlg = TVLGModel.from_env(env)
    callbacks = [LearnedILQGCallback(tvlg, ilqg_fraction=0.5), ImaginationRolloutCallback(tvlg, rollout_length=10)]
"""

import os
import time
import warnings
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from sb3_naf.callbacks.imagination import ImaginationRolloutCallback
from sb3_naf.callbacks.mpc_episodes import MPCEpisodeCallback, SavedCallbackState
from sb3_naf.common.env_util import EnvFactory
from sb3_naf.common.trajectories import TrajectoryStore
from sb3_naf.control.controller_fit import fit_linear_gaussian_controller
from sb3_naf.control.ilqg import LinearGaussianController
from sb3_naf.control.kl_ilqg import KLConstrainedILQG, KLStepResult
from sb3_naf.dynamics.tvlg import TVLGModel


class TimeIndexedController:
    """
    A :class:`~sb3_naf.control.LinearGaussianController` as an SB3-style behaviour policy for whole episodes: it
    counts the steps since its last ``reset()`` and acts with that time step's gains (the last one past the horizon).

    :param controller: the linear-Gaussian controller (env action units), replaceable between episodes
    :param action_low: (m,) bounds the actions are clipped to
    :param action_high: (m,)
    :param seed: seed of the action noise (None: the callback seeds it from its own seed)
    """

    def __init__(
        self,
        controller: LinearGaussianController | None,
        action_low: np.ndarray,
        action_high: np.ndarray,
        seed: int | None = None,
    ) -> None:
        self.controller = controller
        self.action_low = np.asarray(action_low, np.float64)
        self.action_high = np.asarray(action_high, np.float64)
        self.rng = np.random.default_rng(seed)
        #: whether the noise stream was chosen by the user
        self.user_seeded = seed is not None
        #: the step index of the episode in progress
        self.t = 0

    def seed(self, seed: int | None) -> None:
        """Re-seed the action noise."""
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        """A new episode starts at t = 0."""
        self.t = 0

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """
        :param observation: (dx,) the raw observation
        :param deterministic: the mean action (else one sample of Eq. (2)'s Gaussian)
        :return: the action (m,) in env units, clipped to the bounds
        """
        if self.controller is None:
            raise RuntimeError("TimeIndexedController has no controller yet")
        t = min(self.t, self.controller.horizon - 1)
        x = np.asarray(observation, np.float64).reshape(-1)
        action = self.controller.mean(t, x) if deterministic else self.controller.sample(t, x, self.rng)
        self.t += 1
        return np.clip(action, self.action_low, self.action_high), None


class LearnedILQGCallback(MPCEpisodeCallback):
    """
    Algorithm 2 with learned local models: a :class:`~sb3_naf.common.trajectories.TrajectoryStore` of the last
    ``store_episodes`` real episodes (the algorithm's and the iLQG episodes, time-indexed), a
    :class:`~sb3_naf.dynamics.TVLGModel` refitted on it every ``refit_every`` real episodes (paper: n = 5), one
    KL-constrained iLQG step (:class:`~sb3_naf.control.KLConstrainedILQG`) per refit, and a fraction
    ``ilqg_fraction`` of all episodes run with the resulting linear-Gaussian controller and its Gaussian noise
    (iLQG-x). The iLQG episodes are run, stored and trained on exactly as :class:`MPCEpisodeCallback`'s x < 1
    episodes (a private copy of the training env, written at the algorithm's episode boundary, SB3's storage: scaled
    actions, raw observations, timeouts as truncations); their steps are real samples, counted in
    ``ilqg/timesteps`` and ``ilqg/total_timesteps`` (not in ``num_timesteps``).

    - Before the first refit there is no controller and no iLQG episode; the fraction counts the algorithm's
      episodes from then on. The first KL step's previous controller p_bar is a linear-Gaussian fit to the recorded
      behaviour (the algorithm's mu + noise): the trust region keeps the first iLQG controller near the data the
      models were fitted on. Later steps start from the last iLQG controller.
    - The KL bound epsilon adapts after each step from the predicted against the actual improvement of the episodes
      the controller ran (``KLConstrainedILQG.adjust_epsilon``): the measured returns of the current controller
      against those of the last measured one, and the model's predicted improvement summed over the successful steps
      between them (one step when, as usual, every controller runs before the next refit). A failed step leaves the
      controller as it was and adds nothing; when no step since the last measurement succeeded, the controller did not
      change and the adjustment is skipped, counted in ``ilqg/adjust_skipped`` with the reason in
      :attr:`adjust_skipped_reason`.
      :attr:`epsilon_history` holds the bound each KL step used.
    - Local models need episodes that look alike: the paper used them on tasks with a fixed or low-variance initial
      state. A ``UserWarning`` is raised once when the initial observations vary widely: some observation dimension
      varies about as much between episode starts as over whole episodes (max over dimensions of std(x_0) / std(x)
      above ``start_spread_warning``).
    - ``ilqg_fraction=0``: no iLQG episodes, only the refits (for imagination from the TVLG model). MPC-1's form
      (x = 1) is refused: the models are fitted from the algorithm's own episodes first.
    - Needs a time limit (``max_episode_steps``: the TVLG horizon T), ``n_envs=1``, Box spaces. Episodes that end
      earlier (terminations) are stored with their length; an episode in progress when ``learn()`` is called again
      is not stored (its time index is unknown).

    Logged under ``ilqg/``: episodes, timesteps, total_timesteps, ep_rew_mean, fits, steps, failures, kl, eta,
    epsilon, expected_reward, adjust_skipped; ``tvlg/``: reward_rmse, store_episodes; ``model/fit_time_s`` (wall seconds
    of the TVLG refits so far, :attr:`fit_seconds`).

    **Resume.** :meth:`save` / :meth:`load` extend :class:`MPCEpisodeCallback`'s (see there for what cannot be
    carried: the env's mid-episode state, a controller factory's own state) with the trajectory store, the current
    controller, the KL state (epsilon, eta, step and failure counts, and what the next epsilon adjustment needs: the
    predicted gain since the last measured controller, its measured return, the returns of the current one), the
    epsilon history and the TVLG fit. Not carried: the last :class:`~sb3_naf.control.KLStepResult` (:attr:`last_step`
    is None after a load; the adjustment needs only the saved gain) and the TVLG model's imagination generator (it
    restarts from the model's seed).

    :param dynamics: the TVLG model to refit (None: ``TVLGModel.from_env`` of the training env); pass the same
        object to :class:`~sb3_naf.callbacks.ImaginationRolloutCallback` for imagination rollouts from it
    :param ilqg_fraction: x in [0, 1): the fraction of all episodes run with the iLQG controller
    :param refit_every: n, real episodes between refits (and KL-iLQG steps)
    :param store_episodes: N, episodes kept in the trajectory store and fitted on
    :param epsilon: the initial KL bound (summed over the T steps of an episode)
    :param kl_kwargs: more :class:`~sb3_naf.control.KLConstrainedILQG` arguments
    :param seed: the callback's seed (private env, controller noise), default the algorithm's
    :param train_on_mpc_steps: gradient steps for the iLQG episodes' steps, as for the algorithm's own
    :param env_factory: see :class:`MPCEpisodeCallback`
    :param start_spread_warning: threshold of the widely-varying-starts warning (None: never warn) [sb3_naf: 0.8,
        between the ratios of fixed-start tasks and of random-start ones under random actions (scale 0.3, 10
        episodes): 0.14 to 0.57 on Reacher3FixedTarget-v0, Peg-v0 and CartpoleSwingup-v0; 1.0 to 1.33 on Reacher-v5
        (its random target), Pendulum-v1 and Canada2d-v0]
    :param verbose: 1 prints one line per iLQG episode and per update
    """

    log_prefix = "ilqg"

    def __init__(
        self,
        dynamics: TVLGModel | None = None,
        ilqg_fraction: float = 0.5,
        refit_every: int = 5,
        store_episodes: int = 10,
        epsilon: float = 1.0,
        kl_kwargs: dict[str, Any] | None = None,
        seed: int | None = None,
        train_on_mpc_steps: bool = True,
        env_factory: EnvFactory | None = None,
        start_spread_warning: float | None = 0.8,
        verbose: int = 0,
    ) -> None:
        if not 0.0 <= ilqg_fraction < 1.0:
            raise ValueError(
                f"ilqg_fraction must be in [0, 1), got {ilqg_fraction}: the models are fitted from the algorithm's own "
                "episodes first, so every episode cannot be an iLQG episode"
            )
        if refit_every < 1 or store_episodes < 1:
            raise ValueError(f"refit_every and store_episodes must be >= 1, got {refit_every}, {store_episodes}")
        super().__init__(
            ilqg_fraction,
            controller_factory=self._make_controller,
            seed=seed,
            train_on_mpc_steps=train_on_mpc_steps,
            env_factory=env_factory,
            verbose=verbose,
        )
        self.dynamics = dynamics
        self.refit_every = int(refit_every)
        self.store_episodes = int(store_episodes)
        self.kl = KLConstrainedILQG(epsilon=epsilon, **(kl_kwargs or {}))
        self.start_spread_warning = start_spread_warning
        self.store: TrajectoryStore | None = None
        #: the current iLQG controller (None before the first KL step)
        self.lg_controller: LinearGaussianController | None = None
        #: the last KL step's result (diagnostics; None after a load)
        self.last_step: KLStepResult | None = None
        #: the bound epsilon each KL step used, in order
        self.epsilon_history: list[float] = []
        #: epsilon adjustments skipped, and why the last one was (None: none skipped yet)
        self.n_adjust_skipped = 0
        self.adjust_skipped_reason: str | None = None
        self.n_fits = 0
        #: wall seconds of the TVLG refits so far (logged ``model/fit_time_s``; the KL-iLQG steps not included)
        self.fit_seconds = 0.0
        self.horizon = 0
        self._episodes_since_fit = 0
        self._episode: dict[str, list[Any]] | None = None
        self._ilqg_episode: dict[str, list[Any]] = {"obs": [], "actions": [], "rewards": []}
        #: returns of the iLQG episodes run with the current controller since the last KL step
        self._current_returns: list[float] = []
        #: the measured return of the last measured controller (the baseline of the next adjustment; None: none)
        self._previous_actual: float | None = None
        #: the model's predicted improvement from that controller to the current one, summed over the successful KL
        #: steps between them; None when none succeeded (the controller is still the measured one)
        self._predicted_gain: float | None = None
        self._warned = False

    # ----------------------------------------------------------------------------------------------------------------
    # set-up
    def _make_controller(self, env: Any) -> TimeIndexedController:
        low, high = env.action_space.low.reshape(-1), env.action_space.high.reshape(-1)
        return TimeIndexedController(self.lg_controller, low, high)

    def _init_callback(self) -> None:
        if not isinstance(self.model, OffPolicyAlgorithm):
            raise TypeError(f"LearnedILQGCallback needs an off-policy algorithm, got {type(self.model).__name__}")
        super()._init_callback()  # the private env, its controller, the buffer checks (n_envs=1)
        assert self.env is not None
        spec = getattr(self.env, "spec", None)
        horizon = getattr(spec, "max_episode_steps", None)
        if horizon is None:
            raise ValueError("LearnedILQGCallback needs episodes with a time limit (max_episode_steps): the TVLG horizon T")
        self.horizon = int(horizon)
        if self.dynamics is None:
            self.dynamics = TVLGModel.from_env(self.env)
        obs_space, action_space = self.env.observation_space, self.env.action_space
        if not isinstance(obs_space, spaces.Box) or not isinstance(action_space, spaces.Box):
            raise ValueError(f"LearnedILQGCallback needs Box observation and action spaces, got {obs_space}, {action_space}")
        obs_dim, act_dim = int(np.prod(obs_space.shape)), int(np.prod(action_space.shape))
        if (self.dynamics.observation_dim, self.dynamics.action_dim) != (obs_dim, act_dim):
            raise ValueError(
                f"The TVLG model has observation_dim={self.dynamics.observation_dim}, action_dim={self.dynamics.action_dim}; "
                f"the env has {obs_dim} and {act_dim}"
            )
        if self.store is None or self.store.horizon != self.horizon:
            self.store = TrajectoryStore(self.store_episodes, self.horizon, obs_dim, act_dim)
        self.kl.action_low = action_space.low.reshape(-1).astype(np.float64)
        self.kl.action_high = action_space.high.reshape(-1).astype(np.float64)
        self.controller.controller = self.lg_controller

    def _on_training_start(self) -> None:
        super()._on_training_start()
        # a fresh run, or one continued at an episode start, records from its first observation; one continued
        # mid-episode (reset_num_timesteps=False) from the next episode on (the steps before are not known here)
        env = self.model.get_env()
        fresh = self.model.num_timesteps == 0 or ImaginationRolloutCallback._elapsed_steps(env, 0) == 0
        self._episode = self._new_record(self._original_last_obs()) if fresh else None

    def _original_last_obs(self) -> np.ndarray:
        model = self.model
        last = model._last_original_obs if model._vec_normalize_env is not None else model._last_obs
        return np.asarray(last)[0].reshape(-1).copy()

    @staticmethod
    def _new_record(obs: np.ndarray) -> dict[str, list[Any]]:
        return {"obs": [np.asarray(obs, np.float64).reshape(-1)], "actions": [], "rewards": []}

    # ----------------------------------------------------------------------------------------------------------------
    # recording the real episodes
    def _on_step(self) -> bool:
        self._record_agent_step()
        return super()._on_step()

    def _record_agent_step(self) -> None:
        """Add the algorithm's step (raw observation, env-unit action, raw reward) to the episode in progress."""
        dones = np.asarray(self.locals["dones"])
        infos = self.locals["infos"]
        vec_normalize = self.model._vec_normalize_env
        new_obs = vec_normalize.get_original_obs() if vec_normalize is not None else self.locals["new_obs"]
        reward = vec_normalize.get_original_reward() if vec_normalize is not None else self.locals["rewards"]
        if self._episode is not None:
            self._episode["actions"].append(np.asarray(self.locals["actions"], np.float64)[0].reshape(-1))
            self._episode["rewards"].append(float(np.asarray(reward)[0]))
        if dones[0]:
            if self._episode is not None:
                terminal = infos[0].get("terminal_observation")
                if terminal is not None and vec_normalize is not None:
                    terminal = vec_normalize.unnormalize_obs(terminal)
                terminal = np.asarray(terminal if terminal is not None else np.asarray(new_obs)[0], np.float64)
                self._episode["obs"].append(terminal.reshape(-1))
                truncated = bool(infos[0].get("TimeLimit.truncated", False))
                self._finish(self._episode, terminated=not truncated, ilqg=False, episode_return=None)
            self._episode = self._new_record(np.asarray(new_obs)[0])
        elif self._episode is not None:
            self._episode["obs"].append(np.asarray(new_obs, np.float64)[0].reshape(-1))

    def _controller_transition(self, obs: Any, action: np.ndarray, reward: float, next_obs: Any, terminated: bool) -> None:
        record = self._ilqg_episode
        if not record["obs"]:
            record["obs"].append(np.asarray(obs, np.float64).reshape(-1))
        record["actions"].append(np.asarray(action, np.float64).reshape(-1))
        record["rewards"].append(reward)
        record["obs"].append(np.asarray(next_obs, np.float64).reshape(-1))
        record["terminated"] = [terminated]

    def _episode_finished(self, episode_return: float) -> None:
        record = self._ilqg_episode
        self._ilqg_episode = {"obs": [], "actions": [], "rewards": []}
        self._finish(record, terminated=bool(record.get("terminated", [False])[0]), ilqg=True, episode_return=episode_return)

    def _finish(self, record: dict[str, list[Any]], terminated: bool, ilqg: bool, episode_return: float | None) -> None:
        assert self.store is not None
        if not record["actions"]:
            return
        self.store.add_episode(np.stack(record["obs"]), np.stack(record["actions"]), np.asarray(record["rewards"]), terminated)
        if ilqg and episode_return is not None:
            self._current_returns.append(episode_return)
        self._episodes_since_fit += 1
        if self._episodes_since_fit >= self.refit_every:
            self.update()

    # ----------------------------------------------------------------------------------------------------------------
    # refit + KL-iLQG step
    def update(self) -> KLStepResult | None:
        """Refit the TVLG model on the store; with ``ilqg_fraction > 0`` also take one KL-constrained iLQG step."""
        assert self.store is not None and self.dynamics is not None
        self._episodes_since_fit = 0
        obs, actions, rewards, lengths = self.store.arrays()
        start = time.perf_counter()
        self.dynamics.fit(obs, actions, rewards, lengths)
        self.fit_seconds += time.perf_counter() - start
        self.n_fits += 1
        self.logger.record("ilqg/fits", self.n_fits)
        self.logger.record("model/fit_time_s", self.fit_seconds)
        self.logger.record("tvlg/store_episodes", len(self.store))
        if self.dynamics.reward_fit_rmse is not None:
            self.logger.record("tvlg/reward_rmse", float(self.dynamics.reward_fit_rmse))
        self._check_start_spread(obs, lengths)
        if self.mpc_fraction == 0.0:
            return None
        low, high = self.kl.action_low, self.kl.action_high
        if self.lg_controller is None:
            # p_bar of the first step: the behaviour that produced the data (the algorithm's mu + noise)
            previous = fit_linear_gaussian_controller(obs, actions, lengths, action_low=low, action_high=high)
            self._previous_actual = float(np.mean(np.nansum(rewards, axis=1)))
        else:
            previous = self.lg_controller
            self._adjust_epsilon()
        model = self.dynamics
        horizon = model.horizon
        steps = np.arange(horizon)

        def expansion(x: np.ndarray, u: np.ndarray) -> Any:
            return model.reward_expansion(model.states_from_observations(x, steps), u)

        self.epsilon_history.append(float(self.kl.epsilon))
        result = self.kl.step(model.F, model.f, model.covariance, expansion, previous, model.x0_mean, model.x0_covariance)
        self.last_step = result
        if not result.failed:
            # (a failed step kept the controller and adds no gain; its expected returns are NaN on non-finite models)
            gain = float(result.expected_reward - result.previous_expected_reward)
            self._predicted_gain = gain if self._predicted_gain is None else self._predicted_gain + gain
            controller = result.controller
            controller.action_low, controller.action_high, controller.clip = low, high, True
            self.lg_controller = controller
            self.controller.controller = controller
        record = self.logger.record
        record("ilqg/steps", self.kl.n_steps)
        record("ilqg/failures", self.kl.n_failures)
        record("ilqg/kl", float(result.kl))
        record("ilqg/eta", float(result.eta))
        record("ilqg/epsilon", float(self.kl.epsilon))
        record("ilqg/expected_reward", float(result.expected_reward))
        if self.verbose >= 1:
            print(
                f"iLQG step {self.kl.n_steps}: KL {result.kl:.3f} (epsilon {result.epsilon:.3f}), eta {result.eta:.3g}, "
                f"expected return {result.expected_reward:.3f} (previous {result.previous_expected_reward:.3f})"
                + (f", failed: {result.message}" if result.failed else "")
            )
        return result

    def _adjust_epsilon(self) -> None:
        """
        Before a KL step from the current controller, once it ran: adapt epsilon from the predicted against the
        measured improvement since the last measured controller, or skip (logged) when there is none to judge; its
        returns are then the baseline of the next adjustment. Without returns of the current controller, wait (the
        gain of the coming step adds to the prediction).
        """
        if not self._current_returns:
            return
        actual = float(np.mean(self._current_returns))
        if self._predicted_gain is None:
            self._skip_adjustment("no KL step succeeded since the controller was last measured: it did not change")
        elif self._previous_actual is None:
            self._skip_adjustment("the return of the controller the last KL steps started from was not measured")
        else:
            # predicted improvement = predicted_new - previous_predicted = the summed gain
            self.kl.adjust_epsilon(self._previous_actual, self._predicted_gain, actual, previous_predicted=0.0)
        self._previous_actual = actual
        self._predicted_gain = None
        self._current_returns = []

    def _skip_adjustment(self, reason: str) -> None:
        self.n_adjust_skipped += 1
        self.adjust_skipped_reason = reason
        self.logger.record("ilqg/adjust_skipped", self.n_adjust_skipped)
        if self.verbose >= 1:
            print(f"iLQG: epsilon adjustment skipped ({reason}), epsilon stays {self.kl.epsilon:.3g}")

    def _check_start_spread(self, obs: np.ndarray, lengths: np.ndarray) -> None:
        if self._warned or self.start_spread_warning is None or len(obs) < 2:
            return
        valid = np.arange(obs.shape[1])[None, :] <= lengths[:, None]
        spread = np.std(obs[:, 0], axis=0)
        overall = np.std(obs[valid], axis=0)
        ratio = float(np.max(spread / np.maximum(overall, 1e-8)))
        if ratio > self.start_spread_warning:
            self._warned = True
            warnings.warn(
                "LearnedILQGCallback: the initial observations vary widely (max over dimensions of std(x_0) / std(x) = "
                f"{ratio:.2f} > "
                f"{self.start_spread_warning}): time-varying linear models fit tasks with a fixed or low-variance "
                "initial state (the paper's Peg, Cartpole, Gripper, a fixed-target Reacher); expect poor iLQG episodes",
                UserWarning,
                stacklevel=2,
            )

    # ----------------------------------------------------------------------------------------------------------------
    def _write_mpc_episodes(self) -> None:
        """At an episode boundary: iLQG episodes until iLQG / all episodes >= x, counted from the first controller on."""
        if self.lg_controller is None:
            self._boundary_pending = False
            self._agent_offset = self.n_agent_episodes  # no controller yet: these episodes owe no iLQG episode
            return
        super()._write_mpc_episodes()

    # ----------------------------------------------------------------------------------------------------------------
    # save / load
    def _state_dict(self) -> dict[str, Any]:
        assert self.store is not None
        data = super()._state_dict()
        data.update({f"store_{k}": v for k, v in self.store.state_dict().items()})
        kl = self.kl
        data.update(
            epsilon=kl.epsilon,
            eta=kl.eta,
            kl_n_steps=kl.n_steps,
            kl_n_failures=kl.n_failures,
            epsilon_history=np.asarray(self.epsilon_history, dtype=np.float64),
            n_adjust_skipped=self.n_adjust_skipped,
            adjust_skipped_reason="" if self.adjust_skipped_reason is None else self.adjust_skipped_reason,
            n_fits=self.n_fits,
            fit_seconds=self.fit_seconds,
            episodes_since_fit=self._episodes_since_fit,
            current_returns=np.asarray(self._current_returns, dtype=np.float64),
            previous_actual=np.nan if self._previous_actual is None else self._previous_actual,
            predicted_gain=np.nan if self._predicted_gain is None else self._predicted_gain,
            warned=self._warned,
        )
        if self.lg_controller is not None:
            c = self.lg_controller
            data.update(ctrl_x_hat=c.x_hat, ctrl_u_hat=c.u_hat, ctrl_k=c.k, ctrl_K=c.K, ctrl_cov=c.cov, ctrl_clip=c.clip)
            if c.action_low is not None:
                data["ctrl_action_low"] = c.action_low
            if c.action_high is not None:
                data["ctrl_action_high"] = c.action_high
        return data

    def _load_state_dict(self, data: SavedCallbackState) -> None:
        super()._load_state_dict(data)
        self.store = TrajectoryStore.from_state_dict({k[6:]: v for k, v in data.items() if k.startswith("store_")})
        self.kl.epsilon, self.kl.eta = float(data["epsilon"]), float(data["eta"])
        self.kl.n_steps = int(data.get("kl_n_steps", 0))
        self.kl.n_failures = int(data.get("kl_n_failures", 0))
        self.epsilon_history = [float(e) for e in data.get("epsilon_history", [])]
        self.n_adjust_skipped = int(data.get("n_adjust_skipped", 0))
        self.adjust_skipped_reason = str(data.get("adjust_skipped_reason", "")) or None
        self.n_fits = int(data["n_fits"])
        self.fit_seconds = float(data.get("fit_seconds", 0.0))  # files written before it was saved: 0
        self._episodes_since_fit = int(data["episodes_since_fit"])
        self._current_returns = [float(x) for x in data["current_returns"]]
        previous = float(data["previous_actual"])
        self._previous_actual = None if np.isnan(previous) else previous
        # a file of the first format has no prediction: the next adjustment is then skipped
        gain = float(data.get("predicted_gain", np.nan))
        self._predicted_gain = None if np.isnan(gain) else gain
        self._warned = bool(data.get("warned", False))
        self.last_step = None
        if "ctrl_k" in data:
            self.lg_controller = LinearGaussianController(
                data["ctrl_x_hat"],
                data["ctrl_u_hat"],
                data["ctrl_k"],
                data["ctrl_K"],
                data["ctrl_cov"],
                data.optional("ctrl_action_low"),
                data.optional("ctrl_action_high"),
                clip=bool(data.get("ctrl_clip", False)),
            )
        else:
            self.lg_controller = None

    def save(self, path: str) -> None:
        """
        Save what the callback accumulated (:class:`MPCEpisodeCallback`'s counters, the trajectory store, the current
        controller, the KL state, the epsilon history) to ``<path>.npz`` and the TVLG fit to ``<path>_tvlg.npz`` (the
        algorithm is saved with its own ``save`` and ``save_replay_buffer``; callbacks are not part of it in SB3).

        :param path: file stem
        """
        super().save(path)
        if self.dynamics is not None and self.dynamics.is_fitted:
            self.dynamics.save(path + "_tvlg.npz")

    def load(self, path: str) -> "LearnedILQGCallback":
        """
        Restore what :meth:`save` wrote into this callback (before ``learn``); the TVLG model too if one was saved,
        into the callback's own model object when it has one (an ImaginationRolloutCallback given the same object
        keeps seeing it).

        :param path: the stem given to :meth:`save`
        :return: self
        """
        super().load(path)
        if os.path.exists(path + "_tvlg.npz"):
            if self.dynamics is None:
                self.dynamics = TVLGModel.load(path + "_tvlg.npz")
            else:
                own = {"reward_fn", "termination_fn", "custom_termination", "rng", "user_seeded"}
                kwargs: dict[str, Any] = {"reward_fn": self.dynamics.reward_fn}
                if self.dynamics.custom_termination:
                    kwargs["termination_fn"] = self.dynamics.termination_fn
                loaded = TVLGModel.load(path + "_tvlg.npz", **kwargs)
                self.dynamics.__dict__.update({k: v for k, v in vars(loaded).items() if k not in own})
        return self
