"""
The hyperparameter checks and processing of the sb3_naf keys: every algorithm's hyperparameters checked before
rl-zoo3 builds anything (:func:`check_hyperparameters`, :func:`check_env_entry`), ``imagination_schedule`` and dotted
class paths expanded (:func:`expand_hyperparameters`), and the ``precision-ou`` noise built
(:func:`make_precision_noise`).
"""

import inspect
import re
from collections.abc import Callable, Collection, Mapping
from typing import Any

import numpy as np
import yaml
from gymnasium import spaces

from sb3_naf.common.buffers import paper_schedule
from sb3_naf.common.noise import PrecisionOUNoise
from sb3_naf.zoo.registry import _did_you_mean, algorithms, import_path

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


# ---------------------------------------------------------------------------------------------------------------------
# Checks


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


def _check_noise(hyperparams: Mapping[str, Any], where: Callable[[str], str]) -> None:
    """
    The noise step of :func:`check_hyperparameters`: ``noise_type`` (rl-zoo3's or ``precision-ou``), its
    ``noise_std``, and the ``precision-ou`` keys only with that noise.

    :param hyperparams: the env's hyperparameters
    :param where: key -> where it was given, for the messages
    :raise ValueError: for an unknown noise type, a missing ``noise_std`` or a misplaced ``precision-ou`` key
    """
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


def _check_imagination_schedule(
    hyperparams: Mapping[str, Any], cli_keys: Collection[str], where: Callable[[str], str]
) -> None:
    """
    The ``imagination_schedule`` step of :func:`check_hyperparameters`: a well-formed value that sets nothing the
    hyperparameters set too (a schedule of ``-params`` may replace the file's values).

    :param hyperparams: the env's hyperparameters
    :param cli_keys: the keys that came from ``-params`` / ``--hyperparams``
    :param where: key -> where it was given, for the messages
    :raise ValueError: for a malformed schedule or one that clashes with other keys
    """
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


def _check_class_paths(hyperparams: Mapping[str, Any], where: Callable[[str], str]) -> None:
    """
    The class-path step of :func:`check_hyperparameters`: the dotted ``policy``, ``replay_buffer_class``, wrappers
    and callbacks import, and the callbacks take the arguments given.

    :param hyperparams: the env's hyperparameters
    :param where: key -> where it was given, for the messages
    :raise ImportError: for a class path that cannot be imported
    :raise ValueError: for callback arguments the class does not take
    """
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

    _check_noise(hyperparams, where)
    _check_imagination_schedule(hyperparams, cli_keys, where)
    _check_class_paths(hyperparams, where)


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
