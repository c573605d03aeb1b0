"""benchmarks/report.py: the results page from a small fake results folder, and from the real one (smoke test)."""

import csv
import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import report  # noqa: E402

REPS = 100  # bootstrap replications: enough for the checks, fast

#: learning.py-style evaluation curves, (env steps, mean return), on Pendulum-v1 (200-step episodes)
CURVES = {
    # best -150 / -160 / -140 (mean -150, std sqrt(200 / 3) = 8.16); within 5% of the own best: >= -157.5 first at
    # 6000 steps (30 episodes), >= -168 at 4000 (20), >= -147 at 4000 (20): median 20
    "naf": [
        [(2000, -500.0), (4000, -200.0), (6000, -150.0)],
        [(2000, -400.0), (4000, -160.0), (6000, -170.0)],
        [(2000, -300.0), (4000, -140.0), (6000, -145.0)],
    ],
    # best -250 / -210 / -240 (mean -233.33, deviations -16.67, 23.33, -6.67: std sqrt(866.67 / 3) = 17.00); within 5%:
    # >= -262.5 at 4000 (20 episodes), >= -220.5 at 2000 (10), >= -252 at 6000 (30): median 20
    "ddpg": [
        [(2000, -300.0), (4000, -250.0), (6000, -260.0)],
        [(2000, -210.0), (4000, -220.0), (6000, -230.0)],
        [(2000, -400.0), (4000, -350.0), (6000, -240.0)],
    ],
}

ACCELERATION = {
    "meta": {
        "command": "python benchmarks/acceleration.py --samples 3000",
        "git_commit": "def5678",
        "versions": {"sb3_naf": "0.1.0"},
        "machine": {"cpu": "Test CPU", "cores": 2, "torch_threads": 1, "device": "cpu"},
    },
    "settings": {"env": "Reacher-v5", "episode_length": 50},
    "naf_threshold": -3.5,
    "results": [
        {
            "variant": "naf",
            "seeds": 3,
            "samples": 30000,
            "best_mean": -3.38,
            "best_std": 0.17,
            "episodes_to_5pct_of_own_best": [400.0, 420.0, 440.0],
            "episodes_to_naf_threshold": [400.0, float("nan"), 440.0],
        },
        {
            "variant": "naf_imr",
            "seeds": 3,
            "samples": 10000,
            "best_mean": -5.4,
            "best_std": 1.83,
            "episodes_to_5pct_of_own_best": [100.0, 60.0, 80.0],
            "episodes_to_naf_threshold": [float("nan"), float("nan"), float("nan")],
        },
    ],
}


