"""Log rotation: one run into a sequence of self-contained MCAP files.

``RotatingLog`` writes ``PATH`` as ``{stem}.{NNNN}{suffix}`` parts and starts a
new part when the current one exceeds ``max_bytes`` or spans ``max_seconds``
of log (sim) time. Every part is a complete log of the contract on its own
(patrol.log.writer: the ``patrol.scenario`` metadata, every schema and
channel it uses, summary and index), plus a ``patrol.part`` metadata record
(``index``, ``run``), so any part opens in Foxglove or ``patrol report``
without the others. With neither limit it writes ``PATH`` itself.
"""

from __future__ import annotations

from pathlib import Path

import msgspec

from patrol.log.writer import LogWriter

PART_METADATA = "patrol.part"


def part_path(path: Path, index: int) -> Path:
    return path.with_name(f"{path.stem}.{index:04d}{path.suffix}")


class RotatingLog:
    def __init__(
        self,
        path: str | Path,
        scenario_json: bytes,
        max_bytes: int | None = None,
        max_seconds: float | None = None,
        run: str = "",
    ) -> None:
        self.path = Path(path)
        self._scenario = scenario_json
        self.max_bytes = max_bytes
        self.max_seconds = max_seconds
        self.run = run
        self.rotating = max_bytes is not None or max_seconds is not None
        self.parts: list[Path] = []
        self._done = 0  # messages in closed parts
        self._start: float | None = None  # log time [s] of the current part's first message
        self._log = self._open()

    def _open(self) -> LogWriter:
        path = part_path(self.path, len(self.parts)) if self.rotating else self.path
        self.parts.append(path)
        log = LogWriter(path, self._scenario)
        if self.rotating:
            log.metadata(PART_METADATA, {"index": str(len(self.parts) - 1), "run": self.run})
        self._start = None
        return log

    @property
    def count(self) -> int:
        return self._done + self._log.count

    def write(self, key: str, msg: msgspec.Struct, stamp: float | None = None) -> None:
        t = stamp if stamp is not None else float(getattr(msg, "stamp", 0.0))
        if self.rotating and self._log.count:
            full = self.max_bytes is not None and self._log.size() >= self.max_bytes
            assert self._start is not None
            late = self.max_seconds is not None and t - self._start >= self.max_seconds
            if full or late:
                self._done += self._log.count
                self._log.close()
                self._log = self._open()
        if self._start is None:
            self._start = t
        self._log.write(key, msg, stamp=t)

    def flush(self) -> None:
        self._log.flush()

    def close(self) -> None:
        self._log.close()


__all__ = ["PART_METADATA", "RotatingLog", "part_path"]
