"""
One runner for the benchmark grids (seed x variant x env runs): local processes by default, a Ray cluster when asked
(``--ray-address``; ``pip install -e ".[ray]"``), with identical results files either way.

Every run is a function ``fn(*args, path) -> path`` of a benchmark script that writes its result file at ``path``.
The driver (the process that calls :func:`run_grid`) alone decides what is done: a run whose file exists in the
driver's results folder is skipped, whatever settings made that file (a new ``--timesteps`` needs a new ``--tag`` or
the old files deleted), and every other run is computed from scratch. A worker, local process or Ray task,
runs its function in a fresh temporary folder (so no copy of an older result on the worker can be served instead)
and returns the file's bytes; the driver writes each file itself, atomically, as soon as its run finishes. So the
results land in the driver's folder whether or not the machines share a file system, byte for byte what a local run
writes, and a failing run (an unknown env id, a crash) loses none of the others: the finished ones are written, and
the failures are raised together at the end (:class:`RunFailedError`, naming each failed run's file).

    python benchmarks/acceleration.py --ray-address auto        # join a running cluster (``ray start --head`` ...)
    python benchmarks/acceleration.py --ray-address local       # start a fresh one-machine Ray, to check the set-up

Ray ships the code only: its runtime env copies this repository (``working_dir``, without ``.venv``, ``.git`` and
``benchmarks/results``) to the workers but installs no packages. On a multi-node cluster every node must have the
same Python environment as the driver (``pip install -e ".[ray]"``, plus whatever extra a benchmark needs), and its
``ray start`` must run from that environment.
"""

import importlib
import os
import sys
import tempfile
import traceback
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from typing import Any, NamedTuple, Protocol

BENCHMARKS_DIR = os.path.dirname(os.path.abspath(__file__))
REPO_ROOT = os.path.dirname(BENCHMARKS_DIR)


class RunTask(NamedTuple):
    """One run as a worker gets it: ``module.name(*args, <folder>/filename)``."""

    module: str
    name: str
    args: tuple[Any, ...]
    #: the result file's name (the driver's path without its folder): some run functions derive it from the run's
    #: arguments and check it (``learning.run_at``), so the worker keeps the name and changes only the folder
    filename: str


#: what an executor yields for a task: its result file's bytes, or the error the task raised
Outcome = bytes | BaseException


class Executor(Protocol):
    """Runs tasks somewhere and yields ``(index into tasks, outcome)`` as each finishes, in any order, once per task."""

    def run(self, tasks: Sequence[RunTask]) -> Iterator[tuple[int, Outcome]]: ...


class RunFailedError(RuntimeError):
    """Some runs of a grid failed; the others' files were written. ``failures`` maps each failed path to its error."""

    def __init__(self, failures: dict[str, BaseException], n_written: int) -> None:
        self.failures = failures
        lines = [f"  {os.path.basename(path)}: {_summary(error)}" for path, error in failures.items()]
        super().__init__(
            f"{len(failures)} run(s) failed ({n_written} finished and written):\n" + "\n".join(lines),
        )


def _summary(error: BaseException) -> str:
    """The error's last line: Ray's task errors carry the remote traceback in their text, ending with the cause."""
    lines = f"{type(error).__name__}: {error}".strip().splitlines()
    return lines[-1].strip()


def _compute(task: RunTask, benchmarks_dir: str) -> bytes:
    """
    Run ``task`` in a fresh temporary folder and return its result file's bytes.

    The run functions skip a run whose file exists; a fresh folder makes sure the worker computes what it was given
    instead of serving a file left on its machine (Ray's cached ``working_dir`` copy keeps the results of earlier runs).

    :param task: the run
    :param benchmarks_dir: the folder the benchmark scripts are imported from (the worker's copy on Ray)
    :return: the content of the file the run wrote
    """
    if benchmarks_dir not in sys.path:
        sys.path.insert(0, benchmarks_dir)
    function = getattr(importlib.import_module(task.module), task.name)
    with tempfile.TemporaryDirectory(prefix="sb3_naf_run_") as folder:
        path = os.path.join(folder, task.filename)
        function(*task.args, path)
        with open(path, "rb") as file:
            return file.read()


def _remote_compute(task: RunTask) -> bytes:
    """A Ray task: :func:`_compute` with the benchmarks of the worker's repository copy (its current folder)."""
    return _compute(task, os.path.join(os.getcwd(), "benchmarks"))


class LocalExecutor:
    """Local worker processes (``spawn``: no forked torch or MuJoCo state)."""

    def __init__(self, workers: int) -> None:
        """:param workers: processes at a time"""
        self.workers = workers

    def run(self, tasks: Sequence[RunTask]) -> Iterator[tuple[int, Outcome]]:
        """:param tasks: the runs; yields each one's outcome as it finishes"""
        with ProcessPoolExecutor(max_workers=self.workers, mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(_compute, task, BENCHMARKS_DIR): index for index, task in enumerate(tasks)}
            for future in as_completed(futures):
                error = future.exception()
                yield futures[future], future.result() if error is None else error


def ray_runtime_env() -> dict[str, Any]:
    """Ray's runtime env for the runs: this repository as every task's current folder. It installs no packages."""
    excludes = [".venv", ".git", "benchmarks/results", "runs", "logs", "*.egg-info"]
    return {"working_dir": REPO_ROOT, "excludes": excludes, "env_vars": {"OPENBLAS_NUM_THREADS": "1"}}


