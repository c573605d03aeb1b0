"""
NAF in the rl-zoo3 workflow (``python -m sb3_naf.train``, ``sb3_naf.enjoy``, ``sb3_naf.record_video``).

:class:`NAFExperimentManager`, a subclass of rl-zoo3's ``ExperimentManager`` (``pip install sb3_naf[zoo]``), knows
the algorithm ``naf`` and the hyperparameter keys of sb3_naf from tables of its own (:data:`ALGORITHMS`,
:data:`SAMPLERS`, :data:`CONVERTERS`); ``python -m sb3_naf.train`` runs rl-zoo3's own ``train()`` with it
(:func:`rl_zoo3_function`), so every rl-zoo3 flag works unchanged. Importing this module or calling
:func:`build_experiment` changes nothing in rl-zoo3: its ``ExperimentManager``, ``ALGOS``, ``HYPERPARAMS_SAMPLER``
and ``HYPERPARAMS_CONVERTER`` stay as they are for every other algorithm and user (tested with rl-zoo3 2.9.2,
:data:`TESTED_RL_ZOO3`; the rl-zoo3 names beyond its public methods that this module relies on are listed in
:class:`NAFExperimentManager`, :func:`rl_zoo3_function` and :func:`rl_zoo3_algorithms_added`).

YAML keys that sb3_naf adds to rl-zoo3's (``zoo_configs/naf.yml`` is the packaged file, :func:`default_config_path`):

- ``noise_type: precision-ou``: NAF-P exploration, ``PrecisionOUNoise(n_actions, sigma=noise_std, ...)``, with the
  optional keys ``noise_theta`` (OU mean reversion, default 0.15), ``noise_dt`` (OU time step, default 0.01) and
  ``noise_precision_start`` (env steps of plain OU noise before NAF's precision is used, default 0). The other
  noise types (``normal``, ``ornstein-uhlenbeck``) are rl-zoo3's own.
- ``imagination_schedule: [I, l]`` (or ``{updates_per_step: I, rollout_length: l}``, optionally with
  ``imagined_buffer_size`` and ``tau``): Algorithm 2's update schedule, the arguments of
  :func:`sb3_naf.common.buffers.paper_schedule`: ``gradient_steps`` (= I, the real minibatches of each ``train()``
  call), ``replay_buffer_class`` and ``replay_buffer_kwargs`` (with the ``ImaginationSchedule`` of l imagined
  minibatches per real one, which adds the I * l imagined updates while an imagination callback runs), and ``tau``
  when given; for use with ``callback: - sb3_naf.callbacks.ImaginationRolloutCallback: {...}``.
  Setting any of those arguments beside it is an error, except that a schedule given with ``-params`` replaces the
  file's values (``-params "imagination_schedule:[1, 10]"`` on the packaged file); ``null`` means no schedule.
- ``replay_buffer_class`` may be a dotted class path (``sb3_naf.common.buffers.ImaginationReplayBuffer``).

The model-based callbacks need nothing new: rl-zoo3's ``callback:`` key takes them with their arguments, e.g.
``- sb3_naf.callbacks.MPCEpisodeCallback: {mpc_fraction: 0.5}``.

Before anything is built, the hyperparameters of every algorithm are checked (:func:`check_hyperparameters`): an env
missing from the file, a key that is neither rl-zoo3's, sb3_naf's nor a constructor argument of the algorithm, and a
callback, wrapper, policy or buffer class that cannot be imported are errors naming the key and the file.
"""

import argparse
import contextlib
import copy
import dataclasses
import difflib
import importlib
import importlib.util
import inspect
import io
import os
import re
import sys
import tempfile
import types
from collections.abc import Callable, Collection, Iterator, Mapping
from pprint import pprint
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import optuna
import rl_zoo3
import yaml
from gymnasium import spaces
from rl_zoo3 import hyperparams_opt as zoo_hyperparams_opt
from rl_zoo3 import utils as zoo_utils
from rl_zoo3.callbacks import TrialEvalCallback
from rl_zoo3.exp_manager import ExperimentManager
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.vec_env import VecEnv

from sb3_naf import NAF
from sb3_naf.common.buffers import ImaginationReplayBuffer, paper_schedule
from sb3_naf.common.noise import PrecisionOUNoise
from sb3_naf.common.schedule import ImaginationSchedule

#: name of the algorithm in rl-zoo3 (``--algo naf``)
ALGO_NAME = "naf"

#: the rl-zoo3 version this module was written against and tested with (its private names, see NAFExperimentManager)
TESTED_RL_ZOO3 = "2.9.2"

#: the algorithms sb3_naf adds to rl-zoo3's (read-only; rl-zoo3's own table ``rl_zoo3.utils.ALGOS`` stays as it is)
ALGORITHMS: Mapping[str, type[BaseAlgorithm]] = types.MappingProxyType({ALGO_NAME: NAF})

#: the ``noise_type`` of NAF-P exploration (:class:`~sb3_naf.common.noise.PrecisionOUNoise`)
PRECISION_OU = "precision-ou"

