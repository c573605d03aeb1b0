"""
Sections 5 and 6 of the results page: how to replicate (the Makefile's recipe, each set's recorded command, commit,
machine and versions), and the result sets found and those missing.
"""

import fnmatch
import os
import re
from typing import Any

from .formatting import code_span, describe, markdown_table, relative
from .readers import ResultSet, is_learning_runs, learning_curves, run_csvs
from .settings import EXPECTED_SETS, ROOT, TABLE1_ALGOS, TABLE1_COMMAND, TABLE1_ENVS


def make_recipe(target: str = "benchmarks") -> list[str]:
    """
    :param target: the Makefile target
    :return: the commands of a Makefile target (``$(PY)`` written as ``python``), empty without a Makefile
    """
    try:
        with open(os.path.join(ROOT, "Makefile")) as file:
            lines = file.read().splitlines()
    except OSError:
        return []
    commands, inside = [], False
    for line in lines:
        if re.match(rf"^{re.escape(target)}\s*:", line):
            inside = True
        elif inside and line.startswith("\t"):
            commands.append(line.strip().replace("$(PY)", "python"))
        elif inside:
            break
    return commands


def meta_of(entry: ResultSet) -> dict[str, Any]:
    """
    :param entry: a result set
    :return: the set's ``meta`` block ({} if none)
    """
    meta = (entry.data or {}).get("meta")
    return meta if isinstance(meta, dict) else {}


def machine_text(meta: dict[str, Any]) -> str:
    """
    :param meta: a result set's meta block
    :return: the recorded machine in one line
    """
    machine = meta.get("machine") or {}
    if not machine:
        return "not recorded"
    parts = [
        str(machine.get("cpu", "?")),
        f"{machine.get('cores', '?')} cores",
        f"torch threads {machine.get('torch_threads', '?')}",
    ]
    parts.append(f"device {machine.get('device', '?')}" + (f" ({machine['gpu']})" if "gpu" in machine else ""))
    if "workers" in machine:
        parts.append(f"{machine['workers']} worker processes")
    return ", ".join(parts)


def versions_text(meta: dict[str, Any]) -> str:
    """
    :param meta: a result set's meta block
    :return: the recorded package versions in one line
    """
    versions = meta.get("versions") or {}
    return ", ".join(f"{k} {v}" for k, v in versions.items()) if versions else "not recorded"


def replicate_section(sets: list[ResultSet]) -> str:
    """
    :param sets: all result sets
    :return: how to replicate: install, make targets, and each set's recorded command, commit, machine, versions
    """
    lines = [
        "## 5. How to replicate",
        "",
        "Install (a fresh clone): `make install` (creates `.venv` with PyTorch's CPU wheel and the package with its "
        'extras), or by hand `pip install torch==2.13.0 && pip install -e ".[plots]"` plus `rliable` for this page. '
        "Then `python benchmarks/report.py` rebuilds this page from `benchmarks/results/`.",
        "",
    ]
    recipe = make_recipe()
    if recipe:
        lines += ["`make benchmarks` runs:", "", "```bash", *recipe, "```", ""]
    lines += ["Each result set's recorded command (run from the repository root), commit, machine and versions:", ""]
    for entry in sets:
        meta = meta_of(entry)
        if not meta:
            continue
        lines += [
            f"**{entry.tag}** (commit {meta.get('git_commit') or 'not recorded'})",
            "",
            "```bash",
            str(meta.get("command", "")),
            "```",
            "",
        ]
        lines += [f"Machine: {machine_text(meta)}. Versions: {versions_text(meta)}.", ""]
    return "\n".join(lines)


def script_of(meta: dict[str, Any]) -> str:
    """
    :param meta: a result set's meta block
    :return: the benchmark script of the recorded command (``benchmarks/learning.py``), or ""
    """
    match = re.search(r"benchmarks/[\w.]+\.py", str(meta.get("command", "")))
    return match.group(0) if match else ""


