"""Section 1 of the results page: the paper's Table 1 form (NAF vs DDPG, with TD3 and SAC) from learning.py's runs."""

from dataclasses import dataclass
from typing import Any

from .formatting import code_span, fmt_interval, label, markdown_table, mean_std, median_episodes, order_algos
from .readers import Curve, ResultSet, episode_length, is_learning_runs, learning_curves, paper_domain_names
from .settings import BASELINES, BOOTSTRAP_SEED, PAPER_TABLE1, TABLE1_ALGOS, TABLE1_COMMAND, TABLE1_ENVS
from .stats import best_return, final_return, iqm_interval, load_rliable, steps_to_own_best


@dataclass
class Table1Row:
    """One (result set, env, algorithm) of the Table 1 form."""

    tag: str
    env: str
    algo: str
    curves: list[Curve]
    bests: list[float]
    finals: list[float]
    episodes: list[float]  #: per seed: episodes to within 5% of the seed's own best (steps if the length is unknown)
    length: int | None  #: episode length in env steps
    best_iqm: tuple[float, float, float] | None
    final_iqm: tuple[float, float, float] | None


def table1_row(tag: str, env_id: str, algo: str, curves: list[Curve], reps: int) -> Table1Row:
    """
    :param tag: the result set
    :param env_id: the env
    :param algo: the algorithm
    :param curves: one curve per seed
    :param reps: bootstrap replications of the IQM intervals
    :return: the row's statistics
    """
    length = episode_length(env_id)
    bests = [best_return(c) for c in curves]
    finals = [final_return(c) for c in curves]
    steps = [steps_to_own_best(c) for c in curves]
    episodes = [s / length if length else s for s in steps]
    return Table1Row(
        tag, env_id, algo, curves, bests, finals, episodes, length, iqm_interval(bests, reps), iqm_interval(finals, reps)
    )


def budget(curves: list[Curve]) -> str:
    """
    :param curves: one curve per seed
    :return: the env steps of the runs' last evaluations ("30000", or "28000-30000" when they differ)
    """
    ends = sorted({int(c.steps[-1]) for c in curves if len(c.steps)})
    if not ends:
        return "n/a"
    return str(ends[0]) if len(ends) == 1 else f"{ends[0]}-{ends[-1]}"


def table1_rows(sets: list[ResultSet], reps: int, with_baselines: bool) -> list[Table1Row]:
    """
    :param sets: all result sets
    :param reps: bootstrap replications
    :param with_baselines: True: the sets with a DDPG / TD3 / SAC run (Table 1 proper); False: the other learning.py
        sets (ablations in the same form)
    :return: one row per (set, env, algorithm), sets and envs sorted, algorithms in Table 1 order
    """
    rows = []
    for entry in sets:
        if not is_learning_runs(entry.run_dir):
            continue
        curves = learning_curves(entry.run_dir)  # type: ignore[arg-type]
        if any(algo in BASELINES for _, algo in curves) != with_baselines:
            continue
        for env_id in sorted({env for env, _ in curves}):
            for algo in order_algos(a for e, a in curves if e == env_id):
                rows.append(table1_row(entry.tag, env_id, algo, curves[(env_id, algo)], reps))
    return rows


def table1_markdown(rows: list[Table1Row]) -> str:
    """
    :param rows: the Table 1 rows
    :return: the Table 1 form of ``rows`` as a markdown table, with the paper's numbers where the repo has them
    """
    header = ["set", "env", "paper domain", "algo", "seeds", "budget (env steps)", "best return", "best IQM [95% CI]"]
    header += ["final return", "final IQM [95% CI]", "episodes to 5% of own best: median (per seed)", "diverged seeds"]
    show_paper = bool(PAPER_TABLE1)
    if show_paper:
        header += ["paper best", "paper episodes"]
    table = []
    for row in rows:
        domain = paper_domain_names().get(row.env, "")
        cells: list[Any] = [row.tag, f"`{row.env}`", domain, label(row.algo), len(row.curves), budget(row.curves)]
        cells += [mean_std(row.bests), fmt_interval(row.best_iqm), mean_std(row.finals), fmt_interval(row.final_iqm)]
        episodes = median_episodes(row.episodes)
        cells += [episodes if row.length else f"{episodes} env steps", sum(c.diverged for c in row.curves)]
        if show_paper:
            paper = PAPER_TABLE1.get(domain, {}).get(row.algo)
            cells += list(paper) if paper else ["", ""]
        table.append(cells)
    return markdown_table(header, table)


def table1_section(sets: list[ResultSet], reps: int) -> tuple[str, list[Table1Row]]:
    """
    :param sets: all result sets
    :param reps: bootstrap replications
    :return: the section's markdown and its Table 1 rows (for the combined plots)
    """
    rows = table1_rows(sets, reps, with_baselines=True)
    others = table1_rows(sets, reps, with_baselines=False)
    _, _, rliable_error = load_rliable()
    seeds = sorted({len(r.curves) for r in rows + others})
    lines = [
        "## 1. The paper's Table 1 form: NAF vs DDPG, with TD3 and SAC",
        "",
        "From learning.py's run CSVs (`<set>_runs/`, one per env, algorithm and seed). Per seed: the best and the final "
        "(last) deterministic evaluation return, and the episodes until the first evaluation within 5% of that seed's "
        "own best (env steps / the env spec's `max_episode_steps`; the resolution is the evaluation interval). "
        "'best return' and 'final return': mean ± std over seeds. IQM: interquartile mean across seeds with a "
        f"stratified-bootstrap 95% confidence interval (`rliable.library.get_interval_estimates` with "
        f"`rliable.metrics.aggregate_iqm`, percentile method, {reps} replications, seed {BOOTSTRAP_SEED} for each "
        "interval).",
        "",
    ]
    if seeds and seeds[0] < 4:
        lines += [
            f"Small-sample IQM: these sets have {', '.join(map(str, seeds))} seeds per row. With fewer than 4 seeds the "
            "25% trimming removes no run (it cuts int(0.25 n) from each end), so the IQM equals the mean, and the "
            "bootstrap interval over 3 seeds cannot leave the range of the seeds' values: read it as a spread, not a "
            "population interval.",
            "",
        ]
    if rliable_error:
        lines += [f"**IQM and intervals not computed**: rliable cannot be imported ({rliable_error}).", ""]
    lines += [
        "The main paper's Table 1 numbers are not in the repository (`shared/paper/` holds the appendix only, whose "
        "Table 1 lists the domains), so no paper column is shown; the paper's returns are on its own domains' reward "
        "scales in any case (see the differences, section 4).",
        "",
    ]
    lines += [table1_markdown(rows) if rows else "No learning.py runs with a DDPG, TD3 or SAC baseline found.", ""]
    missing = [
        (env, algo) for env in TABLE1_ENVS for algo in TABLE1_ALGOS if not any(r.env == env and r.algo == algo for r in rows)
    ]
    if missing:
        by_env = {env: [label(a) for e, a in missing if e == env] for env in dict.fromkeys(e for e, _ in missing)}
        lines += [
            "Not run yet for the paper's domains: "
            + "; ".join(f"`{env}` ({', '.join(algos)})" for env, algos in by_env.items())
            + f". Command: {code_span(TABLE1_COMMAND)} (any `--tag`; the page reads every learning.py runs folder).",
            "",
        ]
    if others:
        lines += [
            "### Other learning-curve sets in the same form (NAF variants, no baseline)",
            "",
            table1_markdown(others),
            "",
        ]
    return "\n".join(lines), rows
