"""
The documentation site (``docs/``): every ```python block of its pages runs, as the README's do, and the site builds.

The blocks run with ``tests/test_readme.py``'s helpers: one test per block (its id names the page and the block's
heading), each on its own in a temporary working directory, with every budget divided by
:data:`test_readme.SHRINK`. The build is ``make docs``'s command (``sphinx-build -W --keep-going``: every warning, a
broken reference or a docstring autodoc cannot parse, fails it) into a temporary folder.
"""

import importlib.util
import pathlib
import re
import subprocess
import sys

import pytest
from test_readme import ROOT, Block, block_ids, python_blocks, run_block

DOCS = ROOT / "docs"


def docs_pages() -> list[pathlib.Path]:
    """The hand-written pages: ``docs/results/`` is the build's copy of ``benchmarks/results/``, ``_build`` its output."""
    return sorted(path for path in DOCS.rglob("*.md") if not path.relative_to(DOCS).parts[0].startswith(("_", "results")))


def page_blocks() -> list[tuple[pathlib.Path, Block]]:
    """Every ```python block of the pages, with the page it is on."""
    return [(page, block) for page in docs_pages() for block in python_blocks(page.read_text(encoding="utf-8"))]


BLOCKS = page_blocks()


def ids(blocks: list[tuple[pathlib.Path, Block]]) -> list[str]:
    """``guide-quickstart-the-literal-form``: the page and the block's heading."""
    out = []
    for page in docs_pages():
        on_page = [block for path, block in blocks if path == page]
        prefix = "-".join(page.relative_to(DOCS).with_suffix("").parts)
        out += [f"{prefix}-{block_id}" for block_id in block_ids(on_page)]
    return out


def test_every_python_block_is_collected():
    pages = docs_pages()
    assert {"index.md", "guide/quickstart.md", "modules/naf.md"} <= {str(p.relative_to(DOCS)) for p in pages}
    fences = sum(len(re.findall(r"^```python\s*$", p.read_text(encoding="utf-8"), flags=re.MULTILINE)) for p in pages)
    assert len(BLOCKS) == fences > 0
    assert len(set(ids(BLOCKS))) == len(BLOCKS)


@pytest.mark.parametrize("page, block", BLOCKS, ids=ids(BLOCKS))
def test_docs_block_runs(page, block, tmp_path, monkeypatch):
    run_block(block, page, monkeypatch, tmp_path)


def test_docs_build_without_warnings(tmp_path):
    """``make docs`` in a temporary folder: Sphinx with warnings as errors."""
    missing = [name for name in ("sphinx", "myst_parser", "furo") if importlib.util.find_spec(name) is None]
    assert not missing, f"the docs build needs the docs extra: pip install -e '.[docs]' (missing: {missing})"
    command = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html"]
    command += ["-d", str(tmp_path / "doctrees"), str(DOCS), str(tmp_path / "html")]
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, f"sphinx-build failed:\n{result.stdout}\n{result.stderr}"
    html = tmp_path / "html"
    for page in ["index", "guide/model_based", "modules/naf", "results/index", "misc/differences", "misc/changelog"]:
        assert (html / f"{page}.html").is_file(), page
    # the results page is benchmarks/results/README.md with its plots, and every result set it links has its page
    results = (html / "results" / "index.html").read_text(encoding="utf-8")
    for name in re.findall(r"\]\(([\w.-]+)\.md\)", (ROOT / "benchmarks" / "results" / "README.md").read_text("utf-8")):
        assert (html / "results" / f"{name}.html").is_file(), name
    assert results.count("<img") >= len(list((ROOT / "benchmarks" / "results").glob("*.png"))) > 0
    differences = (html / "misc" / "differences.html").read_text(encoding="utf-8")
    assert differences.count("<li>") >= 10  # the numbered list, included from the results page
