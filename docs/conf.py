"""
Sphinx configuration of the sb3_naf documentation (``make docs``: ``sphinx-build -W --keep-going -b html docs
docs/_build/html``).

The results pages are ``benchmarks/results/`` as ``benchmarks/report.py`` and the benchmark scripts write them: at
each build, :func:`copy_results` copies their Markdown files and plots into ``docs/results/`` (ignored by git), with
``README.md`` as ``results/index.md`` and a hidden table of contents for the result sets it links.
"""

import os
import pathlib
import sys

DOCS = pathlib.Path(__file__).resolve().parent
ROOT = DOCS.parent
RESULTS = ROOT / "benchmarks" / "results"
#: the generated copy of ``benchmarks/results`` (``docs/.gitignore`` keeps it out of git)
RESULTS_COPY = DOCS / "results"

sys.path.insert(0, str(ROOT))
# Importing sb3_naf for autodoc imports torch and MuJoCo; nothing renders, but an env made by a docstring would.
os.environ.setdefault("MUJOCO_GL", "egl")

import sb3_naf  # noqa: E402

project = "sb3_naf"
author = "The sb3_naf authors"
copyright = "2026, The sb3_naf authors (MIT license)"
version = release = sb3_naf.__version__

extensions = ["myst_parser", "sphinx.ext.autodoc"]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]
root_doc = "index"

myst_enable_extensions = ["dollarmath"]
myst_heading_anchors = 3

autodoc_typehints = "description"
autodoc_member_order = "bysource"
autodoc_default_options = {"show-inheritance": True}
autoclass_content = "class"

html_theme = "furo"
html_title = f"sb3_naf {release}"
html_static_path: list[str] = []


def _write_if_changed(path: pathlib.Path, data: bytes) -> None:
    """Write ``data`` to ``path`` unless it already holds it (an unchanged file keeps its time: no rebuild)."""
    if not path.exists() or path.read_bytes() != data:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)


def copy_results(app: object = None, config: object = None) -> None:
    """
    Copy ``benchmarks/results/*.md`` and the plots into ``docs/results/`` (``README.md`` becomes ``index.md``, with a
    hidden table of contents of the result-set pages appended); copies of files that no longer exist are removed.
    """
    wanted: dict[pathlib.Path, bytes] = {}
    pages = sorted(p for p in RESULTS.glob("*.md") if p.name != "README.md")
    for page in pages:
        wanted[RESULTS_COPY / page.name] = page.read_bytes()
    for image in [*RESULTS.glob("*.png"), *RESULTS.glob("domains/*.png")]:
        wanted[RESULTS_COPY / image.relative_to(RESULTS)] = image.read_bytes()
    toctree = "\n\n```{toctree}\n:hidden:\n\n" + "".join(f"{page.stem}\n" for page in pages) + "```\n"
    wanted[RESULTS_COPY / "index.md"] = (RESULTS / "README.md").read_bytes().rstrip(b"\n") + toctree.encode()
    if RESULTS_COPY.exists():
        for path in sorted(RESULTS_COPY.rglob("*"), reverse=True):
            if path.is_file() and path not in wanted:
                path.unlink()
            elif path.is_dir() and not any(path.iterdir()):
                path.rmdir()
    for path, data in wanted.items():
        _write_if_changed(path, data)


def drop_self_annotation(app: object, obj: object, bound_method: bool) -> None:
    """``self: SelfNAF`` (SB3's idiom for chained calls) would be listed as a parameter under "description" typehints."""
    annotations = getattr(obj, "__annotations__", None)
    if isinstance(annotations, dict) and "self" in annotations:
        obj.__annotations__ = {key: value for key, value in annotations.items() if key != "self"}  # type: ignore[attr-defined]


def setup(app: object) -> dict[str, bool]:
    app.connect("config-inited", copy_results)  # type: ignore[attr-defined]
    app.connect("autodoc-before-process-signature", drop_self_annotation)  # type: ignore[attr-defined]
    return {"parallel_read_safe": True}
