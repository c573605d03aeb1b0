"""
The results page: every result set in ``benchmarks/results/`` on one markdown page, in the paper's table forms.

Sections: (1) the paper's Table 1 form (best return and episodes to within 5% of the best, NAF vs DDPG with TD3 and
SAC) from learning.py's run CSVs, with interquartile means and stratified-bootstrap 95% confidence intervals across
seeds (``rliable``); (2) the paper's Table 2 form (model-based acceleration) from ``acceleration*.json`` and
``learned_models_*.json``, beside the paper's numbers; (3) the learning-curve plots; (4) every known difference from
the paper, each with where it is in the code; (5) how to replicate (each result file's recorded command, commit,
versions and machine, plus ``make benchmarks``); (6) the result sets found and those missing.

The page is a function of the result files only (no clock, sorted everywhere, a fixed bootstrap seed): the same
inputs give the same bytes. Missing or unreadable files are listed, never fatal.

    python benchmarks/report.py                                    # writes benchmarks/results/README.md
    python benchmarks/report.py --results /tmp/bench --out /tmp/bench/README.md --reps 200
"""

# The page is built by the package ``benchmarks/reporting/`` (one module per job: reading the result files,
# statistics, formatting, one module per section, the page); this script is its command line. Every name the page
# uses is importable from here too (``report.DIFFERENCES``, ``report.iqm_interval``, ...); they live in the
# package's modules, so patch them there (``reporting.differences.DIFFERENCES``) for the page to see a change.

import argparse
import os

from reporting.differences import DIFFERENCES, differences_section, reference_found
from reporting.formatting import (
    code_span,
    describe,
    fmt,
    fmt_episodes,
    fmt_interval,
    label,
    markdown_table,
    mean_std,
    median_episodes,
    order_algos,
    relative,
)
from reporting.page import build_page
from reporting.plots import mean_std_curves, plot_env, plot_name, plots_section
from reporting.readers import (
    ACCELERATION_COLUMNS,
    LEARNING_COLUMNS,
    Curve,
    ResultSet,
    acceleration_curves,
    episode_length,
    find_result_sets,
    is_learning_runs,
    learning_curves,
    load_json,
    paper_domain_names,
    read_csv,
    run_csvs,
    to_float,
)
from reporting.replication import (
    expected_runs,
    machine_text,
    make_recipe,
    meta_of,
    missing_lines,
    replicate_section,
    script_of,
    sets_section,
    table1_envs,
    versions_text,
)
from reporting.settings import (
    BASELINES,
    BENCHMARKS_DIR,
    BOOTSTRAP_SEED,
    DEFAULT_REPS,
    EXPECTED_SETS,
    EXTRA_DESCRIPTIONS,
    PAPER_TABLE1,
    PAPER_TABLE2,
    PAPER_TABLE2_COLUMN,
    PAPER_TABLE2_DOMAIN,
    PAPER_TABLE2_SOURCE,
    RESULTS_DIR,
    ROOT,
    TABLE1_ALGOS,
    TABLE1_COMMAND,
    TABLE1_ENVS,
)
from reporting.stats import (
    best_return,
    final_return,
    first_reaching,
    iqm_interval,
    load_rliable,
    steps_to_own_best,
    within_5_percent,
)
from reporting.table1 import Table1Row, budget, table1_markdown, table1_row, table1_rows, table1_section
from reporting.table2 import (
    Table2Row,
    acceleration_run_dir,
    is_table2_set,
    reach_cell,
    record_row,
    runs_row,
    table2_markdown,
    table2_rows,
    table2_section,
    variant_labels,
)

__all__ = [
    "ACCELERATION_COLUMNS",
    "BASELINES",
    "BENCHMARKS_DIR",
    "BOOTSTRAP_SEED",
    "DEFAULT_REPS",
    "DIFFERENCES",
    "EXPECTED_SETS",
    "EXTRA_DESCRIPTIONS",
    "LEARNING_COLUMNS",
    "PAPER_TABLE1",
    "PAPER_TABLE2",
    "PAPER_TABLE2_COLUMN",
    "PAPER_TABLE2_DOMAIN",
    "PAPER_TABLE2_SOURCE",
    "RESULTS_DIR",
    "ROOT",
    "TABLE1_ALGOS",
    "TABLE1_COMMAND",
    "TABLE1_ENVS",
    "Curve",
    "ResultSet",
    "Table1Row",
    "Table2Row",
    "acceleration_curves",
    "acceleration_run_dir",
    "best_return",
    "budget",
    "build_page",
    "code_span",
    "describe",
    "differences_section",
    "episode_length",
    "expected_runs",
    "final_return",
    "find_result_sets",
    "first_reaching",
    "fmt",
    "fmt_episodes",
    "fmt_interval",
    "iqm_interval",
    "is_learning_runs",
    "is_table2_set",
    "label",
    "learning_curves",
    "load_json",
    "load_rliable",
    "machine_text",
    "main",
    "make_recipe",
    "markdown_table",
    "mean_std",
    "mean_std_curves",
    "median_episodes",
    "meta_of",
    "missing_lines",
    "order_algos",
    "paper_domain_names",
    "plot_env",
    "plot_name",
    "plots_section",
    "reach_cell",
    "read_csv",
    "record_row",
    "reference_found",
    "relative",
    "replicate_section",
    "run_csvs",
    "runs_row",
    "script_of",
    "sets_section",
    "steps_to_own_best",
    "table1_envs",
    "table1_markdown",
    "table1_row",
    "table1_rows",
    "table1_section",
    "table2_markdown",
    "table2_rows",
    "table2_section",
    "to_float",
    "variant_labels",
    "versions_text",
    "within_5_percent",
]


def main(argv: list[str] | None = None) -> str:
    """
    :param argv: command-line arguments (default: ``sys.argv[1:]``)
    :return: the path of the page written
    """
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", default=RESULTS_DIR, help="the results folder to read")
    parser.add_argument("--out", default=None, help="the page to write [<results>/README.md]")
    parser.add_argument("--reps", type=int, default=DEFAULT_REPS, help="bootstrap replications of the IQM intervals")
    parser.add_argument("--no-plots", action="store_true", help="do not write the combined per-env plots")
    args = parser.parse_args(argv)
    out = args.out or os.path.join(args.results, "README.md")
    page = build_page(args.results, out, reps=args.reps, make_plots=not args.no_plots)
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out, "w") as file:
        file.write(page)
    print(f"wrote {out}")
    return out


if __name__ == "__main__":
    main()
