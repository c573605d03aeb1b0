"""Reading the result files: the result sets of a results folder (JSONs, CSVs, runs folders) and evaluation curves."""

import csv
import functools
import glob
import json
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class ResultSet:
    """One result set: the files that share a tag (``<tag>.json``, ``.csv``, ``.md``, ``.png``, ``<tag>_runs/``)."""

    tag: str
    data: dict[str, Any] | None = None  #: the parsed JSON, None if absent or unreadable
    error: str | None = None  #: why the JSON could not be read
    files: list[str] = field(default_factory=list)  #: names of the files present (sorted)
    run_dir: str | None = None  #: the runs folder, if present


def load_json(path: str) -> tuple[dict[str, Any] | None, str | None]:
    """
    :param path: a JSON file (the benchmarks write NaN as ``NaN``, which ``json`` reads)
    :return: (the object, None), or (None, why it could not be read)
    """
    try:
        with open(path) as file:
            data = json.load(file)
    except (OSError, ValueError) as error:
        return None, f"{type(error).__name__}: {error}"
    if not isinstance(data, dict):
        return None, "not a JSON object"
    return data, None


def find_result_sets(results_dir: str, exclude: Sequence[str] = ()) -> list[ResultSet]:
    """
    :param results_dir: the results folder
    :param exclude: file names to ignore (the page itself, its plots)
    :return: one ResultSet per tag found (a JSON, a markdown table or a runs folder), sorted by tag
    """
    sets: dict[str, ResultSet] = {}
    for name in sorted(os.listdir(results_dir)) if os.path.isdir(results_dir) else []:
        path = os.path.join(results_dir, name)
        if name in exclude or name.startswith(".") or name.startswith("report_"):
            continue
        if os.path.isdir(path) and name.endswith("_runs"):
            entry = sets.setdefault(name[: -len("_runs")], ResultSet(name[: -len("_runs")]))
            entry.run_dir = path
            entry.files.append(name + "/")
        elif os.path.isfile(path) and os.path.splitext(name)[1] in (".json", ".csv", ".md", ".png"):
            stem, ext = os.path.splitext(name)
            if ext == ".md" and stem.upper() == "README":
                continue
            entry = sets.setdefault(stem, ResultSet(stem))
            entry.files.append(name)
            if ext == ".json":
                entry.data, entry.error = load_json(path)
    return [sets[tag] for tag in sorted(sets)]


def read_csv(path: str) -> list[dict[str, str]] | None:
    """
    :param path: a CSV file
    :return: the rows of a CSV file as dicts, or None if it cannot be read
    """
    try:
        with open(path, newline="") as file:
            return list(csv.DictReader(file))
    except (OSError, csv.Error, UnicodeDecodeError):
        return None


def to_float(value: Any) -> float:
    """
    :param value: a cell or JSON value
    :return: ``value`` as a float, NaN where it is not a number (empty cells, None)
    """
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


@dataclass
class Curve:
    """One seed's evaluation curve."""

    seed: int
    steps: np.ndarray  #: env steps (or real samples) at each evaluation, increasing
    returns: np.ndarray  #: mean evaluation return at each evaluation (NaN after a divergence)
    diverged: bool = False


LEARNING_COLUMNS = ("env", "algo", "seed", "timesteps", "mean_return")
ACCELERATION_COLUMNS = ("samples", "eval_mean")


def run_csvs(run_dir: str) -> list[str]:
    """
    :param run_dir: a runs folder
    :return: the CSV files of a runs folder, sorted
    """
    return sorted(glob.glob(os.path.join(glob.escape(run_dir), "*.csv")))


def is_learning_runs(run_dir: str | None) -> bool:
    """
    :param run_dir: a runs folder, or None
    :return: whether the runs folder holds learning.py runs (columns env, algo, seed, timesteps, mean_return)
    """
    if run_dir is None:
        return False
    for path in run_csvs(run_dir):
        rows = read_csv(path)
        if rows:
            return all(column in rows[0] for column in LEARNING_COLUMNS)
    return False


def learning_curves(run_dir: str) -> dict[tuple[str, str], list[Curve]]:
    """
    :param run_dir: a learning.py runs folder (one CSV per env, algo and seed)
    :return: (env, algo) -> one Curve per seed, sorted by seed
    """
    grouped: dict[tuple[str, str, int], list[dict[str, str]]] = {}
    for path in run_csvs(run_dir):
        for row in read_csv(path) or []:
            if not all(row.get(column) not in (None, "") for column in LEARNING_COLUMNS):
                continue
            grouped.setdefault((row["env"], row["algo"], int(row["seed"])), []).append(row)
    curves: dict[tuple[str, str], list[Curve]] = {}
    for (env_id, algo, seed), rows in sorted(grouped.items()):
        rows.sort(key=lambda r: int(r["timesteps"]))
        curve = Curve(
            seed,
            np.array([int(r["timesteps"]) for r in rows]),
            np.array([to_float(r["mean_return"]) for r in rows]),
            any(r.get("diverged") == "True" for r in rows),
        )
        curves.setdefault((env_id, algo), []).append(curve)
    return curves


def acceleration_curves(run_dir: str, env_id: str) -> dict[str, list[Curve]]:
    """
    :param run_dir: an acceleration.py / learned_models.py runs folder (``<env>_<variant>_seed<n>.csv``)
    :param env_id: the env whose runs to read
    :return: variant -> one Curve per seed (real samples, evaluation returns), sorted by seed
    """
    pattern = re.compile(re.escape(env_id.replace("/", "_")) + r"_(.+)_seed(\d+)\.csv$")
    found: dict[str, list[Curve]] = {}
    for path in run_csvs(run_dir):
        match = pattern.match(os.path.basename(path))
        rows = read_csv(path) if match else None
        if not match or not rows or not all(column in rows[0] for column in ACCELERATION_COLUMNS):
            continue
        curve = Curve(
            int(match.group(2)),
            np.array([to_float(r["samples"]) for r in rows]),
            np.array([to_float(r["eval_mean"]) for r in rows]),
        )
        found.setdefault(match.group(1), []).append(curve)
    return {variant: sorted(curves, key=lambda c: c.seed) for variant, curves in sorted(found.items())}


@functools.cache
def episode_length(env_id: str) -> int | None:
    """
    :param env_id: a Gymnasium env id (``sb3_naf/`` ids are registered by importing sb3_naf)
    :return: the env spec's ``max_episode_steps``, None if the env or its spec is unknown
    """
    try:
        import gymnasium

        import sb3_naf  # noqa: F401  (registers the sb3_naf/ envs)

        steps = gymnasium.spec(env_id).max_episode_steps
    except Exception:  # an unknown env id, a missing dependency: the table says "n/a"
        return None
    return int(steps) if steps else None


@functools.cache
def paper_domain_names() -> dict[str, str]:
    """:return: env id -> the paper's domain name (``sb3_naf.envs.PAPER_DOMAINS`` inverted; empty if unavailable)"""
    try:
        from sb3_naf.envs import PAPER_DOMAINS
    except Exception:
        return {}
    return {env_id: name for name, env_id in PAPER_DOMAINS.items()}