def write_fake_results(folder: Path) -> None:
    """A learning.py runs folder (2 algos x 3 seeds on Pendulum-v1, its JSON naming a 4th seed) and an acceleration set."""
    runs = folder / "table_runs"
    runs.mkdir(parents=True)
    for algo, seeds in CURVES.items():
        for seed, curve in enumerate(seeds):
            with open(runs / f"Pendulum-v1_{algo}_seed{seed}.csv", "w", newline="") as file:
                writer = csv.writer(file)
                writer.writerow(["env", "algo", "seed", "timesteps", "mean_return", "std_return", "wall_seconds", "diverged"])
                for steps, value in curve:
                    writer.writerow(["Pendulum-v1", algo, seed, steps, value, 1.0, steps / 100, False])
    meta = {
        "command": "python benchmarks/learning.py --envs Pendulum-v1 --algos naf ddpg --tag table",
        "git_commit": "abc1234",
    }
    settings = {"envs": ["Pendulum-v1"], "algos": ["naf", "ddpg"], "seeds": [0, 1, 2, 3]}
    (folder / "table.json").write_text(json.dumps({"meta": meta, "settings": settings, "summary": []}))
    (folder / "acceleration.json").write_text(json.dumps(ACCELERATION))
    # a variant with runs but no record in the JSON: best -4, within 5% (>= -4.2) first at 3000 samples = 60 episodes
    (folder / "acceleration_runs").mkdir()
    with open(folder / "acceleration_runs" / "Reacher-v5_naf_imr_mpc0.5_seed0.csv", "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["samples", "agent_timesteps", "mpc_timesteps", "imagined", "eval_mean", "eval_std", "wall_s"])
        writer.writerows([[1000, 500, 500, 0, -10.0, 1.0, 1.0], [2000, 1000, 1000, 0, -5.0, 1.0, 2.0]])
        writer.writerow([3000, 1500, 1500, 0, -4.0, 1.0, 3.0])
    # runs without a JSON yet
    (folder / "pending_runs").mkdir()


def table_rows(page: str, first_header: str) -> list[dict[str, str]]:
    """The rows of every markdown table on the page whose first header cell is ``first_header``, as dicts."""
    rows, header = [], None
    for line in page.splitlines():
        if not line.startswith("|"):
            header = None
            continue
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
        if header is None:
            header = cells if cells and cells[0] == first_header else []
        elif header and not set(line) <= {"|", "-"}:
            rows.append(dict(zip(header, cells, strict=True)))
    return rows


def parse_interval(cell: str) -> tuple[float, float, float]:
    match = re.fullmatch(r"(-?[\d.]+) \[(-?[\d.]+), (-?[\d.]+)\]", cell)
    assert match, f"not an 'IQM [lower, upper]' cell: {cell!r}"
    return float(match.group(1)), float(match.group(2)), float(match.group(3))


@pytest.fixture(scope="module")
def fake_pages(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, bytes, Path]:
    """The page built twice from the same fake folder (same output path): both byte strings and the folder."""
    folder = tmp_path_factory.mktemp("results")
    write_fake_results(folder)
    out = folder / "README.md"
    pages = []
    for _ in range(2):
        report.main(["--results", str(folder), "--out", str(out), "--reps", str(REPS)])
        pages.append(out.read_bytes())
    return pages[0], pages[1], folder


def test_table1_rows_have_the_hand_computed_best_returns_and_episodes(fake_pages: tuple[bytes, bytes, Path]) -> None:
    rows = {r["algo"]: r for r in table_rows(fake_pages[0].decode(), "set") if r.get("env") == "`Pendulum-v1`"}
    assert set(rows) == {"NAF", "DDPG"}
    naf, ddpg = rows["NAF"], rows["DDPG"]
    assert (naf["set"], naf["seeds"], naf["budget (env steps)"]) == ("table", "3", "6000")
    assert naf["best return"] == "-150.00 ± 8.16"
    assert naf["final return"] == "-155.00 ± 10.80"  # finals -150, -170, -145
    assert naf["episodes to 5% of own best: median (per seed)"] == "20 (30, 20, 20)"
    assert ddpg["best return"] == "-233.33 ± 17.00"
    assert ddpg["episodes to 5% of own best: median (per seed)"] == "20 (20, 10, 30)"


def test_iqm_columns_hold_an_interval_that_contains_the_iqm(fake_pages: tuple[bytes, bytes, Path]) -> None:
    pytest.importorskip("rliable")
    rows = [r for r in table_rows(fake_pages[0].decode(), "set") if r.get("env") == "`Pendulum-v1`"]
    assert rows and all("best IQM [95% CI]" in r and "final IQM [95% CI]" in r for r in rows)
    for row in rows:
        for column in ("best IQM [95% CI]", "final IQM [95% CI]"):
            iqm, lower, upper = parse_interval(row[column])
            assert lower < iqm < upper, (row["algo"], column, row[column])
    naf = next(r for r in rows if r["algo"] == "NAF")
    assert parse_interval(naf["best IQM [95% CI]"])[0] == -150.0  # 3 seeds: the 25% trimming removes none
    assert "Small-sample IQM" in fake_pages[0].decode()


def test_iqm_trims_the_outer_quartiles_with_four_seeds() -> None:
    pytest.importorskip("rliable")
    np.random.seed(123)
    state = np.random.get_state()[1].copy()
    interval = report.iqm_interval([1.0, 2.0, 3.0, 100.0], reps=REPS)
    assert interval is not None
    assert np.array_equal(np.random.get_state()[1], state)  # NumPy's global generator is left as it was
    np.random.seed(456)
    assert report.iqm_interval([1.0, 2.0, 3.0, 100.0], reps=REPS) == interval  # seeded: the same interval
    assert interval[0] == pytest.approx(2.5)  # mean of the middle two; the mean would be 26.5
    assert interval[1] <= interval[0] <= interval[2]
    assert report.iqm_interval([float("nan")], reps=REPS) is None


def test_table2_rows_sit_beside_the_papers_numbers(fake_pages: tuple[bytes, bytes, Path]) -> None:
    rows = {r["variant"]: r for r in table_rows(fake_pages[0].decode(), "variant")}
    naf, imr = rows["NAF"], rows["NAF + ImR (true)"]
    assert naf["episodes to 5% of own best: median (per seed)"] == "420 (400, 420, 440)"
    assert (naf["paper best"], naf["paper episodes"]) == ("-0.488", "740")
    assert naf["reached plain NAF's threshold"] == "2/3, median 420"
    assert imr["episodes to 5% of own best: median (per seed)"] == "80 (100, 60, 80)"
    assert imr["/ plain NAF's"] == "0.19"  # 80 / 420
    assert (imr["paper column"], imr["paper episodes"], imr["paper / its plain NAF"]) == ("Reacher ImR", "450", "0.61")
    from_runs = rows["NAF + ImR (true) + MPC-0.5 †"]  # no JSON record: computed from its run CSV
    assert from_runs["episodes to 5% of own best: median (per seed)"] == "60 (60)"
    assert from_runs["best return"] == "-4.00 ± 0.00"
    assert (from_runs["paper episodes"], from_runs["reached plain NAF's threshold"]) == ("430", "0/1")


def test_missing_result_sets_and_runs_are_listed(fake_pages: tuple[bytes, bytes, Path]) -> None:
    page = fake_pages[0].decode()
    missing = page.split("### Missing or incomplete", 1)[1]
    for pattern in ("throughput_cpu", "learning", "mpc_mixing", "acceleration_canada2d*", "learned_models"):
        assert f"- `{pattern}` (" in missing and "not found" in missing, pattern
    assert "- `acceleration` (" not in missing  # present
    assert "`sb3_naf/Peg-v0`" in missing  # the Table 1 domains have no runs
    assert "`pending_runs/`: 0 run CSVs but no `pending.json` yet" in missing
    assert "`Pendulum-v1_naf_seed3.csv`" in missing and "`Pendulum-v1_ddpg_seed3.csv`" in missing


def test_page_sections_plots_and_commands(fake_pages: tuple[bytes, bytes, Path]) -> None:
    page, folder = fake_pages[0].decode(), fake_pages[2]
    headings = [line for line in page.splitlines() if line.startswith("## ")]
    assert [h.split(".")[0] for h in headings] == ["## 1", "## 2", "## 3", "## 4", "## 5", "## 6"]
    assert (folder / "report_Pendulum-v1.png").stat().st_size > 0
    assert "![Pendulum-v1](report_Pendulum-v1.png)" in page
    assert "python benchmarks/learning.py --envs Pendulum-v1 --algos naf ddpg --tag table" in page
    assert "| [acceleration](acceleration.md) |" not in page  # no markdown file in the fake set: no link
    assert "(commit def5678)" in page and "Test CPU, 2 cores" in page


def test_output_is_deterministic(fake_pages: tuple[bytes, bytes, Path]) -> None:
    assert fake_pages[0] == fake_pages[1]


def test_every_difference_reference_is_in_the_code() -> None:
    absent = [
        (path, needle) for _, refs in report.DIFFERENCES for path, needle in refs if not report.reference_found(path, needle)
    ]
    assert not absent, f"update report.DIFFERENCES: {absent}"


def test_paper_table2_numbers_match_the_appendix() -> None:
    # the appendix's Table 2, as the paper prints it (tests/data carries it: the test needs nothing outside the repo)
    lines = (ROOT / "tests" / "data" / "naf_appendix_table2.tsv").read_text().splitlines()
    for domain, columns in report.PAPER_TABLE2.items():
        index = next(i for i, line in enumerate(lines) if line.split("\t")[0] == domain and len(line.split("\t")) == 6)
        assert lines[index].split("\t")[1:] == [best for best, _ in columns.values()], domain
        assert lines[index + 1].split("\t") == ["episodes", *[episodes for _, episodes in columns.values()]], domain


def test_real_results_folder_gives_a_page(tmp_path: Path) -> None:
    out = tmp_path / "README.md"
    report.main(["--results", str(report.RESULTS_DIR), "--out", str(out), "--reps", "20", "--no-plots"])
    page = out.read_text()
    assert page.count("\n## ") == 6
    assert "reference not found" not in page
    if (Path(report.RESULTS_DIR) / "learning_runs").is_dir():
        assert "| learning | `Reacher-v5` |" in page