#: optional YAML keys of ``noise_type: precision-ou`` -> ``PrecisionOUNoise`` argument
PRECISION_NOISE_KEYS: dict[str, str] = {
    "noise_theta": "theta",
    "noise_dt": "dt",
    "noise_precision_start": "precision_start",
}

#: the YAML key of Algorithm 2's update schedule (:func:`sb3_naf.common.buffers.paper_schedule`)
IMAGINATION_KEY = "imagination_schedule"

#: hyperparameter keys sb3_naf adds to rl-zoo3's
SB3_NAF_KEYS: frozenset[str] = frozenset({IMAGINATION_KEY, *PRECISION_NOISE_KEYS})

#: keys that rl-zoo3 itself reads from a hyperparameter file (rl_zoo3.exp_manager), beside constructor arguments
RL_ZOO_KEYS: frozenset[str] = frozenset(
    {
        "n_timesteps",
        "policy",
        "n_envs",
        "normalize",
        "env_wrapper",
        "vec_env_wrapper",
        "frame_stack",
        "callback",
        "noise_type",
        "noise_std",
        "monitor_kwargs",
        "env_kwargs",
        "policy_kwargs",
        "replay_buffer_class",
        "replay_buffer_kwargs",
    }
)

#: constructor arguments that rl-zoo3 passes itself (a hyperparameter of the same name would be passed twice)
RESERVED_KEYS: dict[str, str] = {
    "env": "--env",
    "seed": "--seed",
    "verbose": "--verbose",
    "device": "--device",
    "tensorboard_log": "-tb / --tensorboard-log",
}

_DOTTED_PATH = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)+$")


def default_config_path() -> str:
    """
    :return: the path of the packaged hyperparameter file ``sb3_naf/zoo_configs/naf.yml``
    """
    return os.path.join(os.path.dirname(os.path.abspath(__file__)), "zoo_configs", f"{ALGO_NAME}.yml")


# ---------------------------------------------------------------------------------------------------------------------
# Checks


def _did_you_mean(name: str, candidates: Collection[str]) -> str:
    """
    :param name: a misspelt name
    :param candidates: the valid names
    :return: `` (did you mean 'x'?)`` for the closest candidate, or an empty string
    """
    close = difflib.get_close_matches(name, sorted(candidates), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def import_path(path: str) -> Any:
    """
    The object a dotted path ``package.module.Name`` names, as rl-zoo3 imports callbacks and wrappers.

    :param path: the dotted path
    :return: the object
    :raise ImportError: if the module cannot be imported or has no such attribute
    """
    module_name, _, attr = path.rpartition(".")
    if not module_name:
        raise ImportError(f"{path!r} is not a dotted path 'package.module.Name'")
    try:
        module = importlib.import_module(module_name)
    except Exception as error:
        raise ImportError(f"module {module_name!r} cannot be imported ({type(error).__name__}: {error})") from error
    try:
        return getattr(module, attr)
    except AttributeError:
        names = [name for name in dir(module) if not name.startswith("_")]
        raise ImportError(f"module {module_name!r} has no attribute {attr!r}{_did_you_mean(attr, names)}") from None


def _entries(value: Any) -> list[tuple[Any, Any]]:
    """
    The (name, kwargs) pairs of a ``callback`` / ``env_wrapper`` / ``vec_env_wrapper`` value, as rl-zoo3 reads it:
    a name, a ``{name: kwargs}`` dict, or a list of these.

    :param value: the hyperparameter's value
    :return: list of (name or object, kwargs or None)
    """
    if value is None:
        return []
    items = value if isinstance(value, list) else [value]
    pairs: list[tuple[Any, Any]] = []
    for item in items:
        if isinstance(item, dict) and len(item) == 1:
            ((name, kwargs),) = item.items()
            pairs.append((name, kwargs))
        else:
            pairs.append((item, None))
    return pairs


def _check_class_path(path: str, what: str, where: str) -> Any:
    """
    :param path: a dotted class path of the hyperparameters
    :param what: what it is, for the message (``"callback"``, ``"hyperparameter 'policy'"``, ...)
    :param where: ``"<file>, env '<id>'"``, for the message
    :return: the imported object
    :raise ImportError: naming the path and where it was given
    """
    hint = ""
    if "." not in path:
        from sb3_naf import callbacks

        if path in callbacks.__all__:
            hint = f" (did you mean 'sb3_naf.callbacks.{path}'?)"
    try:
        return import_path(path)
    except ImportError as error:
        raise ImportError(f"{where}: {what} {path!r} cannot be imported: {error}{hint}") from error


def _check_callback_kwargs(cls: Any, name: str, kwargs: Any, where: str) -> None:
    """
    :param cls: the imported callback class
    :param name: its path in the file
    :param kwargs: the arguments the file gives it
    :param where: ``"<file>, env '<id>'"``, for the message
    :raise ValueError: for arguments the class does not take (or required ones missing)
    """
    if kwargs is None:
        kwargs = {}
    if not isinstance(kwargs, dict):
        raise ValueError(f"{where}: the arguments of callback {name!r} must be a mapping, got {kwargs!r}")
    try:
        signature = inspect.signature(cls)
    except (TypeError, ValueError):
        return
    parameters = signature.parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values()):
        return
    for key in kwargs:
        if key not in parameters:
            raise ValueError(f"{where}: callback {name!r} has no argument {key!r}{_did_you_mean(str(key), list(parameters))}")
    try:
        signature.bind(**kwargs)
    except TypeError as error:
        raise ValueError(f"{where}: callback {name!r}: {error}") from error


