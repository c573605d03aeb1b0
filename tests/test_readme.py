"""
Documentation that runs, and documentation that says what the code does.

Every ```python block of README.md runs here, one test per block (its id names the block's heading), each on its own
(a fresh namespace) in a temporary working directory, so that a README example cannot break unnoticed. A block that
raises fails its test.

Budgets are shrunk by one mechanism (also stated in the README's Development section and in
``docs/guide/development.md``): every budget is divided by :data:`SHRINK`. Every integer literal >= 1000 in a block
(``total_timesteps``, ``learn(30_000)``, ``precision_start``, ``buffer_size``, ...) is replaced by
``value // SHRINK`` before the block runs, and ``learn()`` without ``total_timesteps`` trains for its default budget
divided by :data:`SHRINK` (this test divides the packaged zoo table and the fallback the same way). Nothing else in a
block changes: episodes, horizons and evaluations run as written. ``tests/test_docs.py`` runs the blocks of the pages
under ``docs/`` with the same helpers (:func:`python_blocks`, :func:`run_block`).
"""

import ast
import importlib.util
import pathlib
import re
from typing import NamedTuple

import pytest
import torch as th

from sb3_naf.common import zoo_defaults
from sb3_naf.common.naf_math import mu_saturation_penalty

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: Every budget of a README block is divided by this (see the module docstring).
SHRINK = 100
#: Integer literals from this size up are budgets.
BUDGET_MIN = 1000


class Block(NamedTuple):
    heading: str
    line: int  # README line of the block's first code line
    code: str


def python_blocks(text: str) -> list[Block]:
    """The ```python blocks of a markdown text with the heading above each (fenced lines are not headings)."""
    blocks: list[Block] = []
    heading, fence, start, lines = "(top)", None, 0, []
    for number, line in enumerate(text.splitlines(), start=1):
        if fence is None:
            match = re.match(r"^(`{3,})\s*(\w*)", line)
            if match:
                fence, language, start, lines = match.group(1), match.group(2), number + 1, []
            elif line.startswith("#"):
                heading = line.lstrip("#").strip()
        elif line.startswith(fence):
            if language == "python":
                blocks.append(Block(heading, start, "\n".join(lines) + "\n"))
            fence = None
        else:
            lines.append(line)
    assert fence is None, f"unclosed code fence opened before line {start}"
    return blocks


def block_ids(blocks: list[Block]) -> list[str]:
    """``quick-start``, ``quick-start-2``, ...: the heading, made a readable test id."""
    ids: list[str] = []
    seen: dict[str, int] = {}
    for block in blocks:
        slug = re.sub(r"[^0-9a-z]+", "-", block.heading.lower()).strip("-")
        seen[slug] = seen.get(slug, 0) + 1
        ids.append(slug if seen[slug] == 1 else f"{slug}-{seen[slug]}")
    return ids


