"""Sphinx configuration: MyST Markdown pages (SB3's toolchain since 2026), autodoc of the real docstrings,
the furo theme. Builds offline: no intersphinx, no remote images. `make doc` builds it with warnings as
errors."""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

project = "CARML"
author = "the CARML team"
copyright = "2026, the CARML team"
# The version is sb3_maml.__version__ (pyproject.toml reads it from there), read without importing torch.
_init = (ROOT / "sb3_maml" / "__init__.py").read_text()
release = re.search(r'^__version__ = "([^"]+)"', _init, re.M).group(1)
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
]
source_suffix = {".md": "markdown"}
myst_enable_extensions = ["colon_fence", "deflist"]
myst_heading_anchors = 3
# The generated evaluation tables are included by the results page; the CSVs and reference logs are data.
exclude_patterns = ["_build", "evaluation*.md"]

autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": True}
napoleon_google_docstring = False
nitpicky = False

html_theme = "furo"
html_title = "CARML"
html_static_path: list[str] = []
# gymnasium's own docstrings (inherited by the envs' reset/step) are Markdown, not reStructuredText.
autodoc_inherit_docstrings = False


def _gymnasium_markdown(app, what, name, obj, options, lines: list[str]) -> None:
    """An env docstring in gymnasium's style (``## Section`` headings, Markdown tables) as reStructuredText:
    the headings become rubrics and the tables literal blocks, so the page shows them as written."""
    if not any(line.startswith("## ") for line in lines):
        return
    out: list[str] = []
    in_table = False
    for line in lines:
        if line.startswith("## "):
            out += [f".. rubric:: {line[3:]}", ""]
            continue
        if line.startswith("|"):
            if not in_table:
                out += ["::", ""]
                in_table = True
            out.append("    " + line)
            continue
        if in_table:
            out.append("")
            in_table = False
        out.append(line)
    lines[:] = out


def setup(app) -> None:
    app.connect("autodoc-process-docstring", _gymnasium_markdown)