def constructor_keys(algo_class: type) -> set[str]:
    """
    :param algo_class: an algorithm class
    :return: the hyperparameters its constructor takes from a file (``env`` and private arguments excluded)
    """
    parameters = inspect.signature(algo_class).parameters
    return {name for name in parameters if name != "env" and not name.startswith("_")}


def _imagination_kwargs(value: Any, where: str) -> dict[str, Any]:
    """
    :param value: the ``imagination_schedule`` value: ``[I, l]`` or a dict of :func:`paper_schedule` arguments
    :param where: ``"<file>, env '<id>'"``, for the message
    :return: the keyword arguments of :func:`paper_schedule`
    :raise ValueError: for a malformed value
    """
    allowed = list(inspect.signature(paper_schedule).parameters)
    if (
        isinstance(value, (list, tuple))
        and len(value) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    ):
        return {"updates_per_step": value[0], "rollout_length": value[1]}
    if isinstance(value, dict):
        for key in value:
            if key not in allowed:
                raise ValueError(
                    f"{where}: {IMAGINATION_KEY} has no key {key!r}{_did_you_mean(str(key), allowed)}; " f"it takes {allowed}"
                )
        return dict(value)
    raise ValueError(
        f"{where}: {IMAGINATION_KEY} must be [updates_per_step, rollout_length] (two integers, e.g. [1, 10]) or a "
        f"mapping of {allowed}, got {value!r}"
    )


def imagination_arguments(value: Any, where: str = IMAGINATION_KEY) -> dict[str, Any]:
    """
    The algorithm arguments an ``imagination_schedule`` value stands for.

    :param value: ``[I, l]`` or ``{updates_per_step: I, rollout_length: l, imagined_buffer_size: ..., tau: ...}``
    :param where: where the value was given, for error messages
    :return: ``paper_schedule(...)``: ``gradient_steps``, ``replay_buffer_class``, ``replay_buffer_kwargs``
        (and ``tau``)
    :raise ValueError: for a malformed value
    """
    kwargs = _imagination_kwargs(value, where)
    try:
        return paper_schedule(**kwargs)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{where}: {IMAGINATION_KEY} {value!r}: {error}") from error