class ShrinkBudgets(ast.NodeTransformer):
    """Replace every integer literal >= :data:`BUDGET_MIN` by ``value // SHRINK``."""

    def visit_Constant(self, node: ast.Constant) -> ast.AST:
        if type(node.value) is int and node.value >= BUDGET_MIN:
            return ast.copy_location(ast.Constant(node.value // SHRINK), node)
        return node


def shrunk(block: Block, path: pathlib.Path = README) -> object:
    """The block compiled with shrunk budgets, with its file's own line numbers in tracebacks."""
    tree = ast.parse(block.code, filename=str(path))
    ast.increment_lineno(tree, block.line - 1)
    tree = ast.fix_missing_locations(ShrinkBudgets().visit(tree))
    return compile(tree, str(path), "exec")


def run_block(block: Block, path: pathlib.Path, monkeypatch: pytest.MonkeyPatch, tmp_path: pathlib.Path) -> None:
    """Run one block on its own (a fresh namespace) in ``tmp_path``, with every budget divided by :data:`SHRINK`."""
    monkeypatch.chdir(tmp_path)
    for env_id, steps in zoo_defaults.NAF_N_TIMESTEPS.items():
        monkeypatch.setitem(zoo_defaults.NAF_N_TIMESTEPS, env_id, steps // SHRINK)
    monkeypatch.setattr(zoo_defaults, "FALLBACK_TOTAL_TIMESTEPS", zoo_defaults.FALLBACK_TOTAL_TIMESTEPS // SHRINK)
    exec(shrunk(block, path), {"__name__": "__readme__"})


BLOCKS = python_blocks(README.read_text(encoding="utf-8"))


def test_every_python_block_is_collected():
    text = README.read_text(encoding="utf-8")
    assert len(BLOCKS) == len(re.findall(r"^```python\s*$", text, flags=re.MULTILINE)) > 0
    assert len(set(block_ids(BLOCKS))) == len(BLOCKS)


def test_shrink_budgets():
    """The mechanism itself: budgets shrink, everything else is left as written."""
    code = "model.learn(total_timesteps=30_000, log_interval=4)\nnoise = f(precision_start=5_000, sigma=0.3, horizon=20)\n"
    tree = ShrinkBudgets().visit(ast.parse(code))
    constants = [node.value for node in ast.walk(tree) if isinstance(node, ast.Constant)]
    assert sorted(constants) == [0.3, 4, 20, 50, 300]


@pytest.mark.parametrize("block", BLOCKS, ids=block_ids(BLOCKS))
def test_readme_block_runs(block, tmp_path, monkeypatch):
    run_block(block, README, monkeypatch, tmp_path)


# --- the mu penalty as documented -----------------------------------------------------------------------------------

#: The formula every doc states, exactly as ``mu_saturation_penalty`` computes it (sum over action dimensions,
#: mean over the batch), in the docs pages' notation and in the docstrings' ASCII one.
MU_PENALTY_DOCS = "mu_penalty_coef · mean over the batch of Σ_i relu(|z_i| − threshold)²"  # noqa: RUF001 (as written)
MU_PENALTY_DOCSTRING = "mu_penalty_coef * mean over the batch of sum_i relu(|z_i| - threshold)^2"


def test_mu_penalty_is_the_documented_formula():
    gen = th.Generator().manual_seed(0)
    z = 4.0 * th.randn(64, 5, generator=gen, dtype=th.float64)  # B x n, part of it beyond the threshold
    threshold = 3.0
    expected = sum(max(abs(z[b, i].item()) - threshold, 0.0) ** 2 for b in range(64) for i in range(5)) / 64
    assert mu_saturation_penalty(z, threshold).item() == pytest.approx(expected, rel=1e-12)
    assert expected > 0


@pytest.mark.parametrize("n_saturated", [1, 2, 6, 8])
def test_mu_penalty_scales_with_the_saturated_dimensions(n_saturated):
    """A per-dimension weight: n identical saturated dimensions give n times the one-dimension penalty, whatever m."""
    one = mu_saturation_penalty(th.tensor([[5.0], [-4.0]]), 3.0)
    many = mu_saturation_penalty(th.tensor([[5.0] * n_saturated + [0.5], [-4.0] * n_saturated + [-2.0]]), 3.0)
    assert one.item() == pytest.approx((2.0**2 + 1.0**2) / 2)
    assert many.item() == pytest.approx(n_saturated * one.item())


@pytest.mark.parametrize(
    "path, formula",
    [
        ("docs/guide/naf.md", MU_PENALTY_DOCS),
        ("docs/modules/naf.md", MU_PENALTY_DOCS),
        ("sb3_naf/naf/naf.py", MU_PENALTY_DOCSTRING),
        ("sb3_naf/common/naf_math.py", MU_PENALTY_DOCSTRING.removeprefix("mu_penalty_coef * ")),
    ],
)
def test_docs_state_the_mu_penalty_formula(path, formula):
    text = " ".join((ROOT / path).read_text(encoding="utf-8").split())  # docstring lines joined
    text = text.replace(' """ ', " ").replace(" # ", " ").replace("\\|", "|")  # (a Markdown table escapes |)
    assert formula in text
    # No doc says "mean" for what is a sum over the action dimensions
    assert "mean(relu(" not in text


# --- no advertised parts that do not exist -------------------------------------------------------------------------
# (what the docs name must exist: benchmark scripts and ``python -m`` entry points)

#: ``benchmarks/<name>.py`` and ``python -m sb3_naf.<module>`` / ``sb3_naf.<module>`` as the docs write them
DOC_REFERENCES = re.compile(r"benchmarks/([a-z_]+)\.py|python -m (sb3_naf(?:\.[a-z_]+)+)")


#: the hand-written docs pages (``docs/results/`` is a copy of ``benchmarks/results/`` made by the docs build)
DOCS_PAGES = sorted(
    str(p.relative_to(ROOT))
    for p in (ROOT / "docs").rglob("*.md")
    if not p.relative_to(ROOT / "docs").parts[0].startswith(("_", "results"))
)


@pytest.mark.parametrize(
    "path", ["README.md", *DOCS_PAGES, *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "sb3_naf").rglob("*.py"))]
)
def test_docs_name_only_scripts_and_modules_that_exist(path):
    """Every benchmark script and ``python -m`` entry point the docs name is in the repository."""
    text = (ROOT / path).read_text(encoding="utf-8")
    missing = []
    for match in DOC_REFERENCES.finditer(text):
        script, module = match.groups()
        if script is not None and not (ROOT / "benchmarks" / f"{script}.py").is_file():
            missing.append(match.group(0))
        if module is not None and importlib.util.find_spec(module) is None:
            missing.append(match.group(0))
    assert not missing, f"{path} names what does not exist: {sorted(set(missing))}"
