"""
Section 2 of the results page: the paper's Table 2 form (model-based acceleration) from acceleration.py's and
learned_models.py's JSONs (and their runs folders), beside the paper's numbers.
"""

import math
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .formatting import fmt, fmt_episodes, markdown_table, median_episodes
from .readers import Curve, ResultSet, acceleration_curves, episode_length, to_float
from .settings import BENCHMARKS_DIR, PAPER_TABLE2, PAPER_TABLE2_COLUMN, PAPER_TABLE2_DOMAIN, PAPER_TABLE2_SOURCE
from .stats import best_return, first_reaching, steps_to_own_best


@dataclass
class Table2Row:
    """One variant of one acceleration-style result set."""

    tag: str
    env: str
    variant: str
    seeds: int
    samples: int | None
    best_mean: float
    best_std: float
    episodes: list[float]  #: per seed: real episodes to within 5% of the seed's own best
    reached_naf: str  #: "k/n, median e": seeds that reached plain NAF's threshold
    from_runs: bool  #: computed here from the runs folder (the JSON has no record of this variant)


def variant_labels() -> dict[str, str]:
    """:return: acceleration.py's display names of the variants (empty if it cannot be imported)"""
    if BENCHMARKS_DIR not in sys.path:
        sys.path.insert(0, BENCHMARKS_DIR)
    try:
        from acceleration import LABELS
    except Exception:
        return {}
    return dict(LABELS)


def reach_cell(episodes: Sequence[float]) -> str:
    """
    :param episodes: one entry per seed (NaN: not reached)
    :return: "k/n, median e" of the seeds with a finite entry
    """
    reached = [e for e in episodes if math.isfinite(e)]
    return f"{len(reached)}/{len(episodes)}" + (f", median {fmt_episodes(float(np.median(reached)))}" if reached else "")


def record_row(tag: str, env_id: str, record: dict[str, Any]) -> Table2Row:
    """
    :param tag: the result set
    :param env_id: its env
    :param record: one entry of the JSON's ``results`` (acceleration.aggregate's keys)
    :return: the row
    """
    episodes = [to_float(e) for e in record.get("episodes_to_5pct_of_own_best", [])]
    reached = [to_float(e) for e in record.get("episodes_to_naf_threshold", [])]
    samples = record.get("samples")
    return Table2Row(
        tag,
        env_id,
        str(record.get("variant")),
        int(record.get("seeds", len(episodes))),
        int(samples) if isinstance(samples, (int, float)) else None,
        to_float(record.get("best_mean")),
        to_float(record.get("best_std")),
        episodes,
        reach_cell(reached) if reached else "n/a",
        False,
    )


def runs_row(tag: str, env_id: str, variant: str, curves: list[Curve], length: int | None, naf_threshold: float) -> Table2Row:
    """
    The same statistics as acceleration.aggregate, from a variant's run CSVs.

    :param tag: the result set
    :param env_id: its env
    :param variant: the variant
    :param curves: one curve per seed (real samples, evaluation returns)
    :param length: episode length in real steps (None: episodes are given in samples)
    :param naf_threshold: within 5% of plain NAF's mean best (NaN if unknown)
    :return: the row, marked as computed from the runs
    """
    divisor = length or 1
    bests = np.array([best_return(c) for c in curves])
    episodes = [steps_to_own_best(c) / divisor for c in curves]
    reached = [first_reaching(c, naf_threshold) / divisor for c in curves]
    return Table2Row(
        tag,
        env_id,
        variant,
        len(curves),
        int(curves[0].steps[-1]) if len(curves[0].steps) else None,
        float(np.mean(bests)),
        float(np.std(bests)),
        episodes,
        reach_cell(reached) if math.isfinite(naf_threshold) else "n/a",
        True,
    )


def acceleration_run_dir(entry: ResultSet, results_dir: str) -> str | None:
    """
    :param entry: a result set
    :param results_dir: the results folder
    :return: the runs folder of an acceleration-style set (the ``<tag>_<env>`` sets of one learned_models.py
        ``--tag`` share ``<tag>_runs/``)
    """
    candidates = [f"{entry.tag}_runs"]
    if entry.tag.startswith("learned_models_"):
        candidates.append(f"{entry.tag.rsplit('_', 1)[0]}_runs")
    for name in candidates:
        if os.path.isdir(os.path.join(results_dir, name)):
            return os.path.join(results_dir, name)
    return None


def table2_rows(entry: ResultSet, results_dir: str) -> list[Table2Row]:
    """
    :param entry: a set whose JSON has ``results`` records with a ``variant`` (acceleration.py, learned_models.py)
    :param results_dir: the results folder
    :return: the JSON's rows, then rows computed from the runs folder for variants the JSON has no record of
    """
    assert entry.data is not None
    settings = entry.data.get("settings", {})
    env_id = str(settings.get("env", ""))
    rows = [record_row(entry.tag, env_id, r) for r in entry.data["results"] if isinstance(r, dict)]
    run_dir = acceleration_run_dir(entry, results_dir)
    if run_dir is None or not env_id:
        return rows
    length = settings.get("episode_length") or episode_length(env_id)
    threshold = to_float(entry.data.get("naf_threshold"))
    known = {r.variant for r in rows}
    for variant, curves in acceleration_curves(run_dir, env_id).items():
        if variant not in known:
            rows.append(runs_row(entry.tag, env_id, variant, curves, length, threshold))
    return rows


def is_table2_set(entry: ResultSet) -> bool:
    """
    :param entry: a result set
    :return: whether the set's JSON holds acceleration-style per-variant records
    """
    results = (entry.data or {}).get("results")
    return isinstance(results, list) and any(isinstance(r, dict) and "variant" in r for r in results)


