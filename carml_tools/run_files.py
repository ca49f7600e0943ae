"""Reading a run's files: rl_zoo3's ``config.yml`` and ``args.yml`` without yaml's unsafe loader (the
evaluation and the RL² trial evaluation both take a run's settings from them), and the curve CSVs that
``make ship`` and the benchmark parts carry."""

from __future__ import annotations

import csv
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def load_run_yaml(path: Path) -> dict[str, Any]:
    """Read an rl_zoo3 config/args file (it writes OrderedDicts) without yaml's unsafe loader."""
    import yaml

    class _Loader(yaml.SafeLoader):
        pass

    def ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> dict[str, Any]:
        (pairs,) = loader.construct_sequence(node, deep=True)
        return dict(pairs)

    _Loader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", ordered_dict)
    with path.open() as f:
        return yaml.load(f, Loader=_Loader) or {}  # noqa: S506 (SafeLoader subclass)


def run_config(model_path: str | Path, env_id: str) -> dict[str, Any]:
    """rl_zoo3's ``config.yml`` of the run next to ``model_path`` ({} when there is none)."""
    path = Path(model_path).parent / env_id / "config.yml"
    return load_run_yaml(path) if path.is_file() else {}


def read_number_csv(
    path: Path, header_ok: Callable[[tuple[str, ...]], bool], n_columns: int, kind: str, expected: str
) -> tuple[tuple[str, ...], np.ndarray]:
    """(header, rows as float64 [N, n_columns]) of a curve CSV, N >= 1; a ValueError naming the file and
    what is wrong (``kind``: what the file should be; ``expected``: its header) for anything else."""
    try:
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not a {kind} (not text: {err})") from err
    if not rows or not header_ok(tuple(rows[0])):
        raise ValueError(f"{path}: not a {kind} (its header must be {expected})")
    if len(rows) < 2 or any(len(row) != n_columns for row in rows[1:]):
        raise ValueError(f"{path}: a {kind} needs at least one row of {n_columns} numbers")
    try:
        return tuple(rows[0]), np.array(rows[1:], dtype=np.float64)
    except ValueError as err:
        raise ValueError(f"{path}: a {kind}'s rows must be numbers ({err})") from err
