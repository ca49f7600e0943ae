"""The declared dependency ranges are the tested ones: ``make test-min`` pins every lower bound that
pyproject.toml declares (``.ci/min_versions.py``) for the extras the suite needs."""

from __future__ import annotations

import importlib.util
import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _min_versions():
    spec = importlib.util.spec_from_file_location("min_versions", ROOT / ".ci" / "min_versions.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_declared_lower_bound_is_pinned_for_make_test_min():
    module = _min_versions()
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    requirements = list(project["dependencies"])
    for extra in module.EXTRAS:
        requirements += project["optional-dependencies"][extra]
    bounds = module.lower_bounds(ROOT / "pyproject.toml")
    for requirement in requirements:
        name = re.match(r"[A-Za-z0-9_.-]+", requirement).group(0).lower().replace("_", "-")
        if any(op in requirement for op in (">", "=", "<", "~")):  # a versioned requirement
            assert name in bounds, f"{requirement} has no lower bound make test-min can pin"
            assert re.search(rf"(>=|==)\s*{re.escape(bounds[name])}\b", requirement), requirement
    assert bounds["torch"] == "2.13" and bounds["stable-baselines3"] == "2.8"


def test_make_test_min_installs_the_extras_that_are_pinned():
    makefile = (ROOT / "Makefile").read_text()
    (line,) = [x for x in makefile.splitlines() if "VENV_MIN)/bin/python -m pip install -e" in x]
    extras = re.search(r'"\.\[([a-z,]+)\]"', line).group(1).split(",")
    assert extras == list(_min_versions().EXTRAS)
    assert tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["requires-python"] == ">=3.11"
