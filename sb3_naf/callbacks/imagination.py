"""
Imagination rollouts (the paper's Algorithm 2): short closed-loop rollouts of the current policy, with its exploration
noise, from states of the most recent real episodes, simulated by a dynamics model and written into the imagined part
of an :class:`~sb3_naf.common.buffers.ImaginationReplayBuffer`. The algorithm trains on them through its own
``train()``, so NAF, TD3, SAC and DDPG all work.

Beside this module: ``imagination_checks`` (what the callback refuses), ``imagination_policy`` (the rollouts' policy
and noise), ``imagination_guards`` (disagreement cut-off, validation check), ``imagination_diagnostics`` (model error).
"""

import os
import pickle
import time
from collections import deque
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from sb3_naf.callbacks.imagination_checks import (
    check_algorithm,
    check_arguments,
    check_dynamics,
    check_env,
    check_guard_arguments,
    check_schedule,
    check_start_sources,
)
from sb3_naf.callbacks.imagination_diagnostics import record_model_errors, record_targets, true_simulator
from sb3_naf.callbacks.imagination_guards import cut_by_disagreement, rollouts_paused, validation_error
from sb3_naf.callbacks.imagination_policy import behaviour_policy, rollout_noise
from sb3_naf.callbacks.mpc_episodes import MPCEpisodeCallback
from sb3_naf.common.buffers import ImaginationReplayBuffer, bind_schedule
from sb3_naf.common.schedule import ImaginationSchedule
from sb3_naf.common.utils import derive_seed, in_process_envs
from sb3_naf.dynamics.base import (
    BufferFittedModel,
    DynamicsModel,
    ImaginationStarts,
    ImaginedRollouts,
    LearnedDynamicsModel,
)

#: an int, or a function of the algorithm's ``num_timesteps`` (a schedule)
Schedule = int | Callable[[int], int]

# Keys of the streams derived from the seed (sb3_naf.common.utils.derive_seed).
_SEED_STARTS, _SEED_NOISE, _SEED_DYNAMICS, _SEED_DIAGNOSTICS = 11, 12, 13, 14


class _Start(NamedTuple):
    """One recorded start point: an observation of a real episode and what the model needs to start from it."""

    observation: np.ndarray
    time_step: int
    record: np.ndarray | None
    previous_record: np.ndarray | None
    previous_action: np.ndarray | None
    is_reset: bool


def _value(schedule: Schedule, num_timesteps: int) -> int:
    return int(schedule(num_timesteps) if callable(schedule) else schedule)


