"""Log rotation and parts: one run into a sequence of self-contained MCAP files, never over a log.

``RotatingLog`` writes ``PATH`` as ``{stem}.{NNNN}{suffix}`` parts and starts a
new part when the current one exceeds ``max_bytes`` or spans ``max_seconds``
of log (sim) time. Every part is a complete log of the contract on its own
(patrol.log.writer: the ``patrol.scenario`` metadata, every schema and
channel it uses, summary and index), plus a ``patrol.part`` metadata record
(``index``, ``run``), so any part opens in Foxglove or ``patrol report``
without the others. With neither limit it writes ``PATH`` itself.

A log that exists is never opened for writing (every file is created exclusively): a
recorder restarted with the same ``--log`` (after a crash, by systemd) writes the next
free part beside it (``next_part``: after every part there is), so the crashed run's
file stays for ``patrol log recover``, and the restarted one is a part of the same run.
Refusing to start instead would leave the run unrecorded until someone came. After a
write failed (a full disk), ``abandon`` closes the part as a valid log of what it holds
and ``reopen`` starts the next free part.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import msgspec

from patrol.errors import UserError
from patrol.log.writer import LogWriter

PART_METADATA = "patrol.part"


def part_path(path: Path, index: int) -> Path:
    return path.with_name(f"{path.stem}.{index:04d}{path.suffix}")


def next_part(path: Path) -> int:
    """The index of the first part of `path` after every part there is (1 when only `path`
    itself, or nothing, is there: part 0 is `path`'s own)."""
    pattern = re.compile(rf"^{re.escape(path.stem)}\.(\d{{4}}){re.escape(path.suffix)}$")
    try:
        names = os.listdir(path.parent)
    except OSError:
        return 1
    found = [int(m.group(1)) for n in names if (m := pattern.match(n))]
    return max(found, default=0) + 1


def fresh_path(path: Path) -> Path:
    """`path` if nothing is there, else its next free part (nothing is overwritten)."""
    return path if not path.exists() else part_path(path, next_part(path))


def check_writable(path: Path, flag: str = "--log") -> None:
    """UserError (one line) unless a log can be written at `path`: not a directory, its
    folder made or there, and a file can be created in it."""
    if path.is_dir():
        raise UserError(f"{flag} {path}: is a directory; give a file, e.g. {path}/run.mcap")
    folder = path.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{flag} {path}: cannot make {folder}: {exc.strerror}") from None
    probe = folder / f".{path.name}.{os.getpid()}.probe"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except OSError as exc:
        raise UserError(f"{flag} {path}: cannot write in {folder}: {exc.strerror}") from None
    os.close(fd)
    os.unlink(probe)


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
        self._index = 0 if self.rotating and next_part(self.path) == 1 else None
        self.restarted = self.path.exists() or next_part(self.path) > 1
        self._log = self._open()

    def _open(self) -> LogWriter:
        """The next part: `path` itself when it is free and the log does not rotate, else
        the next free part (module docstring)."""
        if not self.parts and not self.rotating and not self.restarted:
            path, index = self.path, None
        else:
            index = self._index if self._index is not None else next_part(self.path)
            self._index = None
            path = part_path(self.path, index)
        log = LogWriter(path, self._scenario, exclusive=True)
        self.parts.append(path)
        if index is not None:
            log.metadata(PART_METADATA, {"index": str(index), "run": self.run})
        self._start = None
        return log

    @property
    def current(self) -> Path:
        return self.parts[-1]

    @property
    def count(self) -> int:
        return self._done + self._log.count

    def write(self, key: str, msg: msgspec.Struct, stamp: float | None = None) -> None:
        """Log `msg` (OSError when the file cannot be written: ``abandon``, then ``reopen``)."""
        t = stamp if stamp is not None else float(getattr(msg, "stamp", 0.0))
        if self.rotating and self._log.count:
            full = self.max_bytes is not None and self._log.size() >= self.max_bytes
            assert self._start is not None
            late = self.max_seconds is not None and t - self._start >= self.max_seconds
            if full or late:
                self._done += self._log.count
                old, self._log = self._log, self._open()
                old.close()
        if self._start is None:
            self._start = t
        self._log.write(key, msg, stamp=t)

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._log.metadata(name, data)

    def flush(self) -> None:
        self._log.flush()

    def abandon(self) -> bool:
        """Close the current part as a valid log of what it holds, after a failed write
        (LogWriter.abandon); False if even its short end could not be written."""
        return self._log.abandon()

    def reopen(self) -> Path:
        """Start the next free part after ``abandon`` (OSError if it cannot be made)."""
        self._done += self._log.count
        self._log = self._open()
        return self.current

    def close(self) -> None:
        self._log.close()


__all__ = [
    "PART_METADATA",
    "RotatingLog",
    "check_writable",
    "fresh_path",
    "next_part",
    "part_path",
]