def expected_runs(entry: ResultSet) -> list[str]:
    """
    :param entry: a result set
    :return: the run CSVs a learning.py set's settings name (envs x algos x seeds) that its runs folder lacks
    """
    settings = (entry.data or {}).get("settings") or {}
    if (
        entry.run_dir is None
        or not all(k in settings for k in ("envs", "algos", "seeds"))
        or not is_learning_runs(entry.run_dir)
    ):
        return []
    names = [
        f"{env.replace('/', '_')}_{algo}_seed{seed}.csv"
        for env in settings["envs"]
        for algo in settings["algos"]
        for seed in settings["seeds"]
    ]
    return [name for name in names if not os.path.exists(os.path.join(entry.run_dir, name))]


def table1_envs(sets: list[ResultSet]) -> set[str]:
    """
    :param sets: all result sets
    :return: the envs with learning.py runs of at least one Table 1 algorithm
    """
    envs = set()
    for entry in sets:
        if is_learning_runs(entry.run_dir):
            envs |= {env for env, algo in learning_curves(entry.run_dir) if algo in TABLE1_ALGOS}  # type: ignore[arg-type]
    return envs


def missing_lines(sets: list[ResultSet]) -> list[str]:
    """
    :param sets: all result sets
    :return: markdown list items: expected sets not found, unreadable JSONs, runs without a JSON, missing runs
    """
    tags = [entry.tag for entry in sets if entry.data is not None]
    items = []
    for pattern, text, command in EXPECTED_SETS:
        if not any(fnmatch.fnmatchcase(tag, pattern) for tag in tags):
            items.append(f"- `{pattern}` ({text}): not found. Command: {code_span(command)}")
    absent_table1 = [env for env in TABLE1_ENVS if env not in table1_envs(sets)]
    if absent_table1:
        envs = ", ".join(f"`{env}`" for env in absent_table1)
        items.append(f"- Table 1 runs on {envs}: not found. Command: {code_span(TABLE1_COMMAND)}")
    for entry in sets:
        if entry.error:
            items.append(f"- `{entry.tag}.json`: unreadable ({entry.error})")
        elif entry.data is None and entry.run_dir is not None:
            count = len(run_csvs(entry.run_dir))
            items.append(
                f"- `{entry.tag}_runs/`: {count} run CSVs but no `{entry.tag}.json` yet (runs in progress or not aggregated)"
            )
        absent = expected_runs(entry)
        if absent:
            shown = ", ".join(f"`{name}`" for name in absent[:6]) + (f" and {len(absent) - 6} more" if len(absent) > 6 else "")
            items.append(
                f"- `{entry.tag}`: {len(absent)} run(s) named in its settings are not in `{entry.tag}_runs/`: {shown}"
            )
    return items


def sets_section(sets: list[ResultSet], results_dir: str, out_dir: str) -> str:
    """
    :param sets: all result sets
    :param results_dir: the results folder
    :param out_dir: the page's folder (for links)
    :return: the table of contents of the result sets found, then what is missing
    """
    rows = []
    for entry in sets:
        meta = meta_of(entry)
        md = os.path.join(results_dir, entry.tag + ".md")
        name = f"[{entry.tag}]({relative(md, out_dir)})" if os.path.exists(md) else entry.tag
        command = code_span(str(meta["command"])) if meta.get("command") else "not recorded"
        rows.append(
            [
                name,
                describe(entry.tag, results_dir),
                script_of(meta),
                command,
                meta.get("git_commit") or "not recorded",
                meta.get("date") or "not recorded",
                ", ".join(entry.files),
            ]
        )
    lines = ["## 6. Result sets", ""]
    if rows:
        lines += [markdown_table(["set", "what it measures", "script", "command", "commit", "date", "files"], rows), ""]
    else:
        lines += ["No result files found.", ""]
    lines += ["The benchmarks' `meta` blocks record no date (hence 'not recorded').", "", "### Missing or incomplete", ""]
    missing = missing_lines(sets)
    lines += missing or ["Nothing: every expected result set is present."]
    return "\n".join(lines) + "\n"