class ImaginationRolloutCallback(BaseCallback):
    """
    Every ``rollout_freq`` env steps, ``n_rollouts`` start states are drawn uniformly from the last
    ``recent_episodes`` real episodes (the paper's B_old), rolled ``rollout_length`` steps forward by the dynamics
    model with the current policy plus its exploration noise (NAF and TD3/DDPG: ``predict`` + the algorithm's
    ``action_noise``, one noise process per rollout, NAF-P precisions included; SAC: its own sampling,
    ``predict(deterministic=False)``), and written into the imagined part of the replay buffer. A rollout stops at
    its first predicted termination; its cut-off after ``rollout_length`` steps is a truncation (it bootstraps),
    never a termination. Rollouts start once ``learning_starts`` real steps are collected (the policy then learns).

    Needs the algorithm built with ``replay_buffer_class=ImaginationReplayBuffer`` and its
    :class:`~sb3_naf.common.schedule.ImaginationSchedule` (``**paper_schedule(I, l)`` for Algorithm 2's I real and
    I * l imagined minibatches per ``train()`` call, ``**mbpo_schedule(r)`` for MBPO's mixed minibatches), flat
    ``Box`` observations, ``n_steps=1``. The schedule is the model's (saved with it); this callback attaches it for
    the length of ``learn()`` (imagined rows are sampled only then) and, just before each of SB3's ``train()`` calls,
    lets it set that call's ``gradient_steps`` and ``tau`` (:meth:`ImaginationSchedule.lend`; the algorithm's own
    values are back right after the call).

    Real samples are counted honestly: ``num_timesteps`` and the real buffer hold env steps only; imagined data is
    logged apart: ``imagination/transitions``, ``imagination/rollouts``, ``imagination/reward_mean`` (last batch),
    ``imagination/terminations``, ``imagination/size``, ``imagination/real_sampled``, ``imagination/imagined_sampled``
    (rows the algorithm's minibatches took from each part), ``imagination/gradient_steps`` (of the next ``train()``
    call), ``imagination/active``, ``imagination/rollout_time_s`` (wall seconds so far). A learned model's refits
    are logged under ``model/``: ``model/fits``, ``model/fit_time_s`` (wall seconds so far), ``model/validation_error``
    and the fit's own statistics (``EnsembleModel``: ``model/epochs``, ``model/train_nll``, ``model/n_train``, ...).

    Resume: :meth:`save` / :meth:`load` carry what the callback accumulates; with ``model.save``,
    ``save_replay_buffer`` and ``learn(..., reset_num_timesteps=False)`` a resumed run goes on as an uninterrupted one
    (the env's mid-episode state is not carried: SB3's ``load`` resets the env).

    :param dynamics: ``"true"`` for the true MuJoCo simulator (:class:`~sb3_naf.dynamics.MujocoModel` of the training
        env, whose simulator states are recorded as real transitions happen: in-process envs only), or a
        :class:`~sb3_naf.dynamics.DynamicsModel` (a ``MujocoModel``, or a model learned on observations such as
        :class:`~sb3_naf.dynamics.EnsembleModel`, which is then retrained on the real buffer, see
        ``model_train_freq``)
    :param rollout_length: l [paper: 10 on reacher and canada2d, 5 on gripper and cheetah]; int or schedule
    :param n_rollouts: m, rollouts per batch; int or schedule of ``num_timesteps``
    :param rollout_freq: k, vectorised env steps (SB3's unit of ``train_freq``) between batches; int or schedule. The
        defaults (l = m = k = 10) write l imagined transitions per vectorised step, what Algorithm 2's I * l imagined
        updates per ``train()`` call consume (``train_freq=1``), whatever ``n_envs``
    :param recent_episodes: N, the start states come from the last N real episodes (plus those in progress)
    :param controller_starts: an :class:`~sb3_naf.callbacks.MPCEpisodeCallback` (or ``LearnedILQGCallback``) with
        x < 1 whose controller episodes (run on its private env) are recorded as real episodes too, so rollouts also
        start from their states (the paper's low-variance iLQG data, where a time-varying linear model is valid).
        Pass the same object in the ``learn`` callback list. None: the algorithm's own episodes only
    :param agent_starts: whether the algorithm's own episodes give start states; ``False`` with
        ``controller_starts``: rollouts start only from the controller's episodes
    :param stop_after_episodes: imagination off after this many real episodes (the paper switched it off after 130
        episodes on gripper, where it made learning diverge): no more rollouts, every minibatch real again, and
        I updates per ``train()`` call at the algorithm's own ``tau`` (``ImaginationSchedule.switch_off``, saved with
        the model: a new imagination callback on it is refused); None: never
    :param model_train_freq: for a :class:`~sb3_naf.dynamics.BufferFittedModel` (the ensemble): refit it on the real
        buffer every this many env steps (summed over envs; first fit at ``learning_starts``); rollouts wait for the
        first fit. A :class:`~sb3_naf.dynamics.LearnedDynamicsModel` fitted elsewhere (TVLG) imagines once fitted
    :param model_train_kwargs: keyword arguments of ``fit_replay_buffer``
    :param max_disagreement: for a model with a :meth:`~sb3_naf.dynamics.LearnedDynamicsModel.disagreement` (the
        ensemble's spread, the TVLG model's input distance): a rollout is cut off before its first step whose
        disagreement exceeds this (the rollout ends there as a truncation; logged ``imagination/cut_by_disagreement``);
        None: rollouts run their length
    :param max_validation_error: a :class:`~sb3_naf.dynamics.BufferFittedModel` is checked after each refit on the
        last ``validation_size`` real transitions: the RMS error of its mean one-step prediction, in units of the real
        observations' std (``model/validation_error``; no simulator needed). While it exceeds this bound, no
        rollouts are made until the next refit (``imagination/paused_batches``; measured:
        benchmarks/results/model_error_ensemble_Reacher-v5.md). None: no check
    :param validation_size: real transitions of that check
    :param model_error_freq: diagnostics of a learned model on a MuJoCo env (in-process envs): every this many rollout
        batches, the batch's starts and actions are also stepped on the true simulator, and the error per rollout step
        k is logged (``imagination/model_error_k<k>``: RMS of (imagined - true) next observation over rollouts and
        dimensions, in units of the real observations' std; ``imagination/reward_error_k<k>``: mean absolute reward
        error; ``imagination/disagreement_k<k>`` for an ensemble; ``imagination/target_error_k<k>``: mean absolute
        difference of the algorithm's Bellman targets on the imagined and the simulator's step;
        ``imagination/target_signal_k<k>``: mean absolute difference of the simulator's targets under the imagined
        and under the episode's recorded actions from the same start, the size of what the imagined row adds to a
        replay of the recorded one), kept in :attr:`model_errors`. None: off; off by itself where there is no
        simulator [sb3_naf: 10, about a tenth of a true-model rollout's cost per batch]
    :param target_freq: every this many env steps, the Bellman targets on a real and an imagined minibatch are logged
        (``imagination/target_q_real``, ``target_q_imagined``, and their largest absolute values ``..._absmax``),
        kept in :attr:`target_stats`; 0: off [sb3_naf: 1000, two forward passes]
    :param seed: seed of the start sampling, the rollouts' noise and an unseeded learned model (default: the
        algorithm's seed; None: OS entropy). Same seed, same run: the buffers are reproduced bit for bit
    :param verbose: 1 prints one line per batch
    """

    def __init__(
        self,
        dynamics: str | DynamicsModel = "true",
        rollout_length: Schedule = 10,
        n_rollouts: Schedule = 10,
        rollout_freq: Schedule = 10,
        recent_episodes: int = 5,
        controller_starts: MPCEpisodeCallback | None = None,
        agent_starts: bool = True,
        stop_after_episodes: int | None = None,
        model_train_freq: int = 1000,
        model_train_kwargs: dict[str, Any] | None = None,
        max_disagreement: float | None = None,
        max_validation_error: float | None = None,
        validation_size: int = 1000,
        model_error_freq: int | None = 10,
        target_freq: int = 1000,
        seed: int | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        schedules = {"rollout_length": rollout_length, "n_rollouts": n_rollouts, "rollout_freq": rollout_freq}
        check_arguments(dynamics, schedules, recent_episodes, model_train_freq, model_error_freq, target_freq)
        check_guard_arguments(max_disagreement, max_validation_error, validation_size)
        self.dynamics_arg = dynamics
        self.dynamics: DynamicsModel | None = dynamics if isinstance(dynamics, DynamicsModel) else None
        self.rollout_length = rollout_length
        self.n_rollouts = n_rollouts
        self.rollout_freq = rollout_freq
        self.recent_episodes = int(recent_episodes)
        check_start_sources(controller_starts, agent_starts)
        self.controller_starts = controller_starts
        self.agent_starts = bool(agent_starts)
        #: the controller episode being recorded (its id, step index and last simulator record), between its steps
        self._controller_episode: int | None = None
        self._controller_time = 0
        self._controller_record: np.ndarray | None = None
        self.stop_after_episodes = stop_after_episodes
        self.model_train_freq = int(model_train_freq)
        self.model_train_kwargs = dict(model_train_kwargs or {})
        self.seed = seed
        self.model_error_freq = model_error_freq
        self.max_disagreement = max_disagreement
        self.max_validation_error = max_validation_error
        self.validation_size = int(validation_size)
        #: the last validation error (NaN before the first check) and the batches skipped while it was too large
        self.validation_error = float("nan")
        self.n_paused_batches = 0
        #: imagined steps dropped by the disagreement cut-off
        self.n_cut_by_disagreement = 0
        self.target_freq = int(target_freq)
        #: one entry per diagnosed batch: ``{"num_timesteps", "observation", "reward", "n_compared", "disagreement"}``
        #: (arrays over rollout steps k = 1..l)
        self.model_errors: list[dict[str, Any]] = []
        #: one entry per target check: ``{"num_timesteps", "real_mean", "imagined_mean", "real_absmax", "imagined_absmax"}``
        self.target_stats: list[dict[str, float]] = []
        #: the true simulator that records the real states for the model-error diagnostics (learned models only)
        self._truth: DynamicsModel | None = None
        self._steps_since_target = 0
        self._diagnostics_rng = np.random.default_rng(0)
        #: counters (also logged)
        self.n_transitions = 0
        self.n_rollouts_done = 0
        self.n_terminations = 0
        self.n_real_episodes = 0
        self.n_model_fits = 0
        #: wall seconds spent refitting the learned model and making rollouts (their diagnostics excluded)
        self.fit_seconds = 0.0
        self.rollout_seconds = 0.0
        #: rollout batches made (the model-error diagnostics run on every model_error_freq-th)
        self.n_batches = 0
        self.last_reward_mean = float("nan")
        self._envs: list[Any] = []
        self._episodes: deque[tuple[int, list[_Start]]] = deque()
        self._episode_ids: list[int] = []
        self._next_episode_id = 0
        self._time_steps = np.zeros(0, dtype=int)
        self._last_records: list[np.ndarray | None] = []
        self._steps_since_rollout = 0
        self._steps_since_fit = 0
        self._seeded = False
        self.rng = np.random.default_rng()
        #: the model's update schedule (bound at set-up)
        self.schedule: ImaginationSchedule | None = None

    # ----------------------------------------------------------------------------------------------------------------
    # Set-up
    @property
    def algo(self) -> OffPolicyAlgorithm:
        """The algorithm (an off-policy one, checked at set-up)."""
        assert isinstance(self.model, OffPolicyAlgorithm)
        return self.model

    @property
    def base_seed(self) -> int | None:
        """The seed of the callback's streams: ``seed``, else the algorithm's (None: OS entropy)."""
        return self.seed if self.seed is not None else getattr(self.model, "seed", None)

    def _init_callback(self) -> None:
        check_algorithm(self.model)
        model = self.algo
        self.schedule = bind_schedule(model)
        check_schedule(self.schedule, model)
        if self.active:
            self.schedule.attach()  # refuses a switched-off schedule: this callback's rows would never be trained on
            self.schedule.detach()  # attached for the length of learn() (_on_training_start .. _on_training_end)
        env = model.get_env()
        assert env is not None
        check_env(env)
        if self.dynamics_arg == "true":
            from sb3_naf.dynamics.mujoco_model import MujocoModel

            envs = in_process_envs(env, "ImaginationRolloutCallback(dynamics='true'), which records simulator states,")
            self.dynamics = MujocoModel(envs[0], require_reward=False)  # imagine() steps the env's own code
        assert self.dynamics is not None
        check_dynamics(self.dynamics, env, self.max_validation_error, self.max_disagreement)
        self.dynamics.prepare_imagination()  # unreproducible wrappers: fail at set-up
        if self.dynamics.records_simulator_state:
            self._envs = in_process_envs(env, "ImaginationRolloutCallback, which records simulator states,")
        else:  # the true simulator of the model-error diagnostics, where there is one
            self._truth, truth_envs = true_simulator(env, self.model_error_freq)
            if truth_envs is not None:
                self._envs = truth_envs
        if self.controller_starts is not None:
            if self.controller_starts.mpc_only:
                raise ValueError(
                    "controller_starts needs an MPC callback with mpc_fraction < 1: MPC-1's episodes run on the training "
                    "envs, whose steps are recorded as the algorithm's (agent_starts=True)"
                )
            self.controller_starts.add_step_listener(self._record_controller_step)
        if not self._seeded:  # once: a second learn() goes on with the streams (and a restored callback with its own)
            self._seeded = True
            self.rng = np.random.default_rng(derive_seed(self.base_seed, _SEED_STARTS))
            self._diagnostics_rng = np.random.default_rng(derive_seed(self.base_seed, _SEED_DIAGNOSTICS))
            if isinstance(self.dynamics, LearnedDynamicsModel) and not self.dynamics.user_seeded:
                self.dynamics.seed(derive_seed(self.base_seed, _SEED_DYNAMICS))

    @property
    def _recorder(self) -> DynamicsModel | None:
        """The model that records each real step's simulator state: the true model, or the diagnostics' simulator."""
        if self.dynamics is not None and self.dynamics.records_simulator_state:
            return self.dynamics
        return self._truth

    def _start_recording(self) -> None:
        """The episodes in progress at the start of learn(): a fresh run records from the first observation."""
        env = self.model.get_env()
        assert env is not None
        n_envs = env.num_envs
        self._episode_ids = [self._new_episode() for _ in range(n_envs)]
        self._time_steps = np.zeros(n_envs, dtype=int)
        self._last_records = [None] * n_envs
        fresh = self.model.num_timesteps == 0  # SB3 reset the envs in _setup_learn
        model = self.model
        last = model._last_original_obs if model._vec_normalize_env is not None else model._last_obs
        obs = np.asarray(last)
        for i in range(n_envs):
            if self._recorder is not None:
                self._last_records[i] = self._recorder.record_state(self._envs[i])
            if fresh:
                self._add_start(i, _Start(obs[i].copy(), 0, self._last_records[i], None, None, True))
            else:  # continuing mid-episode (reset_num_timesteps=False): the step before is unknown, so this observation
                self._time_steps[i] = self._elapsed_steps(env, i)  # is no start; the following ones are

    @staticmethod
    def _elapsed_steps(env: Any, index: int) -> int:
        """The step index of env ``index``'s current episode (its TimeLimit's count; 0 without a TimeLimit)."""
        try:
            return int(env.env_method("get_wrapper_attr", "_elapsed_steps", indices=[index])[0])
        except (AttributeError, TypeError, ValueError):
            return 0

    def _new_episode(self) -> int:
        self._episodes.append((self._next_episode_id, []))
        self._next_episode_id += 1
        return self._next_episode_id - 1

    # ----------------------------------------------------------------------------------------------------------------
    # Recording the real episodes (B_old)
    def _add_start(self, env_idx: int, start: _Start) -> None:
        if self.agent_starts:
            self._add_to_episode(self._episode_ids[env_idx], start)

    def _add_to_episode(self, episode_id: int, start: _Start) -> None:
        for eid, starts in reversed(self._episodes):
            if eid == episode_id:
                starts.append(start)
                return

    def _record(self) -> None:
        dones = np.asarray(self.locals["dones"])
        actions = np.asarray(self.locals["actions"])
        vec_normalize = self.model._vec_normalize_env
        new_obs = np.asarray(vec_normalize.get_original_obs() if vec_normalize is not None else self.locals["new_obs"])
        for i, done in enumerate(dones):
            record = previous = None
            if self._recorder is not None:
                record, previous = self._recorder.record_state(self._envs[i]), self._last_records[i]
                self._last_records[i] = record
            if done:  # new_obs is the first observation of the next episode (DummyVecEnv resets at once)
                self.n_real_episodes += 1
                self._episode_ids[i] = self._new_episode()
                self._time_steps[i] = 0
                self._add_start(i, _Start(np.array(new_obs[i]), 0, record, None, None, True))
            else:
                self._time_steps[i] += 1
                if previous is not None or record is None:
                    start = _Start(np.array(new_obs[i]), int(self._time_steps[i]), record, previous, actions[i], False)
                    self._add_start(i, start)
        self._trim_episodes()

    def _trim_episodes(self) -> None:
        """Keep the last N finished episodes that gave starts, and those in progress."""
        in_progress = set(self._episode_ids)
        if self._controller_episode is not None:
            in_progress.add(self._controller_episode)
        finished = [eid for eid, starts in self._episodes if eid not in in_progress and starts]
        kept = set(finished[len(finished) - self.recent_episodes :]) | in_progress
        if len(kept) < len(self._episodes):
            self._episodes = deque((eid, starts) for eid, starts in self._episodes if eid in kept)

    def _record_controller_step(self, env: Any, obs: Any, action: np.ndarray | None, first: bool, done: bool) -> None:
        """One step of a controller episode of ``controller_starts`` (its private env), recorded as a real episode's."""
        record = self._recorder.record_state(env) if self._recorder is not None else None
        observation = np.array(obs).reshape(-1)
        if first:
            self._controller_episode, self._controller_time = self._new_episode(), 0
            self._add_to_episode(self._controller_episode, _Start(observation, 0, record, None, None, True))
        elif self._controller_episode is not None:
            self._controller_time += 1
            if not done:  # the last observation of an episode is no start (nothing follows it)
                previous = self._controller_record
                start = _Start(observation, self._controller_time, record, previous, np.array(action), False)
                self._add_to_episode(self._controller_episode, start)
        self._controller_record = record
        if done:  # (n_real_episodes, and stop_after_episodes, count the algorithm's episodes)
            self._controller_episode = None
            self._trim_episodes()

    # ----------------------------------------------------------------------------------------------------------------
    # Rollouts
    @property
    def active(self) -> bool:
        """Whether rollouts are still made (``stop_after_episodes``)."""
        return self.stop_after_episodes is None or self.n_real_episodes < self.stop_after_episodes

    def _on_training_start(self) -> None:
        if self.active:
            assert self.schedule is not None
            self.schedule.attach()
        self._start_recording()

    def _on_step(self) -> bool:
        self._record()
        # rollout_freq counts vectorised steps (SB3's unit of train_freq and gradient_steps): the imagined rows written
        # per imagined row trained on do not change with n_envs; model_train_freq counts real transitions
        self._steps_since_rollout += 1
        self._steps_since_fit += len(self.locals["dones"])
        self._steps_since_target += len(self.locals["dones"])
        model = self.algo
        if not self.active:
            # Off means off: every minibatch real, I updates per train() call (the schedule's switch-off is saved with
            # the model)
            assert self.schedule is not None
            self.schedule.switch_off()
            self.schedule.detach()
            return True
        if model.num_timesteps < model.learning_starts:
            return True
        if isinstance(self.dynamics, BufferFittedModel) and (
            not self.dynamics.is_fitted or self._steps_since_fit >= self.model_train_freq
        ):
            self.fit_dynamics()
        # a model fitted elsewhere (TVLGModel, refitted by LearnedILQGCallback) imagines once it has a fit
        ready = not isinstance(self.dynamics, LearnedDynamicsModel) or self.dynamics.is_fitted
        if ready and self._steps_since_rollout >= _value(self.rollout_freq, model.num_timesteps):
            self._steps_since_rollout = 0
            if rollouts_paused(self.validation_error, self.max_validation_error):
                self.n_paused_batches += 1  # the last refit predicts the recent real data too badly: wait for the next
                self.logger.record("imagination/paused_batches", self.n_paused_batches)
            else:
                self.rollout_batch()
        if self.target_freq and self._steps_since_target >= self.target_freq:
            self._steps_since_target = 0
            self._log_targets()
        return True

    def fit_dynamics(self) -> dict[str, Any]:
        """Refit a learned model on the real buffer (``fit_replay_buffer``); logs the fit's statistics as ``model/*``."""
        assert isinstance(self.dynamics, BufferFittedModel)
        start = time.perf_counter()
        stats = self.dynamics.fit_replay_buffer(self.algo.replay_buffer, **self.model_train_kwargs)
        self.fit_seconds += time.perf_counter() - start
        self._steps_since_fit = 0
        self.n_model_fits += 1
        self.logger.record("model/fits", self.n_model_fits)
        self.logger.record("model/fit_time_s", self.fit_seconds)
        if self.max_validation_error is not None:
            self.validation_error = self.validate()
            self.logger.record("model/validation_error", self.validation_error)
        for key, value in (stats or {}).items():
            if np.isscalar(value):
                self.logger.record(f"model/{key}", value)
        return stats

    def validate(self) -> float:
        """
        :return: the RMS error of the model's mean one-step prediction on the last ``validation_size`` real transitions,
            per observation dimension in units of the real observations' std
        """
        assert isinstance(self.dynamics, BufferFittedModel)
        buffer = self.algo.replay_buffer
        assert buffer is not None
        return validation_error(self.dynamics, buffer, self.model.policy, self.validation_size)

    def sample_starts(self, n: int, reference_length: int = 0) -> ImaginationStarts | None:
        """
        ``n`` start points drawn uniformly from the recorded recent episodes (None if none is recorded yet).

        :param reference_length: L > 0: each start also carries its episode's recorded continuation, L more
            observations and the L actions between (``reference_observations`` (n, L + 1, ...), ``reference_actions``
            (n, L, du), NaN past what is recorded), for a model with ``uses_reference_trajectory``
        """
        where = [(e, i) for e, (_, starts) in enumerate(self._episodes) for i in range(len(starts))]
        if not where:
            return None
        chosen = [where[i] for i in self.rng.integers(0, len(where), size=n)]
        episodes = [starts for _, starts in self._episodes]
        picked = [episodes[e][i] for e, i in chosen]
        with_records = picked[0].record is not None
        reference_obs = reference_actions = None
        if reference_length > 0:
            reference_obs = np.full((n, reference_length + 1, *picked[0].observation.shape), np.nan)
            action_dim = int(np.prod(self.model.action_space.shape))  # type: ignore[arg-type]
            reference_actions = np.full((n, reference_length, action_dim), np.nan)
            for row, (e, i) in enumerate(chosen):
                episode = episodes[e]
                reference_obs[row, 0] = episode[i].observation
                for j in range(1, reference_length + 1):
                    # the continuation: the episode's next recorded steps, as long as they follow one another
                    if i + j >= len(episode) or episode[i + j].time_step != episode[i].time_step + j:
                        break
                    reference_obs[row, j] = episode[i + j].observation
                    reference_actions[row, j - 1] = np.asarray(episode[i + j].previous_action).reshape(-1)

        def stack(values: list[Any], like: np.ndarray | None) -> np.ndarray | None:
            if like is None:
                return None
            return np.stack([np.zeros_like(like) if v is None else v for v in values])

        first_previous = next((s.previous_record for s in picked if s.previous_record is not None), None)
        first_action = next((s.previous_action for s in picked if s.previous_action is not None), None)
        return ImaginationStarts(
            observations=np.stack([s.observation for s in picked]),
            time_steps=np.array([s.time_step for s in picked]),
            records=np.stack([s.record for s in picked]) if with_records else None,  # type: ignore[misc]
            previous_records=stack([s.previous_record for s in picked], first_previous) if with_records else None,
            previous_actions=stack([s.previous_action for s in picked], first_action),
            is_reset=np.array([s.is_reset for s in picked]),
            reference_observations=reference_obs,
            reference_actions=reference_actions,
        )

    def _policy(self, m: int) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """The behaviour policy of ``m`` rollouts: raw obs -> env actions (the current policy + its noise)."""
        noise = rollout_noise(getattr(self.model, "action_noise", None), m, self.base_seed, _SEED_NOISE, self.n_rollouts_done)
        return behaviour_policy(self.algo, noise)

    def rollout_batch(self) -> ImaginedRollouts | None:
        """One batch of rollouts, written into the imagined store. :return: the rollouts (None: no start yet)"""
        model = self.model
        m, length = _value(self.n_rollouts, model.num_timesteps), _value(self.rollout_length, model.num_timesteps)
        assert self.dynamics is not None
        due = self._truth is not None and self.n_batches % self.model_error_freq == 0  # type: ignore[operator]
        # the recorded continuations: for a model that imagines along them, and for the diagnostics' target signal
        with_reference = self.dynamics.uses_reference_trajectory or due
        starts = self.sample_starts(m, length if with_reference else 0)
        if starts is None:
            return None
        start = time.perf_counter()
        rollouts = self.dynamics.imagine(starts, self._policy(m), length)
        if self.max_disagreement is not None:
            assert isinstance(self.dynamics, LearnedDynamicsModel)
            rollouts, n_cut = cut_by_disagreement(rollouts, self.dynamics, self.max_disagreement, starts.time_steps)
            self.n_cut_by_disagreement += n_cut
            self.logger.record("imagination/cut_by_disagreement", self.n_cut_by_disagreement)
        self.rollout_seconds += time.perf_counter() - start
        self.n_batches += 1
        if due:
            self._log_model_errors(starts, rollouts)
        self._write(rollouts)
        return rollouts

    def _log_model_errors(self, starts: ImaginationStarts, rollouts: ImaginedRollouts) -> None:
        """The learned rollouts against the true simulator from the same starts under the same actions."""
        buffer, truth = self.algo.replay_buffer, self._truth
        assert buffer is not None and truth is not None
        entry = record_model_errors(
            self.logger, rollouts, truth, starts, buffer, self.dynamics, self.model.num_timesteps, self.algo
        )
        self.model_errors.append(entry)

    def _log_targets(self) -> None:
        """Bellman targets on a real and an imagined minibatch (the schedule's counters are not touched)."""
        entry = record_targets(self.logger, self.algo, self._diagnostics_rng)
        if entry is not None:
            self.target_stats.append(entry)

    def _write(self, rollouts: ImaginedRollouts) -> None:
        buffer = self.algo.replay_buffer
        assert isinstance(buffer, ImaginationReplayBuffer)
        valid = rollouts.valid
        # A rollout that did not terminate is cut off after its last valid step: a truncation (it bootstraps).
        last = valid & ~np.concatenate([valid[:, 1:], np.zeros((len(valid), 1), dtype=bool)], axis=1)
        truncated = last & ~rollouts.terminated
        action_shape = self.model.action_space.shape
        actions = rollouts.actions[valid].reshape(-1, *action_shape)  # type: ignore[misc]
        scaled = np.clip(self.model.policy.scale_action(actions), -1.0, 1.0)
        buffer.add_imagined(
            rollouts.observations[valid],
            rollouts.next_observations[valid],
            scaled,
            rollouts.rewards[valid],
            rollouts.terminated[valid],
            truncated[valid],
        )
        n = int(valid.sum())
        self.n_transitions += n
        self.n_rollouts_done += len(valid)
        self.n_terminations += int(rollouts.terminated[valid].sum())
        self.last_reward_mean = float(rollouts.rewards[valid].mean()) if n else float("nan")
        if self.verbose >= 1:
            print(f"imagination: {len(valid)} rollouts, {n} transitions, mean reward {self.last_reward_mean:.3f}")

    def _on_rollout_end(self) -> None:
        buffer = self.algo.replay_buffer
        assert isinstance(buffer, ImaginationReplayBuffer) and self.schedule is not None
        # SB3 calls train() right after this: its gradient_steps and tau are the schedule's for that call
        self.schedule.lend(self.model, buffer.imagined_size() > 0)
        record = self.logger.record
        record("imagination/transitions", self.n_transitions)
        record("imagination/rollouts", self.n_rollouts_done)
        record("imagination/terminations", self.n_terminations)
        record("imagination/size", buffer.imagined_size())
        record("imagination/real_sampled", self.schedule.n_real_sampled)
        record("imagination/imagined_sampled", self.schedule.n_imagined_sampled)
        record("imagination/active", int(self.active))
        record("imagination/gradient_steps", self.algo.gradient_steps)
        record("imagination/rollout_time_s", self.rollout_seconds)
        if self.n_transitions:
            record("imagination/reward_mean", self.last_reward_mean)

    def _on_rollout_start(self) -> None:
        if self.schedule is not None:
            self.schedule.restore()  # after SB3's train(): the algorithm's own gradient_steps and tau

    def _on_training_end(self) -> None:
        if self.schedule is not None:
            self.schedule.restore()
            self.schedule.detach()  # no imagined row is trained on without an imagination callback

    # ----------------------------------------------------------------------------------------------------------------
    # save / load
    _STATE = (
        "n_transitions",
        "n_rollouts_done",
        "n_terminations",
        "n_real_episodes",
        "n_model_fits",
        "fit_seconds",
        "rollout_seconds",
        "last_reward_mean",
        "_episodes",
        "_next_episode_id",
        "_steps_since_rollout",
        "_steps_since_fit",
        "_seeded",
        "n_batches",
        "n_cut_by_disagreement",
        "validation_error",
        "n_paused_batches",
        "_steps_since_target",
        "model_errors",
        "target_stats",
    )

    def save(self, path: str) -> None:
        """
        What the callback accumulates, so that a loaded callback goes on as this one would: its counters, the recorded
        recent episodes (B_old, with the simulator states of their steps), the random streams of its start sampling;
        a learned model of the callback's own (an :class:`~sb3_naf.dynamics.EnsembleModel`) beside it. Writes
        ``<path>.pkl`` (and ``<path>_model.pt`` for an ensemble). The model and its buffer are saved with their own
        ``save`` / ``save_replay_buffer``; the schedule is the model's. Not carried: the episodes in progress (SB3's
        ``load`` resets the env, so the first steps after a resume start a new episode, as in SB3).

        :param path: file stem
        """
        folder = os.path.dirname(path)
        if folder:
            os.makedirs(folder, exist_ok=True)
        state = {key: getattr(self, key) for key in self._STATE}
        state["rng"] = self.rng.bit_generator.state
        state["diagnostics_rng"] = self._diagnostics_rng.bit_generator.state
        # a learned model's generator (its samples along rollouts) goes on where it was; its fit is saved by its owner
        # (an ensemble the callback refits: beside this file; TVLG: LearnedILQGCallback.save)
        state["model_rng"] = self.dynamics.random_state() if isinstance(self.dynamics, LearnedDynamicsModel) else None
        if isinstance(self.dynamics, BufferFittedModel) and callable(getattr(self.dynamics, "save", None)):
            self.dynamics.save(path + "_model.pt")  # type: ignore[attr-defined]
        with open(path + ".pkl", "wb") as file:
            pickle.dump(state, file)

    def load(self, path: str) -> "ImaginationRolloutCallback":
        """
        Restore what :meth:`save` wrote (before ``learn``); an ensemble saved beside it is loaded into the model
        object the callback was given (weights, fit state and random stream).

        :param path: the stem given to :meth:`save`
        :return: self
        """
        with open(path + ".pkl", "rb") as file:
            state = pickle.load(file)
        for key in self._STATE:
            setattr(self, key, state.get(key, getattr(self, key)))  # a counter the file lacks keeps its default
        self.rng = np.random.default_rng()
        self.rng.bit_generator.state = state["rng"]
        self._diagnostics_rng = np.random.default_rng()
        self._diagnostics_rng.bit_generator.state = state["diagnostics_rng"]
        if os.path.exists(path + "_model.pt"):
            if not isinstance(self.dynamics, BufferFittedModel):
                raise ValueError(f"{path}_model.pt holds a learned model, but this callback was given {self.dynamics!r}")
            functions = {"termination_fn": self.dynamics.termination_fn, "reward_fn": self.dynamics.reward_fn}  # type: ignore[attr-defined]
            loaded = type(self.dynamics).load(path + "_model.pt", **functions)  # type: ignore[attr-defined]
            own = {"termination_fn", "reward_fn", "reward_source", "custom_termination", "device"}
            self.dynamics.__dict__.update({k: v for k, v in vars(loaded).items() if k not in own})
        if isinstance(self.dynamics, LearnedDynamicsModel):
            self.dynamics.set_random_state(state["model_rng"])
        return self
