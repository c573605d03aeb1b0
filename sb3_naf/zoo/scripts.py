"""
rl-zoo3's scripts run with :class:`~sb3_naf.zoo.experiment.NAFExperimentManager` (the entry points train, enjoy
and record_video): private copies of rl-zoo3's script modules with other globals, ``naf`` in rl-zoo3's table for
record_video's block, and the command lines (the packaged config for ``--algo naf``, the usage line, ``sys.argv``).
"""

import argparse
import contextlib
import importlib.util
import os
import sys
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import rl_zoo3
from rl_zoo3 import utils as zoo_utils
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_naf.zoo.registry import ALGO_NAME, ALGORITHMS, TESTED_RL_ZOO3, default_config_path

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
