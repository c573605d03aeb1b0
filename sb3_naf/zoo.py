"""
NAF in the rl-zoo3 workflow (``python -m sb3_naf.train``, ``sb3_naf.enjoy``, ``sb3_naf.record_video``).

:func:`register` makes rl-zoo3 (``pip install sb3_naf[zoo]``) know the algorithm ``naf`` and the hyperparameter keys
of sb3_naf; the entry points call it before rl-zoo3 parses its arguments, so every rl-zoo3 flag works unchanged.

YAML keys that sb3_naf adds to rl-zoo3's (``zoo_configs/naf.yml`` is the packaged file, :func:`default_config_path`):

- ``noise_type: precision-ou``: NAF-P exploration, ``PrecisionOUNoise(n_actions, sigma=noise_std, ...)``, with the
  optional keys ``noise_theta`` (OU mean reversion, default 0.15), ``noise_dt`` (OU time step, default 0.01) and
  ``noise_precision_start`` (env steps of plain OU noise before NAF's precision is used, default 0). The other
  noise types (``normal``, ``ornstein-uhlenbeck``) are rl-zoo3's own.
- ``imagination_schedule: [I, l]`` (or ``{updates_per_step: I, rollout_length: l}``, optionally with
  ``imagined_buffer_size`` and ``tau``): Algorithm 2's update schedule, the arguments of
  :func:`sb3_naf.common.buffers.paper_schedule` (``gradient_steps``, ``replay_buffer_class``,
  ``replay_buffer_kwargs``), for use with ``callback: - sb3_naf.callbacks.ImaginationRolloutCallback: {...}``.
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
import dataclasses
import difflib
import functools
import importlib
import inspect
import io
import os
import re
import sys
import tempfile
from collections.abc import Callable, Collection, Iterator, Mapping
from typing import Any

import numpy as np
import yaml
from gymnasium import spaces
from rl_zoo3 import hyperparams_opt as zoo_hyperparams_opt
from rl_zoo3 import utils as zoo_utils
from rl_zoo3.exp_manager import ExperimentManager
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.vec_env import VecEnv

from sb3_naf import NAF
from sb3_naf.common.buffers import ImaginationReplayBuffer, paper_schedule
from sb3_naf.common.noise import PrecisionOUNoise

#: name of the algorithm in rl-zoo3 (``--algo naf``)
ALGO_NAME = "naf"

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

# Marks the ExperimentManager methods wrapped by register() (so that it installs them once).
_HOOK_ATTR = "_sb3_naf_hook"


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
    :param algo: the rl-zoo3 algorithm name (a key of ``rl_zoo3.utils.ALGOS``)
    :param env_id: the env id
    :param source: the hyperparameter file, for the messages
    :param cli_keys: the keys that came from ``-params`` / ``--hyperparams`` (named as such in the messages)
    :param n_timesteps: the command line's ``-n`` (``n_timesteps`` is then not required)
    :raise ValueError: for an unknown key, a missing or malformed value
    :raise ImportError: for a class path (callback, wrapper, policy, replay buffer) that cannot be imported
    """

    def where(key: str) -> str:
        return f"-params / --hyperparams, env {env_id!r}" if key in cli_keys else f"{source}, env {env_id!r}"

    algo_class = zoo_utils.ALGOS.get(algo)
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
# rl-zoo3 hooks


def _read_hyperparameters(original: Callable[..., Any]) -> Callable[..., Any]:
    """:param original: ``ExperimentManager.read_hyperparameters`` :return: it, with the checks before and after"""

    @functools.wraps(original)
    def read_hyperparameters(self: ExperimentManager) -> tuple[dict[str, Any], dict[str, Any]]:
        env_id = self.env_name.gym_id
        check_env_entry(self.config, env_id, ("atari", "default") if getattr(self, "_is_atari", False) else ("default",))
        hyperparams, saved_hyperparams = original(self)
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
        return hyperparams, saved_hyperparams

    return read_hyperparameters


def _preprocess_hyperparams(original: Callable[..., Any]) -> Callable[..., Any]:
    """:param original: ``ExperimentManager._preprocess_hyperparams`` :return: it, after sb3_naf's keys are expanded"""

    @functools.wraps(original)
    def preprocess_hyperparams(self: ExperimentManager, hyperparams: dict[str, Any]) -> Any:
        return original(self, expand_hyperparameters(hyperparams))

    return preprocess_hyperparams


def _preprocess_action_noise(original: Callable[..., Any]) -> Callable[..., Any]:
    """:param original: ``ExperimentManager._preprocess_action_noise`` :return: it, with ``noise_type: precision-ou``"""

    @functools.wraps(original)
    def preprocess_action_noise(
        self: ExperimentManager, hyperparams: dict[str, Any], saved_hyperparams: dict[str, Any], env: VecEnv
    ) -> dict[str, Any]:
        noise_type = hyperparams.get("noise_type")
        if not (isinstance(noise_type, str) and noise_type.strip() == PRECISION_OU):
            return original(self, hyperparams, saved_hyperparams, env)
        noise = make_precision_noise(hyperparams, env.action_space)
        self.n_actions = noise.action_dim
        hyperparams["action_noise"] = noise
        if self.verbose > 0:
            print(f"Applying {PRECISION_OU} noise: {noise}")
        return hyperparams

    return preprocess_action_noise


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
    interval) are sampled beside these by the objective hook :func:`register` installs; with Algorithm 2's schedule in
    the file, ``gradient_steps`` is its I and the rollout length its l.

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


