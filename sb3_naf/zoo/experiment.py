"""
The experiment manager: :class:`NAFExperimentManager`, rl-zoo3's ``ExperimentManager`` with sb3_naf's algorithm
table, hyperparameter checks and keys, ``precision-ou`` noise and Optuna trials, leaving rl-zoo3's own class and
tables as they are.
"""

import copy
import os
from collections.abc import Mapping
from pprint import pprint
from typing import Any, ClassVar

import optuna
from rl_zoo3 import hyperparams_opt as zoo_hyperparams_opt
from rl_zoo3 import utils as zoo_utils
from rl_zoo3.callbacks import TrialEvalCallback
from rl_zoo3.exp_manager import ExperimentManager
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.vec_env import VecEnv

from sb3_naf.zoo.hyperparams import (
    IMAGINATION_KEY,
    PRECISION_OU,
    check_env_entry,
    check_hyperparameters,
    expand_hyperparameters,
    imagination_arguments,
    make_precision_noise,
)
from sb3_naf.zoo.registry import ALGORITHMS, algorithm_class, import_env_packages
from sb3_naf.zoo.sampler import (
    CONVERTERS,
    SAMPLERS,
    Converter,
    Sampler,
    apply_trial_knobs,
    sample_callback_knobs,
    trial_replay_buffer_kwargs,
    with_callback_knobs,
)