def check_hyperparameters(
    hyperparams: Mapping[str, Any],
    algo: str,
    env_id: str,
    source: str,
    cli_keys: Collection[str] = (),
    n_timesteps: int = 0,
) -> None:
    """
    Check the hyperparameters of one env before rl-zoo3 builds anything.

    :param hyperparams: the env's hyperparameters (file entry with the command line's ``-params`` applied)
    :param algo: the algorithm name (a key of rl-zoo3's ``ALGOS`` or of :data:`ALGORITHMS`)
    :param env_id: the env id
    :param source: the hyperparameter file, for the messages
    :param cli_keys: the keys that came from ``-params`` / ``--hyperparams`` (named as such in the messages)
    :param n_timesteps: the command line's ``-n`` (``n_timesteps`` is then not required)
    :raise ValueError: for an unknown key, a missing or malformed value
    :raise ImportError: for a class path (callback, wrapper, policy, replay buffer) that cannot be imported
    """

    def where(key: str) -> str:
        return f"-params / --hyperparams, env {env_id!r}" if key in cli_keys else f"{source}, env {env_id!r}"

    algo_class = algorithms().get(algo)
    accepts_any = algo_class is None or any(
        p.kind is inspect.Parameter.VAR_KEYWORD for p in inspect.signature(algo_class).parameters.values()
    )
    known = RL_ZOO_KEYS | SB3_NAF_KEYS | (set() if algo_class is None else constructor_keys(algo_class))
    for key in hyperparams:
        if key in RESERVED_KEYS:
            raise ValueError(
                f"{where(key)}: hyperparameter {key!r} is set by rl-zoo3 from the command line ({RESERVED_KEYS[key]}): "
                "remove it"
            )
        if key not in known and not accepts_any:
            raise ValueError(
                f"{where(key)}: unknown hyperparameter {key!r}{_did_you_mean(str(key), known)} (neither an rl-zoo3 nor "
                f"an sb3_naf key, nor an argument of {getattr(algo_class, '__name__', algo)})"
            )
    for key in ("policy", *([] if n_timesteps > 0 else ["n_timesteps"])):
        if key not in hyperparams:
            hint = " (or pass -n)" if key == "n_timesteps" else ""
            raise ValueError(f"{source}, env {env_id!r}: missing hyperparameter {key!r}{hint}")

    # Noise
    noise_type = hyperparams.get("noise_type")
    if noise_type is not None:
        if not isinstance(noise_type, str) or not (
            noise_type.strip() == PRECISION_OU or "normal" in noise_type or "ornstein-uhlenbeck" in noise_type
        ):
            raise ValueError(
                f"{where('noise_type')}: unknown noise_type {noise_type!r} (rl-zoo3: 'normal', 'ornstein-uhlenbeck'; "
                f"sb3_naf: {PRECISION_OU!r})"
            )
        if "noise_std" not in hyperparams:
            raise ValueError(f"{where('noise_type')}: noise_type {noise_type!r} needs noise_std")
    for key in PRECISION_NOISE_KEYS:
        if key in hyperparams and (not isinstance(noise_type, str) or noise_type.strip() != PRECISION_OU):
            raise ValueError(f"{where(key)}: hyperparameter {key!r} applies to noise_type: {PRECISION_OU} only")

    # Imagination schedule
    if hyperparams.get(IMAGINATION_KEY) is not None:
        arguments = imagination_arguments(hyperparams[IMAGINATION_KEY], where(IMAGINATION_KEY))
        # A schedule given with -params replaces the file's values (as -params replaces any value of the file).
        from_cli = IMAGINATION_KEY in cli_keys
        clashes = sorted(key for key in arguments if key in hyperparams and (key in cli_keys or not from_cli))
        if clashes:
            raise ValueError(
                f"{where(IMAGINATION_KEY)}: {IMAGINATION_KEY} sets {clashes} (paper_schedule): remove "
                f"{'them' if len(clashes) > 1 else 'it'} or the schedule"
            )

    # Class paths
    policy = hyperparams.get("policy")
    if isinstance(policy, str) and "." in policy:
        _check_class_path(policy, "hyperparameter 'policy'", where("policy"))
    buffer_class = hyperparams.get("replay_buffer_class")
    if isinstance(buffer_class, str) and _DOTTED_PATH.match(buffer_class.strip()):
        _check_class_path(buffer_class.strip(), "hyperparameter 'replay_buffer_class'", where("replay_buffer_class"))
    for key in ("env_wrapper", "vec_env_wrapper"):
        for name, _ in _entries(hyperparams.get(key)):
            if isinstance(name, str):
                _check_class_path(name, f"{key}", where(key))
    for name, kwargs in _entries(hyperparams.get("callback")):
        if isinstance(name, str):
            cls = _check_class_path(name, "callback", where("callback"))
            _check_callback_kwargs(cls, name, kwargs, where("callback"))


def _load_config(path: str) -> dict[str, Any] | None:
    """
    :param path: a hyperparameter file
    :return: its env entries for a YAML file, None for Python configs (rl-zoo3 reads those itself)
    """
    if not path.endswith((".yml", ".yaml")):
        return None
    with open(path) as file:
        content = yaml.safe_load(file)
    if not isinstance(content, dict):
        raise ValueError(f"{path}: a hyperparameter file maps env ids to hyperparameters, got {type(content).__name__}")
    return content


def check_env_entry(path: str, env_id: str, fallbacks: Collection[str] = ("default",)) -> None:
    """
    :param path: the hyperparameter file
    :param env_id: the env id
    :param fallbacks: entries rl-zoo3 uses for an env without its own (``default``, ``atari`` for Atari envs)
    :raise ValueError: if the file has no entry for ``env_id`` (naming a few of its keys), or a malformed one
    """
    content = _load_config(path)
    if content is None:
        return
    key = env_id if env_id in content else next((name for name in fallbacks if name in content), None)
    if key is None:
        keys = sorted(str(name) for name in content)
        shown = ", ".join(repr(name) for name in keys[:8]) + (f", ... ({len(keys)} in all)" if len(keys) > 8 else "")
        raise ValueError(f"{path}: no hyperparameters for env {env_id!r}{_did_you_mean(env_id, keys)}; the file has {shown}")
    if not isinstance(content[key], dict):
        raise ValueError(f"{path}, env {key!r}: expected a mapping of hyperparameters, got {content[key]!r}")


# ---------------------------------------------------------------------------------------------------------------------
# Hyperparameter processing


def expand_hyperparameters(hyperparams: dict[str, Any]) -> dict[str, Any]:
    """
    Turn sb3_naf's hyperparameter keys into what rl-zoo3 and the algorithm take: ``imagination_schedule`` into
    :func:`paper_schedule`'s arguments, a dotted ``replay_buffer_class`` into the class. (The ``precision-ou``
    noise keys stay: rl-zoo3 builds the noise after the env.)

    :param hyperparams: the hyperparameters (not modified)
    :return: a new dict
    """
    hyperparams = dict(hyperparams)
    schedule = hyperparams.pop(IMAGINATION_KEY, None)
    if schedule is not None:
        hyperparams.update(imagination_arguments(schedule))
    buffer_class = hyperparams.get("replay_buffer_class")
    if isinstance(buffer_class, str) and _DOTTED_PATH.match(buffer_class.strip()):
        hyperparams["replay_buffer_class"] = import_path(buffer_class.strip())
    return hyperparams