def _parsed_schedule(hyperparams: Mapping[str, Any]) -> tuple[int, int, int] | None:
    """
    :param hyperparams: parsed hyperparameters (``imagination_schedule`` expanded)
    :return: (I, l, imagined buffer size) of Algorithm 2's schedule, or None without one
    """
    kwargs = hyperparams.get("replay_buffer_kwargs") or {}
    buffer_class = hyperparams.get("replay_buffer_class")
    if not (isinstance(buffer_class, type) and issubclass(buffer_class, ImaginationReplayBuffer)):
        return None
    if kwargs.get("real_ratio") is not None or "imagined_per_real" not in kwargs:
        return None  # MBPO-style mixed minibatches: no I / l schedule
    length = int(kwargs["imagined_per_real"])
    steps = int(hyperparams.get("gradient_steps", 1 + length))
    return max(1, steps // (1 + length)), length, int(kwargs.get("imagined_buffer_size", 100_000))


def _objective(original: Callable[..., Any]) -> Callable[..., Any]:
    """
    :param original: ``ExperimentManager.objective``
    :return: it, with the model-based knobs of the file's callbacks sampled too; with Algorithm 2's schedule in the
        file, the sampler's ``gradient_steps`` is read as the schedule's I (so that the I * l imagined updates stay)
    """

    @functools.wraps(original)
    def objective(self: ExperimentManager, trial: Any) -> Any:
        saved_callbacks, saved_sampler = self.specified_callbacks, zoo_hyperparams_opt.HYPERPARAMS_SAMPLER[self.algo]
        knobs = sample_callback_knobs(trial, saved_callbacks)
        schedule = _parsed_schedule(self._hyperparams)
        if schedule is not None:
            updates, length, size = schedule
            length = int(knobs.get(ROLLOUT_LENGTH_KNOB, length))

            def scheduled_sampler(trial: Any, n_actions: int, n_envs: int, additional_args: dict[str, Any]) -> Any:
                params = saved_sampler(trial, n_actions, n_envs, additional_args)
                per_step = int(params.pop("gradient_steps", updates))
                params.update(paper_schedule(per_step, length, imagined_buffer_size=size))
                return params

            zoo_hyperparams_opt.HYPERPARAMS_SAMPLER[self.algo] = scheduled_sampler
        self.specified_callbacks = with_callback_knobs(saved_callbacks, knobs)
        try:
            return original(self, trial)
        finally:
            self.specified_callbacks = saved_callbacks
            zoo_hyperparams_opt.HYPERPARAMS_SAMPLER[self.algo] = saved_sampler

    return objective


def apply_trial_knobs(hyperparams: dict[str, Any], trial_params: Mapping[str, Any]) -> list[str]:
    """
    For ``--trial-id``: move a stored trial's model-based knobs (``"<class>.<argument>"`` keys, which rl-zoo3's
    converters pass through) into the ``callback:`` entries, and with an ``imagination_schedule`` in the file its
    sampled ``gradient_steps`` (the schedule's I) and rollout length into the schedule.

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


_HOOKS: dict[str, Callable[[Callable[..., Any]], Callable[..., Any]]] = {
    "read_hyperparameters": _read_hyperparameters,
    "_preprocess_hyperparams": _preprocess_hyperparams,
    "_preprocess_action_noise": _preprocess_action_noise,
    "objective": _objective,
}


def register() -> None:
    """
    Make rl-zoo3 know NAF and sb3_naf's hyperparameter keys (idempotent): ``rl_zoo3.utils.ALGOS["naf"] = NAF``
    (the dict rl-zoo3's train, enjoy and record_video scripts check ``--algo`` against), and ``ExperimentManager``'s
    hyperparameter reading, preprocessing and action noise wrapped once for the keys of this module. Importing
    sb3_naf also registers its ``sb3_naf/`` envs; gymnasium-robotics' envs are registered too when it is installed.
    """
    zoo_utils.ALGOS[ALGO_NAME] = NAF
    # gymnasium-robotics' envs (FetchReach-v4 in the packaged file) resolve without --gym-packages when installed
    with contextlib.suppress(ImportError):
        import gymnasium as gym
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
    # --optimize and --trial-id (the dicts exp_manager imported by name: the same objects)
    zoo_hyperparams_opt.HYPERPARAMS_SAMPLER[ALGO_NAME] = sample_naf_params
    zoo_hyperparams_opt.HYPERPARAMS_CONVERTER[ALGO_NAME] = convert_naf_params
    for name, hook in _HOOKS.items():
        method = ExperimentManager.__dict__[name]
        if not getattr(method, _HOOK_ATTR, False):
            wrapped = hook(method)
            setattr(wrapped, _HOOK_ATTR, True)
            setattr(ExperimentManager, name, wrapped)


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
    :param manager: the ``ExperimentManager`` that parsed it (its ``create_envs`` builds more envs like the model's)
    """

    model: BaseAlgorithm
    n_timesteps: int
    callbacks: list[BaseCallback]
    hyperparams: dict[str, Any]
    manager: ExperimentManager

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
    train, built by rl-zoo3's ``ExperimentManager`` (its hyperparameter reading, schedules, ``normalize``,
    ``n_envs``, ``env_wrapper``, ``frame_stack``, ``callback``, action noise, with sb3_naf's keys and checks), without
    rl-zoo3's log folder, evaluation callback or saved files.

    :param algo: an rl-zoo3 algorithm name (``naf``, ``td3``, ...)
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
    register()
    if config is None and algo == ALGO_NAME:
        config = default_config_path()
    manager = ExperimentManager(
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
    model = zoo_utils.ALGOS[algo](env=env, seed=seed, verbose=verbose, device=device, **parsed)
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
