"""benchmarks/runner.py: the benchmark grids on local processes or Ray, with identical result files."""

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import runner  # noqa: E402

JOBS = [("Pendulum-v1", seed, 450) for seed in (0, 1, 2)]


def grid_paths(folder: Path) -> list[str]:
    return [str(folder / f"smoke_seed{seed}.csv") for _, seed, _ in JOBS]


def test_local_processes_write_every_run_and_skip_finished_ones(tmp_path: Path) -> None:
    paths = grid_paths(tmp_path)
    assert runner.run_grid("runner", "smoke_run", JOBS, paths, workers=2) == paths
    contents = [Path(p).read_bytes() for p in paths]
    assert all(len(c.splitlines()) == 3 for c in contents)  # header + two 200-step episodes
    assert len(set(contents)) == 3  # three seeds, three different runs
    os.utime(paths[0], (0, 0))
    runner.run_grid("runner", "smoke_run", JOBS, paths, workers=2)  # resumable: finished runs are not redone
    assert os.stat(paths[0]).st_mtime == 0
    with pytest.raises(ValueError, match="jobs"):
        runner.run_grid("runner", "smoke_run", JOBS, paths[:2])


@pytest.mark.expensive
def test_ray_writes_the_same_files_as_local_processes(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    local, on_ray = grid_paths(tmp_path / "local"), grid_paths(ROOT / "benchmarks" / "results" / ".ray_test")
    os.makedirs(tmp_path / "local")
    try:
        runner.run_grid("runner", "smoke_run", JOBS, local, workers=2)
        runner.run_grid("runner", "smoke_run", JOBS, on_ray, ray_address="local")
        for a, b in zip(local, on_ray, strict=True):
            assert Path(a).read_bytes() == Path(b).read_bytes()
    finally:
        import shutil

        import ray

        ray.shutdown()
        shutil.rmtree(ROOT / "benchmarks" / "results" / ".ray_test", ignore_errors=True)
