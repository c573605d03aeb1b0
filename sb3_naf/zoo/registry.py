"""
What the names of a command line resolve to: sb3_naf's algorithm table beside rl-zoo3's (``--algo``), the packaged
hyperparameter file (``-conf``), the env packages registered for ``--env``, and dotted import paths, with a
"did you mean" hint for a misspelt name.
"""

import contextlib
import difflib
import importlib
import os
import types
from collections.abc import Collection, Mapping
from typing import Any

import gymnasium as gym
from rl_zoo3 import utils as zoo_utils
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_naf import NAF

#: name of the algorithm in rl-zoo3 (``--algo naf``)
ALGO_NAME = "naf"

#: the rl-zoo3 version this module was written against and tested with (its private names, see NAFExperimentManager)
TESTED_RL_ZOO3 = "2.9.2"

#: the algorithms sb3_naf adds to rl-zoo3's (read-only; rl-zoo3's own table ``rl_zoo3.utils.ALGOS`` stays as it is)
ALGORITHMS: Mapping[str, type[BaseAlgorithm]] = types.MappingProxyType({ALGO_NAME: NAF})


def default_config_path() -> str:
    """
    :return: the path of the packaged hyperparameter file ``sb3_naf/zoo_configs/naf.yml``
    """
    return os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "zoo_configs", f"{ALGO_NAME}.yml")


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