def table2_markdown(rows: list[Table2Row]) -> str:
    """
    :param rows: one set's Table 2 rows
    :return: the Table 2 form of one set's rows beside the paper's numbers
    """
    labels = variant_labels()
    naf = next((r for r in rows if r.variant == "naf"), None)
    naf_episodes = float(np.nanmedian(naf.episodes)) if naf and any(map(math.isfinite, naf.episodes)) else math.nan
    header = ["variant", "seeds", "real samples", "best return", "episodes to 5% of own best: median (per seed)"]
    header += ["/ plain NAF's", "reached plain NAF's threshold", "paper column", "paper best", "paper episodes"]
    header += ["paper / its plain NAF"]
    table = []
    for row in rows:
        domain = PAPER_TABLE2_DOMAIN.get(row.env)
        column = PAPER_TABLE2_COLUMN.get(row.variant)
        paper = PAPER_TABLE2.get(domain or "", {}).get(column or "")
        finite = [e for e in row.episodes if math.isfinite(e)]
        median = float(np.median(finite)) if finite else math.nan
        ratio = fmt(median / naf_episodes) if row.variant != "naf" and math.isfinite(naf_episodes) and naf_episodes > 0 else ""
        paper_ratio = ""
        if paper and domain and row.variant != "naf":
            paper_ratio = fmt(float(paper[1]) / float(PAPER_TABLE2[domain]["-"][1]))
        name = labels.get(row.variant, row.variant) + (" †" if row.from_runs else "")
        cells: list[Any] = [name, row.seeds, row.samples if row.samples is not None else "n/a"]
        cells += [f"{fmt(row.best_mean)} ± {fmt(row.best_std)}", median_episodes(row.episodes), ratio, row.reached_naf]
        cells += [f"{domain} {column}" if paper else "", paper[0] if paper else "", paper[1] if paper else "", paper_ratio]
        table.append(cells)
    return markdown_table(header, table)


def table2_section(sets: list[ResultSet], results_dir: str) -> str:
    """
    :param sets: all result sets
    :param results_dir: the results folder
    :return: the section's markdown, one table per acceleration-style set
    """
    lines = [
        "## 2. The paper's Table 2 form: model-based acceleration",
        "",
        "From the `results` records of `acceleration*.json` and `learned_models_*.json` (acceleration.py's aggregate): "
        "per variant, the best evaluation return (mean ± std over seeds of each seed's best) and the real episodes "
        "until the first evaluation within 5% of the seed's own best (real samples, MPC's and iLQG's included, / the "
        "episode length; median over seeds). '/ plain NAF's': that median over plain NAF's in the same set (the "
        "budgets may differ: see 'real samples'). 'reached plain NAF's threshold': seeds whose evaluation came within "
        "5% of plain NAF's mean best, with their median episodes. † : the JSON has no record of this variant; computed "
        "here from its runs folder with the same definitions (rerun the script with `--aggregate-only` to tabulate it).",
        "",
        f"Paper columns: {PAPER_TABLE2_SOURCE} (best test reward of the NAF policy; episodes to reach 5% of the best "
        "value; true dynamics; batch norm on, learning rate 1e-3, exploration size 0.3, per the appendix). The paper's "
        "numbers, as printed:",
        "",
    ]
    paper_rows = [
        [domain] + [f"{best} / {episodes}" for best, episodes in columns.values()] for domain, columns in PAPER_TABLE2.items()
    ]
    lines += [markdown_table(["domain", *PAPER_TABLE2["Reacher"]], paper_rows), ""]
    lines += [
        "The paper's reacher goes from 740 episodes (plain NAF) to 450 with imagination rollouts and 430 with ImR and "
        "MPC-0.5 mixed in; canada2d from 1970 to 570 and 140. Returns are on the paper's own domains and reward scales "
        "and are not comparable in absolute value: compare directions and episode ratios. The paper's results with "
        "learned models (main text, Sec. 5.3) are not in the repository, so the `learned_models_*` tables have no "
        "paper column.",
        "",
    ]
    found = [entry for entry in sets if is_table2_set(entry)]
    for entry in found:
        rows = table2_rows(entry, results_dir)
        env_id = str((entry.data or {}).get("settings", {}).get("env", "?"))
        domain = PAPER_TABLE2_DOMAIN.get(env_id)
        note = f" (paper: {domain})" if domain else " (not in the paper's Table 2)"
        if env_id == "Reacher-v5":
            note = " (paper: Reacher, its 3-DOF random-target reacher; this is Gymnasium's 2-DOF one)"
        lines += [f"### `{entry.tag}`: `{env_id}`{note}", "", table2_markdown(rows), ""]
    if not found:
        lines += ["No acceleration-style result set found.", ""]
    summaries = [entry for entry in sets if entry.tag.startswith("learned_models") and (entry.data or {}).get("speed_up")]
    for summary in summaries:
        assert summary.data is not None
        # the header the JSON names (a JSON without one: learned_models.py's five-column header)
        old_header = ["env", "NAF: median episodes", "ImR (true)", "ImR (TVLG)", "recovered"]
        header = summary.data.get("speed_up_header") or old_header
        samples = summary.data.get("settings", {}).get("samples", "?")
        lines += [
            f"Learned local models (`{summary.tag}.json`, {samples} real samples per run), speed-up over plain NAF in "
            "real episodes to its threshold:",
            "",
        ]
        lines += [markdown_table(header, summary.data["speed_up"]), ""]
    return "\n".join(lines)