class NAFExperimentManager(ExperimentManager):
    """
    rl-zoo3's ``ExperimentManager`` with sb3_naf's additions, used by ``python -m sb3_naf.train`` and
    :func:`build_experiment` (for every algorithm: TD3, SAC, DDPG files may use sb3_naf's keys and callbacks too).
    rl-zoo3's own class, its tables and the runs of anyone using them are left as they are.

    - ``--algo naf`` and its Optuna sampler and converter come from :data:`ALGORITHMS`, :data:`SAMPLERS` and
      :data:`CONVERTERS` (class attributes, looked up before rl-zoo3's ``ALGOS``, ``HYPERPARAMS_SAMPLER`` and
      ``HYPERPARAMS_CONVERTER``, which are only read).
    - :meth:`read_hyperparameters`: sb3_naf's checks and keys (:func:`check_hyperparameters`,
      :func:`expand_hyperparameters`), the stored knobs of ``--trial-id`` back in the callbacks and the schedule;
      :meth:`_preprocess_action_noise`: ``noise_type: precision-ou``.
    - ``--optimize``: :meth:`trial_hyperparameters` samples a trial's hyperparameters, the model-based knobs of the
      file's callbacks and the schedule's l. rl-zoo3 runs ``study.optimize(n_jobs=n)`` in n threads on this one
      manager, so all of a trial's state lives in the trial and in local variables of its :meth:`objective` call,
      never on the manager or in module globals.

    rl-zoo3 has no plugin interface. Written against and tested with rl-zoo3 2.9.2; beyond its public methods this
    class relies on:

    - the private methods ``_preprocess_hyperparams`` and ``_save_config`` (called: rl-zoo3's parsing of a
      hyperparameter dict and its ``config.yml`` / ``args.yml``), ``_preprocess_action_noise`` (overridden and
      called: rl-zoo3 builds the action noise there, once the env exists) and ``_load_pretrained_agent``
      (overridden: ``-i`` loads with :attr:`algo_class`), and the attribute ``_hyperparams`` (set: rl-zoo3's
      ``hyperparameters_optimization`` stores it in the study's user attributes);
    - :meth:`setup_experiment` and :meth:`objective` follow rl-zoo3 2.9.2's step for step, because rl-zoo3's read
      the algorithm class and the sampler from its module-level ``ALGOS`` / ``HYPERPARAMS_SAMPLER``: here they come
      from :attr:`algo_class` and :meth:`hyperparams_sampler`.

    The arguments are rl-zoo3's (see ``rl_zoo3.train``).
    """

    #: algorithms beyond rl-zoo3's ``ALGOS`` (looked up first)
    extra_algorithms: ClassVar[Mapping[str, type[BaseAlgorithm]]] = ALGORITHMS
    #: their Optuna samplers, looked up before rl-zoo3's ``HYPERPARAMS_SAMPLER``
    extra_samplers: ClassVar[Mapping[str, Sampler]] = SAMPLERS
    #: their converters, looked up before rl-zoo3's ``HYPERPARAMS_CONVERTER``
    extra_converters: ClassVar[Mapping[str, Converter]] = CONVERTERS

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        import_env_packages()  # rl-zoo3's __init__ looks the env up in Gymnasium's registry
        super().__init__(*args, **kwargs)

    @classmethod
    def algorithms(cls) -> dict[str, type[BaseAlgorithm]]:
        """:return: rl-zoo3's algorithms and this class's extra ones, in a new dict (``--algo``'s choices)"""
        return {**zoo_utils.ALGOS, **cls.extra_algorithms}

    @property
    def algo_class(self) -> type[BaseAlgorithm]:
        """The class of ``--algo``."""
        return algorithm_class(self.algo, self.algorithms())

    def hyperparams_sampler(self) -> Sampler:
        """:return: the Optuna sampler of ``--algo``"""
        sampler = self.extra_samplers.get(self.algo) or zoo_hyperparams_opt.HYPERPARAMS_SAMPLER.get(self.algo)
        if sampler is None:
            known = sorted({*zoo_hyperparams_opt.HYPERPARAMS_SAMPLER, *self.extra_samplers})
            raise ValueError(f"--optimize: no hyperparameter sampler for --algo {self.algo!r}; there are samplers for {known}")
        return sampler

    def hyperparams_converter(self) -> Converter:
        """:return: the converter of ``--algo``'s stored trial parameters (``--trial-id``)"""
        converter = self.extra_converters.get(self.algo) or zoo_hyperparams_opt.HYPERPARAMS_CONVERTER.get(self.algo)
        if converter is None:
            known = sorted({*zoo_hyperparams_opt.HYPERPARAMS_CONVERTER, *self.extra_converters})
            raise ValueError(f"--trial-id: no parameter converter for --algo {self.algo!r}; there are converters for {known}")
        return converter

    # -----------------------------------------------------------------------------------------------------------------
    # hyperparameters
    def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """
        rl-zoo3's, with sb3_naf's checks before (the env's entry) and after (:func:`check_hyperparameters`), a stored
        trial's knobs put back into the callbacks and the schedule (``--trial-id``, :func:`apply_trial_knobs`), a
        schedule of ``-params`` replacing the file's values, and sb3_naf's keys expanded
        (:func:`expand_hyperparameters`).

        :return: the hyperparameters for ``_preprocess_hyperparams``, and those saved in ``config.yml`` (sb3_naf's
            keys as written)
        """
        env_id = self.env_name.gym_id
        check_env_entry(self.config, env_id, ("atari", "default") if self.is_atari(env_id) else ("default",))
        hyperparams, saved_hyperparams = super().read_hyperparameters()
        if self.storage and self.study_name and self.trial_id:  # rl-zoo3's condition for loading a trial
            trial_params = self.load_trial(self.storage, self.study_name, self.trial_id, convert=False)
            if apply_trial_knobs(hyperparams, trial_params):
                # config.yml: what is trained (the knobs inside the callbacks and the schedule, not beside them)
                saved_hyperparams.clear()
                saved_hyperparams.update((key, hyperparams[key]) for key in sorted(hyperparams))
        check_hyperparameters(
            hyperparams,
            self.algo,
            env_id,
            self.config,
            cli_keys=set(self.custom_hyperparams or {}),
            n_timesteps=self.n_timesteps,
        )
        schedule = hyperparams.get(IMAGINATION_KEY)
        if schedule is not None and IMAGINATION_KEY in (self.custom_hyperparams or {}):
            # The schedule of -params replaces the file's values: drop them, so that config.yml is what was trained
            replaced = sorted(key for key in imagination_arguments(schedule) if key in hyperparams)
            for key in replaced:
                del hyperparams[key]
                saved_hyperparams.pop(key, None)
            if replaced and self.verbose > 0:
                print(f"{IMAGINATION_KEY} of -params replaces {replaced} of {self.config}")
        return expand_hyperparameters(hyperparams), saved_hyperparams

    def load_trial(self, storage: str, study_name: str, trial_id: int | None = None, convert: bool = True) -> dict[str, Any]:
        """
        rl-zoo3's, converted by :meth:`hyperparams_converter`.

        :param storage: the Optuna storage (``--storage``: an RDB URL, or a journal file ``*.log``)
        :param study_name: the study
        :param trial_id: the trial's number (None: the best trial)
        :param convert: convert the raw parameters into hyperparameters
        :return: the trial's parameters
        """
        params = super().load_trial(storage, study_name, trial_id, convert=False)
        return self.hyperparams_converter()(params) if convert else params

    def _preprocess_action_noise(
        self, hyperparams: dict[str, Any], saved_hyperparams: dict[str, Any], env: VecEnv
    ) -> dict[str, Any]:
        """
        rl-zoo3's, and ``noise_type: precision-ou`` (:func:`make_precision_noise`).

        :param hyperparams: the processed hyperparameters (modified in place)
        :param saved_hyperparams: those saved in ``config.yml``
        :param env: the training env (for the action space)
        :return: ``hyperparams`` with ``action_noise``
        """
        noise_type = hyperparams.get("noise_type")
        if not (isinstance(noise_type, str) and noise_type.strip() == PRECISION_OU):
            return super()._preprocess_action_noise(hyperparams, saved_hyperparams, env)
        noise = make_precision_noise(hyperparams, env.action_space)
        self.n_actions = noise.action_dim
        hyperparams["action_noise"] = noise
        if self.verbose > 0:
            print(f"Applying {PRECISION_OU} noise: {noise}")
        return hyperparams

    # -----------------------------------------------------------------------------------------------------------------
    # rl-zoo3's steps, with this class's algorithm table
    def setup_experiment(self) -> tuple[BaseAlgorithm, dict[str, Any]] | None:
        """
        rl-zoo3's (2.9.2): read and process the hyperparameters, create the log folder, callbacks and env, and the
        model (from :attr:`algo_class`; loaded with ``-i``), or None for ``--optimize``.

        :return: the model and the hyperparameters saved in ``config.yml``, or None
        """
        unprocessed_hyperparams, saved_hyperparams = self.read_hyperparameters()
        hyperparams, self.env_wrapper, self.callbacks, self.vec_env_wrapper = self._preprocess_hyperparams(
            unprocessed_hyperparams
        )
        if self.env_kwargs:
            print(f"env_kwargs={self.env_kwargs}")
        if self.eval_env_kwargs:
            print(f"eval_env_kwargs={self.eval_env_kwargs}")

        self.create_log_folder()
        self.create_callbacks()
        # one env while optimising (each trial makes its own), as rl-zoo3 does
        n_envs = 1 if self.algo == "ars" or self.optimize_hyperparameters else self.n_envs
        env = self.create_envs(n_envs, no_log=False)
        self._hyperparams = self._preprocess_action_noise(hyperparams, saved_hyperparams, env)

        if self.continue_training:
            model = self._load_pretrained_agent(self._hyperparams, env)
        elif self.optimize_hyperparameters:
            env.close()
            return None
        else:
            model = self.algo_class(
                env=env,
                tensorboard_log=self.tensorboard_log,
                seed=self.seed,
                verbose=self.verbose,
                device=self.device,
                **self._hyperparams,
            )
        self._save_config(saved_hyperparams)
        return model, saved_hyperparams

    def _load_pretrained_agent(self, hyperparams: dict[str, Any], env: VecEnv) -> BaseAlgorithm:
        """
        rl-zoo3's (``-i``): load the trained agent with :attr:`algo_class`, and its replay buffer when saved beside it.

        :param hyperparams: the processed hyperparameters (``policy`` and ``policy_kwargs`` are removed: a loaded
            policy keeps its own)
        :param env: the training env
        :return: the model
        """
        print("Loading pretrained agent")
        del hyperparams["policy"]
        hyperparams.pop("policy_kwargs", None)
        model = self.algo_class.load(
            self.trained_agent,
            env=env,
            seed=self.seed,
            tensorboard_log=self.tensorboard_log,
            verbose=self.verbose,
            device=self.device,
            **hyperparams,
        )
        replay_buffer_path = os.path.join(os.path.dirname(self.trained_agent), "replay_buffer.pkl")
        if os.path.exists(replay_buffer_path):
            print("Loading replay buffer")
            if not hasattr(model, "load_replay_buffer"):
                raise ValueError(f"{type(model).__name__} has no replay buffer to load {replay_buffer_path} into")
            model.load_replay_buffer(replay_buffer_path, truncate_last_traj=self.truncate_last_trajectory)
        return model

    # -----------------------------------------------------------------------------------------------------------------
    # Optuna
    def trial_hyperparameters(self, trial: optuna.Trial) -> tuple[dict[str, Any], dict[str, Any], list[BaseCallback]]:
        """
        One trial's model arguments and callbacks, from the trial and the file's processed hyperparameters only
        (nothing is written to the manager: trials run in threads on it).

        :param trial: the Optuna trial
        :return: the constructor arguments (the file's with the sampled ones), the sampled ones alone (for messages),
            and the file's callbacks built with the trial's knobs (:data:`CALLBACK_KNOBS`)
        """
        kwargs = dict(self._hyperparams)
        n_envs = 1 if self.algo == "ars" else self.n_envs
        additional_args = {
            "using_her_replay_buffer": kwargs.get("replay_buffer_class") == HerReplayBuffer,
            "her_kwargs": kwargs.get("replay_buffer_kwargs", {}),
        }
        knobs = sample_callback_knobs(trial, self.specified_callbacks)
        sampled = self.hyperparams_sampler()(trial, self.n_actions, n_envs, additional_args)
        kwargs.update(sampled)
        buffer_kwargs = trial_replay_buffer_kwargs(self._hyperparams, knobs)
        if buffer_kwargs is not None:
            kwargs["replay_buffer_kwargs"] = buffer_kwargs
        if isinstance(kwargs.get("action_noise"), ActionNoise) and "action_noise" not in sampled:
            kwargs["action_noise"] = copy.deepcopy(kwargs["action_noise"])  # the file's noise has state (OU): one per model
        callbacks = zoo_utils.get_callback_list({"callback": with_callback_knobs(self.specified_callbacks, knobs)})
        return kwargs, sampled, callbacks

    def objective(self, trial: optuna.Trial) -> float:
        """
        rl-zoo3's (2.9.2) Optuna objective: train the trial's model (:meth:`trial_hyperparameters`) with rl-zoo3's
        ``TrialEvalCallback`` beside the file's callbacks; a model that fails with an ``AssertionError`` or a
        ``ValueError`` (NaNs from a bad draw) is pruned.

        :param trial: the Optuna trial
        :return: the last mean evaluation reward
        """
        kwargs, sampled, callbacks = self.trial_hyperparameters(trial)
        n_envs = 1 if self.algo == "ars" else self.n_envs
        env = self.create_envs(n_envs, no_log=True)
        # quiet trials keep stdout to their results; rl-zoo3's debug mode (verbose >= 2) shows them
        trial_verbosity = self.verbose if self.verbose >= 2 else 0
        model = self.algo_class(
            env=env, tensorboard_log=None, seed=None, verbose=trial_verbosity, device=self.device, **kwargs
        )  # trials are not seeded (rl-zoo3)
        eval_env = self.create_envs(n_envs=self.n_eval_envs, eval_env=True)
        eval_freq = max(int(self.n_timesteps / self.n_evaluations) // self.n_envs, 1)
        path = None
        if self.optimization_log_path is not None:
            path = os.path.join(self.optimization_log_path, f"trial_{trial.number!s}")
        eval_callback = TrialEvalCallback(
            eval_env,
            trial,
            best_model_save_path=path,
            log_path=path,
            n_eval_episodes=self.n_eval_episodes,
            eval_freq=eval_freq,
            deterministic=self.deterministic_eval,
        )
        callbacks.append(eval_callback)
        learn_kwargs: dict[str, Any] = {}
        if self.algo == "ars" and self.n_envs > 1:
            from sb3_contrib.common.vec_env import AsyncEval

            learn_kwargs["async_eval"] = AsyncEval(
                [lambda: self.create_envs(n_envs=1, no_log=True) for _ in range(self.n_envs)], model.policy
            )
        try:
            model.learn(self.n_timesteps, callback=callbacks, **learn_kwargs)
        except (AssertionError, ValueError) as error:
            print(error)
            print("============")
            print("Sampled hyperparams:")
            pprint(sampled)
            raise optuna.exceptions.TrialPruned() from error
        finally:
            if model.env is not None:
                model.env.close()
            eval_env.close()
        if eval_callback.is_pruned:
            raise optuna.exceptions.TrialPruned()
        return eval_callback.last_mean_reward
