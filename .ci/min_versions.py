"""Print pip constraints that pin every dependency of pyproject.toml (and the extras the tests use) to its
declared lower bound: ``make test-min`` installs them to test that the bounds are true."""

from __future__ import annotations

import re
import sys
import tomllib
from pathlib import Path

EXTRAS = ("dev", "zoo", "mujoco", "metaworld")


def lower_bounds(pyproject: Path) -> dict[str, str]:
    """name -> the version after ``>=`` (or ``==``) of each requirement of the project and its EXTRAS."""
    project = tomllib.loads(pyproject.read_text())["project"]
    requirements = list(project["dependencies"])
    for extra in EXTRAS:
        requirements += project["optional-dependencies"][extra]
    bounds: dict[str, str] = {}
    for requirement in requirements:
        match = re.fullmatch(r"([A-Za-z0-9_.-]+)\s*(?:>=|==)\s*([0-9][0-9A-Za-z.]*)", requirement.strip())
        if match:
            bounds[match.group(1).lower().replace("_", "-")] = match.group(2)
    return bounds


if __name__ == "__main__":
    root = Path(__file__).resolve().parents[1]
    for name, version in sorted(lower_bounds(root / "pyproject.toml").items()):
        if name != "torch":  # installed first, from TORCH (the one torch this machine's disk has)
            sys.stdout.write(f"{name}=={version}\n")
