"""Section 3 of the results page: the learning-curve figures (matplotlib) and the benchmark scripts' own figures."""

import glob
import os
import re
import warnings

import numpy as np

from .formatting import describe, label, relative
from .readers import Curve, episode_length
from .table1 import Table1Row


def mean_std_curves(curves: list[Curve]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    :param curves: one curve per seed (evaluations at possibly different steps)
    :return: (steps, mean, std) over the seeds evaluated at each step (the union of the seeds' steps)
    """
    steps = np.array(sorted({int(s) for c in curves for s in c.steps}))
    table = np.full((len(curves), len(steps)), np.nan)
    for i, curve in enumerate(curves):
        table[i, np.searchsorted(steps, curve.steps.astype(int))] = curve.returns
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # columns with no finite value stay NaN
        return steps, np.nanmean(table, axis=0), np.nanstd(table, axis=0)


def plot_env(env_id: str, rows: list[Table1Row], path: str) -> None:
    """
    One figure of an env's learning curves, mean ± std across seeds, one line per (set, algorithm).

    :param env_id: the env
    :param rows: its Table 1 rows
    :param path: the PNG to write
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    several_sets = len({r.tag for r in rows}) > 1
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for row in rows:
        steps, mean, std = mean_std_curves(row.curves)
        name = label(row.algo) + (f" ({row.tag})" if several_sets else "")
        ax.plot(steps, mean, label=f"{name}, {len(row.curves)} seeds")
        ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
    length = episode_length(env_id)
    ax.set_xlabel("env steps" + (f" (episodes of {length} steps)" if length else ""))
    ax.set_ylabel("evaluation return, mean ± std over seeds")
    ax.set_title(env_id)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)


def plot_name(env_id: str) -> str:
    """
    :param env_id: the env
    :return: the file name of the combined plot of ``env_id``
    """
    return "report_" + re.sub(r"[^A-Za-z0-9.-]+", "_", env_id) + ".png"


def plots_section(rows: list[Table1Row], results_dir: str, out_dir: str, make_plots: bool) -> str:
    """
    :param rows: the Table 1 rows (their envs get a combined plot each)
    :param results_dir: the results folder (its PNGs are linked)
    :param out_dir: the page's folder: the combined plots are written there
    :param make_plots: whether to write the combined plots
    :return: the section's markdown
    """
    lines = ["## 3. Learning curves", ""]
    envs = sorted({r.env for r in rows})
    if envs:
        lines += ["Table 1 envs, every algorithm of section 1 in one figure per env (mean ± std across seeds):", ""]
    for env_id in envs:
        path = os.path.join(out_dir, plot_name(env_id))
        if make_plots:
            try:
                plot_env(env_id, [r for r in rows if r.env == env_id], path)
            except ImportError as error:
                lines += [f"- `{env_id}`: no plot, matplotlib missing ({error})"]
                continue
        lines += [f"![{env_id}]({relative(path, out_dir)})", ""] if os.path.exists(path) else [f"- `{env_id}`: no plot", ""]
    pngs = sorted(glob.glob(os.path.join(glob.escape(results_dir), "*.png")))
    pngs = [p for p in pngs if not os.path.basename(p).startswith("report_")]
    if pngs:
        lines += ["The benchmark scripts' own figures:", ""]
    for png in pngs:
        name = os.path.basename(png)
        lines += [
            f"**{name}**: {describe(os.path.splitext(name)[0], results_dir)}",
            "",
            f"![{name}]({relative(png, out_dir)})",
            "",
        ]
    return "\n".join(lines)
