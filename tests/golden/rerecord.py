"""Re-record the golden logs: ``python -m tests.golden.rerecord`` (from the project root).

Run it when the cores' behaviour changes on purpose, look at what it prints
(and at ``patrol report`` of the new logs), then commit tests/golden/*.mcap.
Each log is recorded by ``patrol simulate``'s in-process loop (the same code
path as the CLI) and immediately replayed through the cores as
tests/test_golden.py does, so a log that cannot pass its own test is not kept.
"""

from __future__ import annotations

import sys
from pathlib import Path

import msgspec

from patrol.analysis import report
from patrol.harness.inprocess import simulate
from patrol.log.writer import LogWriter
from patrol.wire import scenario as scen
from tests.golden import check

HERE = Path(__file__).resolve().parent
MAX_BYTES = 300_000

# name -> (scenario, mode, duration [s])
GOLDEN: dict[str, tuple[str, str, float]] = {
    "paper_60s": ("paper", "default", 60.0),
    "crossing_default": (str(HERE / "crossing.toml"), "default", 30.0),
    "crossing_emergency": (str(HERE / "crossing.toml"), "emergency", 30.0),
}


def record(name: str, scenario: str, mode: str, duration: float, out: Path = HERE) -> Path:
    sc = msgspec.structs.replace(scen.load(scenario), mode=mode, duration=duration)  # type: ignore[arg-type]
    path = out / f"{name}.mcap"
    tmp = path.with_suffix(".tmp")
    with LogWriter(tmp, scen.to_json(sc)) as log:
        simulate(sc, log=log)
    check.replay(tmp)  # raises if the cores do not reproduce their own log
    tmp.replace(path)
    return path


def main() -> int:
    for old in HERE.glob("*.mcap"):
        if old.stem not in GOLDEN:
            print(f"removing {old.name} (not in GOLDEN)")
            old.unlink()
    conflicts = emergencies = 0
    for name, (scenario, mode, duration) in GOLDEN.items():
        path = record(name, scenario, mode, duration)
        rep = report.analyse(report.load(path), path.name)
        conflicts += rep.conflicts_started
        emergencies += rep.emergency_activations
        size = path.stat().st_size
        print(
            f"{path.name}: {size} bytes, {rep.assignments} assignments, "
            f"{rep.conflicts_started} conflicts, {rep.emergency_activations} emergencies, "
            f"min separation {rep.min_separation:.3f} m"
        )
        if size > MAX_BYTES:
            print(f"  warning: {path.name} is over {MAX_BYTES} bytes; shorten its duration")
    if not conflicts or not emergencies:
        print(
            "warning: the golden set no longer exercises "
            + ("deconfliction" if not conflicts else "the emergency layer")
            + "; adjust tests/golden/crossing.toml"
        )
    print("now: .venv/bin/pytest tests/test_golden.py, then git add tests/golden/*.mcap")
    return 0


if __name__ == "__main__":
    sys.exit(main())
