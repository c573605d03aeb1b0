"""benchmarks/runner.py: the benchmark grids on local processes or Ray, with identical result files."""

import contextlib
import os
import sys
import types
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import runner  # noqa: E402

JOBS = [("Pendulum-v1", seed, 450) for seed in (0, 1, 2)]


def grid_paths(folder: Path, jobs: Sequence[tuple[Any, ...]] = JOBS) -> list[str]:
    return [str(folder / f"smoke_seed{seed}.csv") for _, seed, _ in jobs]


def reference(folder: Path, job: tuple[Any, ...]) -> bytes:
    """What ``runner.smoke_run(*job)`` writes, run here in a folder of its own."""
    folder.mkdir(parents=True, exist_ok=True)
    env_id, seed, steps = job
    return Path(runner.smoke_run(env_id, seed, steps, str(folder / f"{env_id}_{seed}_{steps}.csv"))).read_bytes()


def test_local_processes_write_every_run_and_skip_finished_ones(tmp_path: Path) -> None:
    paths = grid_paths(tmp_path)
    # with a failing run among them (an unknown env id): reported at the end, every other run written
    failing = str(tmp_path / "unknown_env.csv")
    with pytest.raises(runner.RunFailedError, match=r"unknown_env\.csv") as info:
        runner.run_grid("runner", "smoke_run", [*JOBS, ("NoSuchEnv-v0", 0, 450)], [*paths, failing], workers=2)
    assert list(info.value.failures) == [failing] and not os.path.exists(failing)
    contents = [Path(p).read_bytes() for p in paths]
    assert all(len(c.splitlines()) == 3 for c in contents)  # header + two 200-step episodes
    assert len(set(contents)) == 3  # three seeds, three different runs
    os.utime(paths[0], (0, 0))
    assert runner.run_grid("runner", "smoke_run", JOBS, paths, workers=2) == paths  # resumable: finished runs kept
    assert os.stat(paths[0]).st_mtime == 0
    with pytest.raises(ValueError, match="jobs"):
        runner.run_grid("runner", "smoke_run", JOBS, paths[:2])
    with pytest.raises(ValueError, match="share"):
        runner.run_grid("runner", "smoke_run", JOBS[:2], [paths[0], paths[0]])


# The collection logic without Ray: fakes that run the tasks in this process, in a "worker" folder standing for Ray's
# working_dir copy of the repository (a task's current folder), in reverse order (results arrive in any order).
# Each records, as a task starts, which of the driver's result files exist.


class Recorder:
    """What the fake workers saw: per task run, its job and the driver's files that existed when it started."""

    def __init__(self, paths: Callable[[], Sequence[str]]) -> None:
        self.paths = paths
        self.runs: list[tuple[tuple[Any, ...], set[str]]] = []

    def started(self, job: tuple[Any, ...]) -> None:
        self.runs.append((job, {p for p in self.paths() if os.path.exists(p)}))


@contextlib.contextmanager
def current_folder(folder: Path) -> Iterator[None]:
    previous = os.getcwd()
    os.chdir(folder)
    try:
        yield
    finally:
        os.chdir(previous)


