"""
Models from a hyperparameter file, as rl-zoo3 builds them, for scripts (the benchmarks use it):
:func:`build_experiment` and the :class:`ZooExperiment` it returns.
"""

import argparse
import contextlib
import dataclasses
import io
import os
import tempfile
from collections.abc import Iterator
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_naf.zoo.experiment import NAFExperimentManager
from sb3_naf.zoo.registry import ALGO_NAME, algorithm_class, default_config_path


@dataclasses.dataclass
class ZooExperiment:
    """
    A model built from an rl-zoo3 hyperparameter file by rl-zoo3's own parsing (:func:`build_experiment`).

    :param model: the algorithm, on rl-zoo3's training env (``n_envs``, ``env_wrapper``, ``normalize``,
        ``frame_stack``, ... applied)
    :param n_timesteps: the file's ``n_timesteps`` (or the one given)
    :param callbacks: the file's ``callback:`` entries, built; pass them to ``model.learn``
    :param hyperparams: the file's entry (with ``-params``-style overrides) as rl-zoo3 saves it in ``config.yml``
    :param manager: the :class:`NAFExperimentManager` that parsed it (its ``create_envs`` builds more envs like the
        model's)
    """

    model: BaseAlgorithm
    n_timesteps: int
    callbacks: list[BaseCallback]
    hyperparams: dict[str, Any]
    manager: NAFExperimentManager

    def make_eval_env(self, seed: int | None = None) -> VecEnv:
        """
        rl-zoo3's evaluation env for this experiment (its ``EvalCallback``'s: the same wrappers, ``VecNormalize`` with
        frozen statistics and raw rewards; sync the statistics with
        ``stable_baselines3.common.vec_env.sync_envs_normalization`` before evaluating).

        :param seed: seed of its first reset (None: rl-zoo3's, the experiment's seed)
        :return: the env (``n_eval_envs`` = 1)
        """
        with _quiet(self.manager.verbose):
            env = self.manager.create_envs(self.manager.n_eval_envs, eval_env=True, no_log=True)
        if seed is not None:
            env.seed(seed)
        return env


@contextlib.contextmanager
def _quiet(verbose: int) -> Iterator[None]:
    """rl-zoo3 prints its hyperparameters whatever its verbosity: silence stdout at ``verbose`` 0."""
    if verbose > 0:
        yield
        return
    with contextlib.redirect_stdout(io.StringIO()):
        yield


def build_experiment(
    algo: str,
    env_id: str,
    seed: int = 0,
    config: str | None = None,
    hyperparams: dict[str, Any] | None = None,
    overrides: dict[str, Any] | None = None,
    n_timesteps: int = 0,
    verbose: int = 0,
    device: str = "auto",
) -> ZooExperiment:
    """
    The model ``python -m sb3_naf.train --algo <algo> --env <env_id> --seed <seed> -conf <config> -params ...`` would
    train, built by :class:`NAFExperimentManager` (rl-zoo3's hyperparameter reading, schedules, ``normalize``,
    ``n_envs``, ``env_wrapper``, ``frame_stack``, ``callback``, action noise, with sb3_naf's keys and checks), without
    rl-zoo3's log folder, evaluation callback or saved files. rl-zoo3's own tables and classes are left as they are.

    :param algo: an algorithm name (``naf``, ``td3``, ...: :func:`algorithms`)
    :param env_id: the env, an entry of the file
    :param seed: the model's and the training envs' seed, as ``--seed``
    :param config: the hyperparameter file (``-conf``; None: the packaged ``naf.yml`` for NAF, rl-zoo3's own file
        for its algorithms)
    :param hyperparams: replace or add file entries before parsing, as ``-params`` (YAML values: strings for
        ``policy_kwargs``, ``lin_1e-3`` schedules, ...)
    :param overrides: constructor arguments as Python objects (a buffer class, a schedule function), passed after
        parsing; they replace the parsed values
    :param n_timesteps: replaces the file's ``n_timesteps`` when > 0 (``-n``)
    :param verbose: the model's verbosity; rl-zoo3's printing is silenced at 0
    :param device: the model's device
    :return: the model with its callbacks, budget and evaluation env factory
    """
    algo_class = algorithm_class(algo)
    if config is None and algo == ALGO_NAME:
        config = default_config_path()
    manager = NAFExperimentManager(
        argparse.Namespace(),
        algo,
        env_id,
        # never created: build_experiment writes no log folder (ExperimentManager only derives paths from it)
        log_folder=os.path.join(tempfile.gettempdir(), "sb3_naf_build_experiment"),
        n_timesteps=n_timesteps,
        eval_freq=-1,
        hyperparams=hyperparams,
        seed=seed,
        verbose=verbose,
        device=device,
        config=config,
    )
    with _quiet(verbose):
        unprocessed, saved = manager.read_hyperparameters()
        parsed, manager.env_wrapper, manager.callbacks, manager.vec_env_wrapper = manager._preprocess_hyperparams(unprocessed)
        env = manager.create_envs(manager.n_envs, no_log=True)
        parsed = manager._preprocess_action_noise(parsed, saved, env)
    parsed.update(overrides or {})
    model = algo_class(env=env, seed=seed, verbose=verbose, device=device, **parsed)
    return ZooExperiment(model, int(manager.n_timesteps), list(manager.callbacks), dict(saved), manager)
