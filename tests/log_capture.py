"""The one logger capture of the tests: every row an SB3 logger dumps, kept as a dict."""

from __future__ import annotations

from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.logger import KVWriter, Logger


class LogRows(KVWriter):
    """An SB3 logger output keeping each dumped row (``rows[i]``: the i-th dump's key/values)."""

    def __init__(self) -> None:
        self.rows: list[dict[str, Any]] = []

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, Any], step: int = 0) -> None:
        self.rows.append(dict(key_values))

    def close(self) -> None:
        pass


def capture_logs(model: BaseAlgorithm) -> LogRows:
    """Route ``model``'s logger to a fresh ``LogRows`` (nothing written to disk) and return it."""
    rows = LogRows()
    model.set_logger(Logger(folder=None, output_formats=[rows]))
    return rows