class FakeExecutor:
    """A runner.Executor: every task in this process, through the runner's own worker function."""

    def __init__(self, worker: Path, recorder: Recorder) -> None:
        self.worker, self.recorder = worker, recorder

    def run(self, tasks: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        for index in reversed(range(len(tasks))):
            self.recorder.started(tasks[index].args)
            try:
                with current_folder(self.worker):
                    outcome: Any = runner._compute(tasks[index], str(ROOT / "benchmarks"))
            except Exception as error:
                outcome = error
            yield index, outcome


class FakeRef:
    def __init__(self, fake: "FakeRay", function: Callable[..., Any], args: tuple[Any, ...]) -> None:
        self.fake, self.function, self.args = fake, function, args
        self.finished = False
        self.value: Any = None
        self.error: Exception | None = None

    def finish(self) -> None:
        if self.finished:
            return
        self.finished = True
        task = self.args[0]
        self.fake.recorder.started(tuple(task.args) if hasattr(task, "args") else self.args[2])  # (or the job as 3rd argument)
        try:
            with current_folder(self.fake.worker):
                self.value = self.function(*self.args)
        except Exception as error:
            self.error = error


class FakeRay(types.ModuleType):
    """The parts of Ray the runner calls; a task runs when it is waited for or got, the last submitted first."""

    def __init__(self, worker: Path, recorder: Recorder) -> None:
        super().__init__("ray")
        self.worker, self.recorder = worker, recorder
        self.addresses: list[str | None] = []
        self.initialized = False
        self.cloudpickle = types.SimpleNamespace(register_pickle_by_value=lambda module: None)

    def is_initialized(self) -> bool:
        return self.initialized

    def init(self, address: str | None = None, **kwargs: Any) -> None:
        self.addresses.append(address)
        self.initialized = True

    def shutdown(self) -> None:
        self.initialized = False

    def remote(self, **options: Any) -> Callable[[Callable[..., Any]], Any]:
        return lambda function: types.SimpleNamespace(remote=lambda *args: FakeRef(self, function, args))

    def wait(self, refs: list[FakeRef], num_returns: int = 1, **kwargs: Any) -> tuple[list[FakeRef], list[FakeRef]]:
        ready = refs[::-1][:num_returns]
        for ref in ready:
            ref.finish()
        return ready, [ref for ref in refs if ref not in ready]

    def get(self, refs: Any) -> Any:
        if isinstance(refs, list):
            return [self.get(ref) for ref in refs]
        refs.finish()
        if refs.error is not None:
            raise refs.error
        return refs.value


class Grid:
    """A driver repository and a worker's copy of it under ``tmp_path``, and run_grid through one of the fakes."""

    def __init__(self, tmp_path: Path, backend: str, monkeypatch: pytest.MonkeyPatch) -> None:
        self.driver, self.worker, self.backend = tmp_path / "driver", tmp_path / "worker", backend
        self.run_dir = self.driver / "benchmarks" / "results" / "smoke_runs"
        self.run_dir.mkdir(parents=True)
        self.worker.mkdir()
        self.paths: list[str] = []
        self.recorder = Recorder(lambda: self.paths)
        self.ray = FakeRay(self.worker, self.recorder)
        monkeypatch.setitem(sys.modules, "ray", self.ray)
        monkeypatch.setattr(runner, "REPO_ROOT", str(self.driver))  # the driver's repository (Ray's working_dir)

    def run(self, jobs: Sequence[tuple[Any, ...]]) -> list[str]:
        self.paths = grid_paths(self.run_dir, jobs)
        if self.backend == "ray":
            return runner.run_grid("runner", "smoke_run", jobs, self.paths, ray_address="local")
        return runner.run_grid("runner", "smoke_run", jobs, self.paths, executor=FakeExecutor(self.worker, self.recorder))

    def worker_copy(self, path: str) -> Path:
        """Where the worker's copy of the repository has the driver's ``path``."""
        return self.worker / os.path.relpath(path, self.driver)


@pytest.fixture(params=["executor", "ray"])
def grid(request: pytest.FixtureRequest, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Grid:
    return Grid(tmp_path, request.param, monkeypatch)


def test_a_failing_run_keeps_the_finished_ones_and_is_reported(grid: Grid, tmp_path: Path) -> None:
    jobs = [("Pendulum-v1", 0, 250), ("NoSuchEnv-v0", 1, 250), ("Pendulum-v1", 2, 250)]
    with pytest.raises(Exception) as info:
        grid.run(jobs)
    assert [Path(p).exists() for p in grid.paths] == [True, False, True]
    for index in (0, 2):
        assert Path(grid.paths[index]).read_bytes() == reference(tmp_path / "reference", jobs[index])
    assert not [name for name in os.listdir(grid.run_dir) if name.endswith(".tmp")]
    # raised after the others finished, naming the failed run and why
    assert isinstance(info.value, runner.RunFailedError)
    assert list(info.value.failures) == [grid.paths[1]]
    assert "smoke_seed1.csv: NameNotFound: Environment `NoSuchEnv` doesn't exist" in str(info.value)


def test_a_result_deleted_on_the_driver_is_recomputed_whatever_the_worker_holds(grid: Grid, tmp_path: Path) -> None:
    grid.run([("Pendulum-v1", seed, 250) for seed in (0, 1, 2)])
    os.utime(grid.paths[0], (0, 0))
    os.remove(grid.paths[1])
    # the worker's copy of the repository holds a result of an earlier run (the 250-step one, or anything)
    stale = grid.worker_copy(grid.paths[1])
    stale.parent.mkdir(parents=True, exist_ok=True)
    stale.write_bytes(b"episode,return\n0,stale\n")
    grid.recorder.runs.clear()
    jobs = [("Pendulum-v1", seed, 450) for seed in (0, 1, 2)]  # a new budget
    grid.run(jobs)
    assert Path(grid.paths[1]).read_bytes() == reference(tmp_path / "reference", jobs[1])
    assert [job for job, _ in grid.recorder.runs] == [jobs[1]]  # the driver's files decide: only the missing run ran
    assert os.stat(grid.paths[0]).st_mtime == 0


def test_results_are_written_on_the_driver_as_they_arrive(grid: Grid) -> None:
    jobs = [("Pendulum-v1", seed, 250) for seed in (0, 1, 2)]
    grid.run(jobs)
    path = dict(zip(jobs, grid.paths, strict=True))
    finished: set[str] = set()
    for job, existing in grid.recorder.runs:  # each run started with every earlier finished run's file written
        assert existing == finished
        finished.add(path[job])
    assert finished == set(grid.paths)


def test_ray_address_local_starts_a_fresh_instance_and_auto_joins(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    grid = Grid(tmp_path, "ray", monkeypatch)
    jobs = [("Pendulum-v1", 0, 250)]
    for address in ("local", "auto", "ray://head:10001"):
        runner.run_grid("runner", "smoke_run", jobs, [str(tmp_path / f"{len(address)}.csv")], ray_address=address)
        # Ray's own meaning: "local" starts a new instance even where a cluster runs here, "auto" joins one
        assert grid.ray.addresses[-1] == address
        assert not grid.ray.initialized  # the runner disconnects (stops a "local" instance) at the end
    # a Ray this process has already started is used as it is
    grid.ray.init(address="auto")
    runner.run_grid("runner", "smoke_run", jobs, [str(tmp_path / "again.csv")], ray_address="local")
    assert grid.ray.addresses == ["local", "auto", "ray://head:10001", "auto"]
    assert grid.ray.initialized


@pytest.mark.expensive
def test_ray_writes_the_same_files_as_local_processes(tmp_path: Path) -> None:
    ray = pytest.importorskip("ray")
    local, on_ray = grid_paths(tmp_path / "local"), grid_paths(ROOT / "benchmarks" / "results" / ".ray_test")
    os.makedirs(tmp_path / "local")
    try:
        runner.run_grid("runner", "smoke_run", JOBS, local, workers=2)
        # a fresh local instance, started and stopped by the runner
        runner.run_grid("runner", "smoke_run", JOBS, on_ray, ray_address="local")
        assert not ray.is_initialized()
        for a, b in zip(local, on_ray, strict=True):
            assert Path(a).read_bytes() == Path(b).read_bytes()
        # One Ray job, so one working_dir copy for its tasks: a stale result file in that copy (where a worker that
        # served its own files would find it), a result deleted on the driver and a failing run next to it.
        ray.init(address="local", runtime_env=runner.ray_runtime_env())
        relative = os.path.relpath(on_ray[1], ROOT)

        @ray.remote(num_cpus=1)
        def plant(relative: str) -> str:
            os.makedirs(os.path.dirname(relative), exist_ok=True)
            with open(relative, "w") as file:
                file.write("episode,return\n0,stale\n")
            return os.path.abspath(relative)

        assert os.path.exists(ray.get(plant.remote(relative)))  # (one machine: the copy is visible here)
        os.remove(on_ray[1])
        jobs = [JOBS[0], ("Pendulum-v1", 1, 250), ("NoSuchEnv-v0", 3, 250)]
        paths = [*on_ray[:2], str(Path(on_ray[0]).parent / "smoke_seed3.csv")]
        with pytest.raises(runner.RunFailedError, match=r"smoke_seed3\.csv"):
            runner.run_grid("runner", "smoke_run", jobs, paths, ray_address="local")
        assert Path(on_ray[1]).read_bytes() == reference(tmp_path / "reference", jobs[1])
        assert not os.path.exists(paths[2])
    finally:
        import shutil

        ray.shutdown()
        shutil.rmtree(ROOT / "benchmarks" / "results" / ".ray_test", ignore_errors=True)
