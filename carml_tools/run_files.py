"""Reading a run's files: rl_zoo3's ``config.yml`` and ``args.yml`` without yaml's unsafe loader (the
evaluation and the RL² trial evaluation both take a run's settings from them), and the curve CSVs that
``make ship`` and the benchmark parts carry; the env kwargs a run trained with."""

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


def run_env_id(model_path: str | Path) -> str:
    """The CarmlNav id an rl_zoo3 run trained on, from its zip's name (``<env>.zip``): a hidden-task family
    (``carml_envs.FAMILIES``) or, for any other name, ``CarmlNav-v0``."""
    import carml_envs

    stem = Path(model_path).stem
    return stem if stem in carml_envs.FAMILIES else carml_envs.ENV_ID


def saved_env_kwargs(model_path: str | Path) -> dict[str, Any]:
    """The env kwargs an rl_zoo3 run trained with: its family's registered kwargs (``run_env_id``), then
    config.yml's, then args.yml's --env-kwargs (the later win). The families are CarmlNav-v0 with kwargs,
    so these kwargs on CarmlNav-v0 give the run's env."""
    import carml_envs

    env_id = run_env_id(model_path)
    folder = Path(model_path).parent / env_id
    kwargs: dict[str, Any] = dict(carml_envs.FAMILIES[env_id])
    config, args = folder / "config.yml", folder / "args.yml"
    if config.is_file():
        kwargs.update(load_run_yaml(config).get("env_kwargs") or {})
    if args.is_file():
        kwargs.update(load_run_yaml(args).get("env_kwargs") or {})
    return kwargs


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
