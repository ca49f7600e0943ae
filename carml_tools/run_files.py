"""Reading an rl_zoo3 run's files (``config.yml``, ``args.yml``) without yaml's unsafe loader: the
evaluation and the RL² trial evaluation both take a run's settings from them."""

from __future__ import annotations

from pathlib import Path
from typing import Any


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
