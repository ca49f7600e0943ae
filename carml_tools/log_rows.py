"""Every row an SB3 logger dumps, kept in memory as a dict: what the tests and the benchmarks read a run's
logged figures from (one capture for both, nothing written to disk)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.logger import KVWriter, Logger


class LogRows(KVWriter):
    """An SB3 logger output keeping each dumped row (``rows[i]``: the i-th dump's key/values), with the
    ``clock``'s reading as ``seconds`` when one is given (a curve against wall time)."""

    def __init__(self, clock: Callable[[], float] | None = None) -> None:
        self.rows: list[dict[str, Any]] = []
        self.clock = clock

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, Any], step: int = 0) -> None:
        row = dict(key_values)
        if self.clock is not None:
            row["seconds"] = self.clock()
        self.rows.append(row)

    def close(self) -> None:
        pass


def capture_logs(model: BaseAlgorithm, clock: Callable[[], float] | None = None) -> LogRows:
    """Route ``model``'s logger to a fresh ``LogRows`` (nothing written to disk) and return it."""
    rows = LogRows(clock)
    model.set_logger(Logger(folder=None, output_formats=[rows]))
    return rows
