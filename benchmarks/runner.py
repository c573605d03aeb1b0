"""
One runner for the benchmark grids (seed x variant x env runs): local processes by default, a Ray cluster when asked
(``--ray-address``; ``pip install -e ".[ray]"``), with identical results files either way.

Every run is a function ``fn(*args, path) -> path`` of a benchmark script that writes its own result file at ``path``
and skips a run whose file exists (resumable). The runner only schedules: with Ray, each run's file is read back on
the worker and written by the driver at the same path, so the results land in the driver's ``benchmarks/results/``
whether or not the machines share a file system, byte for byte what a local run writes.

    python benchmarks/acceleration.py --ray-address auto        # an existing cluster (``ray start --head`` ...)
    python benchmarks/acceleration.py --ray-address local       # a one-machine Ray, to check the set-up
"""

import importlib
import os
import sys
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from typing import Any

BENCHMARKS_DIR = os.path.dirname(os.path.abspath(__file__))
REPO_ROOT = os.path.dirname(BENCHMARKS_DIR)


def _call(module: str, name: str, args: tuple[Any, ...], path: str) -> str:
    """Run ``module.name(*args, path)`` in this process (the benchmarks folder importable) and return ``path``."""
    if BENCHMARKS_DIR not in sys.path:
        sys.path.insert(0, BENCHMARKS_DIR)
    function = getattr(importlib.import_module(module), name)
    return function(*args, path)


def run_grid(
    module: str,
    name: str,
    jobs: Sequence[tuple[Any, ...]],
    paths: Sequence[str],
    workers: int = 2,
    ray_address: str | None = None,
) -> list[str]:
    """
    Run ``module.name(*job, path)`` for every job, ``workers`` at a time on this machine, or on Ray.

    :param module: the benchmark script's module name (``"acceleration"``), importable from ``benchmarks/``
    :param name: the run function in it (``"run_one"``)
    :param jobs: the positional arguments of each run, without its path
    :param paths: each run's result file (the function skips existing ones)
    :param workers: local processes (ignored with Ray: the cluster's CPUs decide, one CPU per run)
    :param ray_address: None: local processes; ``"local"``: a Ray instance started on this machine; else the address
        of a running cluster (``"auto"``, ``"ray://host:10001"``)
    :return: the result paths, in the order of ``jobs``
    """
    if len(jobs) != len(paths):
        raise ValueError(f"{len(jobs)} jobs for {len(paths)} paths")
    todo = [(job, path) for job, path in zip(jobs, paths, strict=True) if not os.path.exists(path)]
    if ray_address is None:
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(_call, module, name, tuple(job), path) for job, path in todo]
            for future in futures:
                future.result()
        return list(paths)
    try:
        import ray
    except ImportError as error:
        raise ImportError('--ray-address needs Ray: pip install -e ".[ray]"') from error
    excludes = [".venv", ".git", "benchmarks/results", "runs", "logs", "*.egg-info"]
    runtime_env = {"working_dir": REPO_ROOT, "excludes": excludes, "env_vars": {"OPENBLAS_NUM_THREADS": "1"}}
    ray.init(address=None if ray_address == "local" else ray_address, runtime_env=runtime_env, ignore_reinit_error=True)
    # the task by value: the workers import only the benchmark script, from their copy of the repository
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    task = ray.remote(num_cpus=1)(_remote_entry)
    refs = [task.remote(module, name, tuple(job), path, REPO_ROOT) for job, path in todo]
    for path, content in ray.get(refs):
        os.makedirs(os.path.dirname(path), exist_ok=True)
        tmp = path + ".tmp"
        with open(tmp, "wb") as file:
            file.write(content)
        os.replace(tmp, path)
    return list(paths)


def _remote_entry(module: str, name: str, args: tuple[Any, ...], path: str, root: str) -> tuple[str, bytes]:
    """
    A Ray task: the run in the worker's copy of the repository (Ray's ``working_dir``, the task's current folder) and
    the bytes of its result file, for the driver to write at ``path``.

    :param root: the driver's repository root (``path`` relative to it is the place in the worker's copy)
    """
    worker_root = os.getcwd()
    local_path = os.path.join(worker_root, os.path.relpath(path, root))
    os.makedirs(os.path.dirname(local_path), exist_ok=True)
    if not os.path.exists(local_path):
        sys.path.insert(0, os.path.join(worker_root, "benchmarks"))
        function = getattr(importlib.import_module(module), name)
        function(*args, local_path)
    with open(local_path, "rb") as file:
        return path, file.read()


def add_arguments(parser: Any) -> None:
    """The runner's command-line options (``--jobs`` and ``--ray-address``) for a benchmark script's parser."""
    parser.add_argument(
        "--ray-address",
        default=None,
        help="run the grid on Ray: 'local' (a one-machine Ray) or a cluster address ('auto', 'ray://host:10001'); "
        "default: local processes (--jobs)",
    )


def smoke_run(env_id: str, seed: int, steps: int, path: str) -> str:
    """
    A tiny deterministic run for checking a runner set-up (``tests/test_runner.py``): the returns of seeded random
    actions on ``env_id`` for ``steps`` steps, one CSV row per finished episode.

    :return: ``path``
    """
    import csv

    import gymnasium as gym

    import sb3_naf  # noqa: F401  (the sb3_naf/ envs)

    if os.path.exists(path):
        return path
    env = gym.make(env_id)
    env.action_space.seed(seed)
    env.reset(seed=seed)
    rows, total, episode = [], 0.0, 0
    for _ in range(steps):
        _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        total += float(reward)
        if terminated or truncated:
            rows.append({"episode": episode, "return": repr(total)})
            total, episode = 0.0, episode + 1
            env.reset()
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=["episode", "return"])
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, path)
    return path
