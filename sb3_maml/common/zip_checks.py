"""Checking an SB3 zip before anything is unpickled from it: that it exists, is a whole zip, and holds
SB3's ``data``; reading that ``data`` as plain JSON; rebuilding ``policy_kwargs`` from it without
unpickling; and writing a checkpoint atomically. ``MAML.load``, ``MAML.load_untrusted`` and the evaluation
CLI all check through here, so their errors name the file and say what is wrong with it."""

from __future__ import annotations

import ast
import glob
import io
import json
import os
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch as th


def check_checkpoint(path: str | Path) -> Path:
    """The zip at ``path`` (or ``path.zip``, SB3's naming), checked: FileNotFoundError if there is none,
    ValueError if it is corrupt or truncated (CRCs checked) or has no SB3 ``data``."""
    given = Path(path)
    target = given if given.is_file() else given.with_name(given.name + ".zip")
    if not target.is_file():
        raise FileNotFoundError(f"no checkpoint at {path} (nor {given.name}.zip)")
    try:
        with zipfile.ZipFile(target) as archive:
            whole = archive.testzip() is None
            has_data = "data" in archive.namelist()
    except (zipfile.BadZipFile, OSError):
        whole = False
    if not whole:
        raise ValueError(f"{path} is corrupt or truncated: not a readable zip file")
    if not has_data:
        raise ValueError(f"{path} is not an SB3 checkpoint (no data in the zip)")
    return target


def read_checkpoint_data(path: str | Path) -> dict[str, Any]:
    """The checked zip's ``data`` entry parsed as plain JSON (nothing is unpickled)."""
    target = check_checkpoint(path)
    with zipfile.ZipFile(target) as archive:
        try:
            return json.loads(archive.read("data"))
        except ValueError as error:
            raise ValueError(f"{path} is not an SB3 checkpoint (its data is not JSON): {error}") from error


_TMP_SUFFIX = ".tmp"


def atomic_write(target: Path, write: Callable[[io.BufferedWriter], None]) -> None:
    """``write`` a file beside ``target`` and rename it over ``target``, so that an interrupted save (a full
    disk, a killed process) never destroys the previous checkpoint."""
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(target)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.{os.getpid()}.", suffix=_TMP_SUFFIX)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def remove_stale_temporaries(target: Path) -> None:
    """Delete what killed saves of ``target`` left beside it (``.<name>.<pid>.*.tmp``): a save that finishes
    renames its temporary file, so one whose process is gone is an interrupted save. A temporary of a
    process still running (another save of the same path under way) is left alone."""
    prefix = f".{target.name}."
    for stale in target.parent.glob(f"{glob.escape(prefix)}*{_TMP_SUFFIX}"):
        pid = stale.name[len(prefix) :].partition(".")[0]
        if pid.isdigit() and _process_alive(int(pid)):
            continue
        stale.unlink(missing_ok=True)


def _process_alive(pid: int) -> bool:
    if pid == os.getpid():
        return False  # this process saves one file at a time: its own leftovers are stale
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


_NN_ACTIVATIONS = ("ReLU", "Tanh", "ELU", "LeakyReLU", "Sigmoid", "GELU", "SiLU", "Softplus", "Identity")


def literal_policy_kwargs(field: Any) -> dict[str, Any]:
    """``policy_kwargs`` rebuilt from an SB3 zip's readable text of them: Python literals
    (``ast.literal_eval``) and ``torch.nn`` activations by class name; anything else is a ValueError."""
    if field is None:
        return {}
    if not isinstance(field, dict):
        return dict(field)
    kwargs: dict[str, Any] = {}
    for key, text in field.items():
        if key.startswith(":"):
            continue
        if not isinstance(text, str):  # already plain JSON
            kwargs[key] = text
            continue
        name = text.removeprefix("<class '").removesuffix("'>").rpartition(".")[2]
        if text.startswith("<class 'torch.nn.modules.") and name in _NN_ACTIVATIONS:
            kwargs[key] = getattr(th.nn, name)
            continue
        try:
            kwargs[key] = ast.literal_eval(text)
        except (ValueError, SyntaxError) as error:
            raise ValueError(
                f"policy_kwargs[{key!r}] = {text} is not a literal: pass policy_kwargs= to load_untrusted"
            ) from error
    return kwargs
