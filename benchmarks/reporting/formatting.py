"""Formatting: numbers and intervals as cells, markdown tables, code spans, display names, links, descriptions."""

import fnmatch
import math
import os
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from .settings import EXPECTED_SETS, EXTRA_DESCRIPTIONS, TABLE1_ALGOS


def fmt(value: float | None, digits: int = 2) -> str:
    """
    :param value: a number
    :param digits: decimals
    :return: ``value`` with ``digits`` decimals, "n/a" for None / NaN (no negative zero)
    """
    if value is None or not math.isfinite(value):
        return "n/a"
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text


def fmt_episodes(value: float) -> str:
    """
    :param value: episodes (or steps)
    :return: an episode count: an integer where it is one, else one decimal; "n/a" for NaN
    """
    if not math.isfinite(value):
        return "n/a"
    return f"{value:.0f}" if float(value).is_integer() else f"{value:.1f}"


def mean_std(values: Sequence[float]) -> str:
    """
    :param values: one value per seed
    :return: "mean ± std" over the finite values (population std, as the benchmark scripts report)
    """
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return "n/a"
    return f"{fmt(float(np.mean(finite)))} ± {fmt(float(np.std(finite)))}"


def fmt_interval(interval: tuple[float, float, float] | None) -> str:
    """
    :param interval: (IQM, lower, upper) or None
    :return: "IQM [lower, upper]" or "n/a"
    """
    if interval is None:
        return "n/a"
    return f"{fmt(interval[0])} [{fmt(interval[1])}, {fmt(interval[2])}]"


def median_episodes(episodes: Sequence[float]) -> str:
    """
    :param episodes: one entry per seed (NaN: not reached)
    :return: "median (per seed: a, b, c)" of the episodes to within 5% of each seed's best
    """
    finite = [e for e in episodes if math.isfinite(e)]
    if not finite:
        return "n/a"
    return f"{fmt_episodes(float(np.median(finite)))} ({', '.join(fmt_episodes(e) for e in episodes)})"


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """
    :param header: the column names
    :param rows: the rows, one value per column
    :return: a GitHub markdown table (``|`` in cells escaped)
    """

    def cell(value: Any) -> str:
        """
        :param value: a cell
        :return: the escaped cell
        """
        return str(value).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(cell(h) for h in header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def code_span(text: str) -> str:
    """
    :param text: the text
    :return: ``text`` as inline code, also when it contains backticks
    """
    fence = "``" if "`" in text else "`"
    return f"{fence} {text} {fence}" if fence == "``" else f"`{text}`"


def label(algo: str) -> str:
    """
    :param algo: an algorithm or variant name
    :return: the display name of an algorithm or variant (``naf_shared`` -> ``NAF SHARED``)
    """
    return algo.upper().replace("_", " ")


def relative(path: str, start: str) -> str:
    """
    :param path: a file or folder
    :param start: the folder the link is relative to
    :return: ``path`` relative to the folder ``start``, with forward slashes (for markdown links)
    """
    return os.path.relpath(path, start).replace(os.sep, "/")


def describe(tag: str, results_dir: str) -> str:
    """
    :param tag: a result set's tag
    :param results_dir: the results folder (for the markdown heading of an unknown set)
    :return: what the set measures: the known description, else the first heading of ``<tag>.md``
    """
    for pattern, text, *_ in (*EXPECTED_SETS, *EXTRA_DESCRIPTIONS):
        if fnmatch.fnmatchcase(tag, pattern):
            return text
    try:
        with open(os.path.join(results_dir, tag + ".md")) as file:
            first = file.readline().strip()
    except OSError:
        return ""
    return first.lstrip("#").strip()


def order_algos(algos: Iterable[str]) -> list[str]:
    """
    :param algos: algorithm names (repeats allowed)
    :return: the Table 1 algorithms first (NAF, DDPG, TD3, SAC), then the others sorted
    """
    seen = set(algos)
    return [a for a in TABLE1_ALGOS if a in seen] + sorted(seen - set(TABLE1_ALGOS))