def make_precision_noise(hyperparams: dict[str, Any], action_space: spaces.Space) -> PrecisionOUNoise:
    """
    Pop the ``precision-ou`` noise keys (``noise_type``, ``noise_std``, ``noise_theta``, ``noise_dt``,
    ``noise_precision_start``) from ``hyperparams`` and build the noise.

    :param hyperparams: hyperparameters with ``noise_type: precision-ou`` (modified in place)
    :param action_space: the env's action space (a ``Box``)
    :return: ``PrecisionOUNoise(n_actions, sigma=noise_std, theta=..., dt=..., precision_start=...)``
    """
    if not isinstance(action_space, spaces.Box):
        raise ValueError(f"noise_type {PRECISION_OU} needs a Box action space, not {action_space}")
    hyperparams.pop("noise_type")
    sigma = float(hyperparams.pop("noise_std"))
    kwargs = {name: hyperparams.pop(key) for key, name in PRECISION_NOISE_KEYS.items() if key in hyperparams}
    return PrecisionOUNoise(int(np.prod(action_space.shape)), sigma=sigma, **kwargs)


# ---------------------------------------------------------------------------------------------------------------------
# Optuna (``--optimize``): what the paper calls sensitive, and more

#: ``net_arch`` choices of the NAF sampler: separate V / mu / L towers (NAF's default) or one shared trunk
NAF_NET_ARCHS: dict[str, Any] = {
    "towers_small": {"v": [64, 64], "mu": [64, 64], "l": [64, 64]},
    "towers": {"v": [200, 200], "mu": [200, 200], "l": [200, 200]},
    "trunk_small": [64, 64],
    "trunk": [200, 200],
}