class RayExecutor:
    """Ray tasks, one CPU each, collected with ``ray.wait`` as they finish."""

    def __init__(self, address: str) -> None:
        """
        :param address: ``"local"``: start a fresh Ray instance on this machine (even where a cluster runs here);
            ``"auto"``: join the running cluster (``RAY_ADDRESS`` or the latest ``ray start`` here; an error when
            there is none); else a cluster's address (``"host:6379"``, ``"ray://host:10001"``). Ignored where this
            process has already called ``ray.init`` (its connection, and runtime env, are used as they are).
        """
        self.address = address

    def run(self, tasks: Sequence[RunTask]) -> Iterator[tuple[int, Outcome]]:
        """:param tasks: the runs; yields each one's outcome as it finishes"""
        try:
            import ray
        except ImportError as error:
            raise ImportError('--ray-address needs Ray: pip install -e ".[ray]"') from error
        # ray.init's own address semantics: "local" always starts a new instance, "auto" only connects
        started = not ray.is_initialized()
        if started:
            ray.init(address=self.address, runtime_env=ray_runtime_env())
        try:
            # the task by value: the workers import only the benchmark script, from their copy of the repository
            ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
            remote = ray.remote(num_cpus=1)(_remote_compute)
            pending = {remote.remote(task): index for index, task in enumerate(tasks)}
            while pending:
                # one at a time, as they finish: a single ray.get of all refs raises at the first failure and
                # returns none of the finished results
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    index = pending.pop(ref)
                    try:
                        outcome: Outcome = ray.get(ref)
                    except Exception as error:  # the task's error (RayTaskError) or its worker's death
                        outcome = error
                    yield index, outcome
        finally:
            if started:  # a "local" instance stops here; a cluster is only disconnected from
                ray.shutdown()


def _write(path: str, content: bytes) -> None:
    """Write ``content`` at ``path`` atomically: an interrupted driver leaves no partial file that a rerun would skip."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "wb") as file:
        file.write(content)
    os.replace(tmp, path)


def run_grid(
    module: str,
    name: str,
    jobs: Sequence[tuple[Any, ...]],
    paths: Sequence[str],
    workers: int = 2,
    ray_address: str | None = None,
    executor: Executor | None = None,
) -> list[str]:
    """
    Run ``module.name(*job, path)`` for every job whose ``path`` does not exist on this machine (the driver),
    ``workers`` at a time on this machine, or on Ray; write each result file here as its run finishes.

    :param module: the benchmark script's module name (``"acceleration"``), importable from ``benchmarks/``
    :param name: the run function in it (``"run_one"``)
    :param jobs: the positional arguments of each run, without its path
    :param paths: each run's result file on the driver; an existing one is kept and its run skipped
    :param workers: local processes (ignored with Ray: the cluster's CPUs decide, one CPU per run)
    :param ray_address: None: local processes; ``"local"``: a fresh Ray instance started on this machine (stopped at
        the end); else the address of a running cluster to join (``"auto"``, ``"ray://host:10001"``)
    :param executor: runs the tasks instead of the above (tests inject a fake one)
    :return: the result paths, in the order of ``jobs``
    :raises RunFailedError: after every run has finished, if some failed (the others' files are written)
    """
    if len(jobs) != len(paths):
        raise ValueError(f"{len(jobs)} jobs for {len(paths)} paths")
    if len({os.path.abspath(path) for path in paths}) != len(paths):
        raise ValueError("two jobs share a result file")  # the last to finish would silently replace the other
    # the driver's files alone decide what is done
    todo = [index for index, path in enumerate(paths) if not os.path.exists(path)]
    tasks = [RunTask(module, name, tuple(jobs[i]), os.path.basename(paths[i])) for i in todo]
    if not tasks:
        return list(paths)  # nothing to do: no worker processes, no Ray to start
    if executor is None:
        executor = LocalExecutor(workers) if ray_address is None else RayExecutor(ray_address)
    failures: dict[str, BaseException] = {}
    done: set[int] = set()
    n_written = 0
    for position, outcome in executor.run(tasks):
        path = paths[todo[position]]
        done.add(position)
        if isinstance(outcome, BaseException):
            # reported now (with the worker's traceback) and raised at the end: the other runs go on
            print(f"runner: {os.path.basename(path)} failed:", file=sys.stderr)
            traceback.print_exception(outcome, file=sys.stderr)
            failures[path] = outcome
        else:
            _write(path, outcome)
            n_written += 1
    for position in sorted(set(range(len(tasks))) - done):  # an executor that lost a task must not pass silently
        failures[paths[todo[position]]] = RuntimeError("the executor returned no result")
    if failures:
        raise RunFailedError(failures, n_written) from next(iter(failures.values()))
    return list(paths)


def add_arguments(parser: Any) -> None:
    """The runner's command-line option ``--ray-address`` for a benchmark script's parser (``--jobs`` is its own)."""
    parser.add_argument(
        "--ray-address",
        default=None,
        help="run the grid on Ray (pip install -e '.[ray]'): 'local' (start a fresh one-machine Ray) or a running "
        "cluster's address ('auto', 'ray://host:10001'); default: local processes (--jobs). Ray copies the code to "
        "the workers but installs no packages: every node of a cluster needs the driver's Python environment",
    )


def smoke_run(env_id: str, seed: int, steps: int, path: str) -> str:
    """
    A tiny deterministic run for checking a runner set-up (``tests/test_runner.py``): the returns of seeded random
    actions on ``env_id`` for ``steps`` steps, one CSV row per finished episode.

    :param env_id: a registered env id
    :param seed: the env's and action space's seed
    :param steps: env steps
    :param path: the CSV to write (an existing one is kept, as the benchmarks' run functions do)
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
