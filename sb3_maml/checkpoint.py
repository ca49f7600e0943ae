"""Checking an SB3 zip before anything is unpickled from it: that it exists, is a whole zip, and holds
SB3's ``data``; and reading that ``data`` as plain JSON. ``MAML.load``, ``MAML.load_untrusted`` and the
evaluation CLI all check through here, so their errors name the file and say what is wrong with it."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any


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
