"""
The Optuna sampler of NAF (``--optimize``) and its converter (``--trial-id``), with the model-based knobs of the
sb3_naf callbacks a file names: sampled for a trial, put into its callbacks and replay buffer, and put back from a
stored trial (:data:`SAMPLERS`, :data:`CONVERTERS`, :data:`CALLBACK_KNOBS`).
"""

import copy
import types
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

from sb3_naf.common.buffers import ImaginationReplayBuffer
from sb3_naf.common.noise import PrecisionOUNoise
from sb3_naf.common.schedule import ImaginationSchedule
from sb3_naf.zoo.hyperparams import IMAGINATION_KEY, PRECISION_OU, _imagination_kwargs
from sb3_naf.zoo.registry import ALGO_NAME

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