def convert_naf_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Optuna's raw NAF parameters (``study.trials[i].params``) -> rl-zoo3 hyperparameters, for ``--trial-id``: the noise
    stays as ``noise_type`` / ``noise_std`` keys (rl-zoo3's preprocessing, with ``precision-ou`` from this module,
    builds it), ``batch_size_pow`` becomes ``batch_size``, ``net_arch`` and ``batch_norm`` go to ``policy_kwargs``.

    :param sampled_params: the parameters :func:`sample_naf_params` suggested
    :return: hyperparameters as in a YAML entry
    """
    hyperparams = dict(sampled_params)
    if "batch_size_pow" in hyperparams:
        hyperparams["batch_size"] = 2 ** int(hyperparams.pop("batch_size_pow"))
    policy_kwargs = dict(hyperparams.get("policy_kwargs") or {})
    if "net_arch" in hyperparams:
        policy_kwargs["net_arch"] = NAF_NET_ARCHS[hyperparams.pop("net_arch")]
    if "batch_norm" in hyperparams:
        policy_kwargs["batch_norm"] = bool(hyperparams.pop("batch_norm"))
    if policy_kwargs:
        hyperparams["policy_kwargs"] = policy_kwargs
    return hyperparams


def sample_naf_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict[str, Any]) -> dict[str, Any]:
    """
    rl-zoo3 sampler of NAF hyperparameters for ``--optimize``: the paper's sensitive ones (learning rate, exploration
    size and type including NAF-P, batch normalisation; appendix, Sec. 6.1) plus towers vs trunk, gradient steps per
    env step (the paper's I), the target rate tau, the batch size and ``mu_penalty_coef``. The model-based knobs of
    the callbacks the file names (:data:`CALLBACK_KNOBS`: MPC / iLQG fraction, rollout length and count, refit
    interval) are sampled beside these by :meth:`NAFExperimentManager.trial_hyperparameters`; with Algorithm 2's
    schedule in the file, ``gradient_steps`` is its I and the rollout length its l.

    :param trial: the Optuna trial
    :param n_actions: action dimension (for the noise)
    :param n_envs: number of envs (unused: NAF's update schedule is per env step)
    :param additional_args: rl-zoo3's extra arguments (HER: unused)
    :return: constructor arguments, the action noise built
    """
    params = {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 1e-2, log=True),
        "batch_size_pow": trial.suggest_int("batch_size_pow", 5, 8),
        "gradient_steps": trial.suggest_int("gradient_steps", 1, 5),
        "tau": trial.suggest_float("tau", 1e-3, 5e-2, log=True),
        "mu_penalty_coef": trial.suggest_categorical("mu_penalty_coef", [0.0, 0.01, 0.1, 1.0]),
        "noise_type": trial.suggest_categorical("noise_type", ["normal", "ornstein-uhlenbeck", PRECISION_OU]),
        "noise_std": trial.suggest_float("noise_std", 0.05, 0.5),
        "net_arch": trial.suggest_categorical("net_arch", list(NAF_NET_ARCHS)),
        "batch_norm": trial.suggest_categorical("batch_norm", [False, True]),
    }
    hyperparams = convert_naf_params(params)
    noise_type, noise_std = hyperparams.pop("noise_type"), float(hyperparams.pop("noise_std"))
    if noise_type == PRECISION_OU:
        hyperparams["action_noise"] = PrecisionOUNoise(n_actions, sigma=noise_std)
    elif noise_type == "ornstein-uhlenbeck":
        hyperparams["action_noise"] = OrnsteinUhlenbeckActionNoise(np.zeros(n_actions), noise_std * np.ones(n_actions))
    else:
        hyperparams["action_noise"] = NormalActionNoise(np.zeros(n_actions), noise_std * np.ones(n_actions))
    return hyperparams


#: the model-based knobs ``--optimize`` samples for the sb3_naf callbacks a file's ``callback:`` key names
#: (class name -> argument -> choices); Optuna's parameter is ``"<class>.<argument>"``
CALLBACK_KNOBS: dict[str, dict[str, list[Any]]] = {
    "MPCEpisodeCallback": {"mpc_fraction": [0.1, 0.25, 0.5, 1.0]},
    "ImaginationRolloutCallback": {"rollout_length": [1, 2, 5, 10], "n_rollouts": [5, 10, 20]},
    "LearnedILQGCallback": {"ilqg_fraction": [0.0, 0.25, 0.5], "refit_every": [1, 5, 10]},
}

#: the Optuna parameter of ImaginationRolloutCallback's rollout length, which is also the schedule's l
ROLLOUT_LENGTH_KNOB = "ImaginationRolloutCallback.rollout_length"


def _callback_entries(callbacks: Any) -> list[tuple[str, dict[str, Any]]]:
    """:param callbacks: a ``callback:`` value (a path, a ``{path: kwargs}``, or a list of them) :return: (path, kwargs)"""
    if callbacks is None:
        return []
    items = callbacks if isinstance(callbacks, list) else [callbacks]
    entries: list[tuple[str, dict[str, Any]]] = []
    for item in items:
        if isinstance(item, str):
            entries.append((item, {}))
        else:
            (path, kwargs), *rest = dict(item).items()
            if rest:
                raise ValueError(f"a callback entry holds one class, got {sorted(dict(item))}")
            entries.append((path, dict(kwargs or {})))
    return entries


def with_callback_knobs(callbacks: Any, knobs: Mapping[str, Any]) -> Any:
    """
    :param callbacks: a ``callback:`` value
    :param knobs: ``{"<class>.<argument>": value}`` (:data:`CALLBACK_KNOBS`' parameters)
    :return: the value in list form with those arguments set on the callbacks of that class (None stays None)
    """
    if callbacks is None:
        return None
    entries: list[Any] = []
    for path, kwargs in _callback_entries(callbacks):
        name = path.rsplit(".", 1)[-1]
        kwargs.update({key.split(".", 1)[1]: value for key, value in knobs.items() if key.split(".", 1)[0] == name})
        entries.append({path: kwargs} if kwargs else path)
    return entries


def sample_callback_knobs(trial: Any, callbacks: Any) -> dict[str, Any]:
    """
    Sample the model-based knobs of the sb3_naf callbacks a ``callback:`` value names (:data:`CALLBACK_KNOBS`).

    :param trial: the Optuna trial
    :param callbacks: the file's ``callback:`` value
    :return: ``{"<class>.<argument>": value}``
    """
    names = {path.rsplit(".", 1)[-1] for path, _ in _callback_entries(callbacks)}
    return {
        f"{name}.{argument}": trial.suggest_categorical(f"{name}.{argument}", choices)
        for name in sorted(names & set(CALLBACK_KNOBS))
        for argument, choices in CALLBACK_KNOBS[name].items()
    }


def trial_replay_buffer_kwargs(hyperparams: Mapping[str, Any], knobs: Mapping[str, Any]) -> dict[str, Any] | None:
    """
    The ``replay_buffer_kwargs`` of one trial's model when the file's buffer is an ``ImaginationReplayBuffer``: a
    schedule of its own (a schedule is state, so two models never share one), and with Algorithm 2's schedule in the
    file its l set to the trial's sampled rollout length (:data:`ROLLOUT_LENGTH_KNOB`) when the file's callbacks have
    one. The schedule's I is the algorithm's ``gradient_steps``, sampled or the file's, and needs nothing here.

    :param hyperparams: the parsed hyperparameters (``imagination_schedule`` expanded)
    :param knobs: the trial's callback knobs (:func:`sample_callback_knobs`)
    :return: the trial's ``replay_buffer_kwargs`` (a new dict), or None for another buffer
    """
    buffer_class = hyperparams.get("replay_buffer_class")
    if not (isinstance(buffer_class, type) and issubclass(buffer_class, ImaginationReplayBuffer)):
        return None
    kwargs = dict(hyperparams.get("replay_buffer_kwargs") or {})
    length = knobs.get(ROLLOUT_LENGTH_KNOB)
    schedule = kwargs.get("schedule")
    if isinstance(schedule, ImaginationSchedule):
        if schedule.real_ratio is None and length is not None:
            kwargs["schedule"] = ImaginationSchedule(imagined_per_real=int(length), spread_tau=schedule.spread_tau)
        else:
            kwargs["schedule"] = copy.deepcopy(schedule)
    elif kwargs.get("imagined_per_real") is not None and kwargs.get("real_ratio") is None and length is not None:
        # the buffer's shorthand for the paper schedule: each buffer builds its own schedule from it
        kwargs["imagined_per_real"] = int(length)
    return kwargs


def apply_trial_knobs(hyperparams: dict[str, Any], trial_params: Mapping[str, Any]) -> list[str]:
    """
    For ``--trial-id``: move a stored trial's model-based knobs (``"<class>.<argument>"`` keys, which rl-zoo3's
    converters pass through) into the ``callback:`` entries, and with an ``imagination_schedule`` in the file its
    sampled ``gradient_steps`` (the schedule's I) and rollout length (its l) into the schedule.

    :param hyperparams: the env's hyperparameters with the trial's applied (modified in place)
    :param trial_params: the trial's raw parameters
    :return: the keys changed
    """
    knobs = {key: hyperparams.pop(key) for key in list(hyperparams) if key.split(".", 1)[0] in CALLBACK_KNOBS}
    knobs.update({key: value for key, value in trial_params.items() if key.split(".", 1)[0] in CALLBACK_KNOBS})
    changed = sorted(knobs)
    if knobs and "callback" in hyperparams:
        hyperparams["callback"] = with_callback_knobs(hyperparams["callback"], knobs)
    schedule = hyperparams.get(IMAGINATION_KEY)
    if schedule is not None and ("gradient_steps" in trial_params or ROLLOUT_LENGTH_KNOB in knobs):
        kwargs = _imagination_kwargs(schedule, IMAGINATION_KEY)
        if "gradient_steps" in trial_params:
            kwargs["updates_per_step"] = int(hyperparams.pop("gradient_steps"))
        if ROLLOUT_LENGTH_KNOB in knobs:
            kwargs["rollout_length"] = int(knobs[ROLLOUT_LENGTH_KNOB])
        hyperparams[IMAGINATION_KEY] = kwargs
        changed.append(IMAGINATION_KEY)
    return changed


#: an rl-zoo3 Optuna sampler: ``(trial, n_actions, n_envs, additional_args) -> constructor arguments``
Sampler = Callable[[Any, int, int, dict[str, Any]], dict[str, Any]]
#: an rl-zoo3 converter of a stored trial's raw parameters into hyperparameters (``--trial-id``)
Converter = Callable[[dict[str, Any]], dict[str, Any]]

#: the Optuna samplers of :data:`ALGORITHMS` (``--optimize``; rl-zoo3's ``HYPERPARAMS_SAMPLER`` stays as it is)
SAMPLERS: Mapping[str, Sampler] = types.MappingProxyType({ALGO_NAME: sample_naf_params})
#: the converters of :data:`ALGORITHMS` (``--trial-id``; rl-zoo3's ``HYPERPARAMS_CONVERTER`` stays as it is)
CONVERTERS: Mapping[str, Converter] = types.MappingProxyType({ALGO_NAME: convert_naf_params})


def algorithms() -> dict[str, type[BaseAlgorithm]]:
    """
    :return: rl-zoo3's algorithms and sb3_naf's (:data:`ALGORITHMS`), in a new dict: what ``--algo`` takes in the
        sb3_naf entry points
    """
    return {**zoo_utils.ALGOS, **ALGORITHMS}


def algorithm_class(algo: str, known: Mapping[str, type[BaseAlgorithm]] | None = None) -> type[BaseAlgorithm]:
    """
    :param algo: an algorithm name (``naf``, ``td3``, ...)
    :param known: the table to look it up in (None: :func:`algorithms`)
    :return: its class
    :raise ValueError: for a name the table does not have
    """
    known = algorithms() if known is None else known
    if algo not in known:
        raise ValueError(f"unknown algorithm {algo!r}{_did_you_mean(algo, known)}; rl-zoo3 and sb3_naf know {sorted(known)}")
    return known[algo]


def import_env_packages() -> None:
    """
    Register gymnasium-robotics' envs (``FetchReach-v4`` of the packaged file) when it is installed, so that they
    resolve without ``--gym-packages`` (which rl-zoo3's record_video does not have); sb3_naf's own ``sb3_naf/`` envs
    are registered by ``import sb3_naf``. Envs are added to Gymnasium's registry; nothing of rl-zoo3 changes.
    """
    with contextlib.suppress(ImportError):
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)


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


# ---------------------------------------------------------------------------------------------------------------------
# rl-zoo3's scripts with NAFExperimentManager (the entry points train, enjoy and record_video)


def rl_zoo3_function(module: str, function: str, **names: Any) -> Callable[..., Any]:
    """
    A function of one of rl-zoo3's script modules, run from a private copy of the module whose global ``names`` are
    bound to other objects.

    rl-zoo3's ``train()`` builds its ``ExperimentManager`` and checks ``--algo`` against ``ALGOS`` through global
    names of ``rl_zoo3.train``, and ``enjoy()`` loads ``ALGOS[algo]`` through ``rl_zoo3.enjoy``'s, with no argument
    to pass others. The module's source is run again into a new module object (importlib's recipe for importing a
    source file; the copy is not put in ``sys.modules``), whose functions then read the copy's globals: rl-zoo3's own
    modules, and everyone else who uses them, are untouched. The names are module globals of rl-zoo3's scripts, not
    an API: a missing one is an error (``rl_zoo3.train``: ``ExperimentManager``, ``ALGOS``; ``rl_zoo3.enjoy``:
    ``ALGOS``, in rl-zoo3 2.9.2).

    :param module: the module (``"rl_zoo3.train"``)
    :param function: the function (``"train"``)
    :param names: global names of the module and their values in the copy
    :return: the copy's function
    :raise ImportError: if the module cannot be found, or it has not the names (an rl-zoo3 other than the one tested)
    """
    spec = importlib.util.find_spec(module)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot find {module!r}: pip install 'sb3_naf[zoo]'")
    copy_of_module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(copy_of_module)
    missing = sorted({*names, function} - set(vars(copy_of_module)))
    if missing:
        raise ImportError(
            f"{module} of rl-zoo3 {rl_zoo3.__version__} has no {missing}: sb3_naf's entry points run rl-zoo3's scripts "
            f"with their own algorithm table and experiment manager and were written for rl-zoo3 {TESTED_RL_ZOO3}"
        )
    vars(copy_of_module).update(names)
    return getattr(copy_of_module, function)


@contextlib.contextmanager
def rl_zoo3_algorithms_added(extra: Mapping[str, type[BaseAlgorithm]] = ALGORITHMS) -> Iterator[None]:
    """
    ``extra`` in rl-zoo3's own table ``rl_zoo3.utils.ALGOS`` for the length of the block (names it has already are
    kept as they are), removed after.

    Only for rl-zoo3's ``record_video``: a script whose module-level code imports ``ALGOS`` by name and then parses
    ``--algo`` and loads the model, so that no copy of it can be given another table (:func:`rl_zoo3_function` is for
    train and enjoy). Not thread-safe against another user of ``ALGOS`` in the same process during the block.

    :param extra: algorithm name -> class
    """
    table = zoo_utils.ALGOS
    added = {name: cls for name, cls in extra.items() if name not in table}
    table.update(added)
    try:
        yield
    finally:
        for name, cls in added.items():
            if table.get(name) is cls:
                del table[name]


# ---------------------------------------------------------------------------------------------------------------------
# Models from a hyperparameter file, as rl-zoo3 builds them (for scripts: benchmarks/ use it)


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


# ---------------------------------------------------------------------------------------------------------------------
# Command lines


def with_default_config(argv: list[str]) -> list[str]:
    """
    :param argv: rl-zoo3 train arguments
    :return: ``argv`` plus ``--conf-file <packaged naf.yml>`` when it trains ``--algo naf`` without ``-conf``
    """
    parser = argparse.ArgumentParser(add_help=False, exit_on_error=False)
    parser.add_argument("--algo", default=None)
    parser.add_argument("-conf", "--conf-file", default=None)
    try:
        known, _ = parser.parse_known_args(argv)
    except (argparse.ArgumentError, SystemExit):
        return list(argv)  # malformed: rl-zoo3's own parser reports it
    if known.algo == ALGO_NAME and known.conf_file is None:
        return [*argv, "--conf-file", default_config_path()]
    return list(argv)


def program_name(module: str, argv0: str) -> str:
    """
    :param module: the entry point's module (``sb3_naf.train``)
    :param argv0: ``sys.argv[0]``
    :return: the program name for rl-zoo3's usage line: the console script's name, else ``python -m <module>``
    """
    name = os.path.basename(argv0)
    return f"python -m {module}" if not name or name.endswith(".py") or name == "-c" else name


@contextlib.contextmanager
def command_line(module: str, argv: list[str] | None) -> Iterator[list[str]]:
    """
    Run an rl-zoo3 script on ``argv``: ``sys.argv`` is set for its argument parser and restored afterwards.

    :param module: the entry point's module (``sb3_naf.train``), for the usage line
    :param argv: the arguments (``None``: ``sys.argv[1:]``, and the program's own name in the usage line)
    :return: a context whose value is the arguments
    """
    saved = sys.argv
    if argv is None:
        args, prog = list(saved[1:]), program_name(module, saved[0] if saved else "")
    else:
        args, prog = list(argv), f"python -m {module}"
    sys.argv = [prog, *args]
    try:
        yield args
    finally:
        sys.argv = saved
