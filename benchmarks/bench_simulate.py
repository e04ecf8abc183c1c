"""Benchmark: `patrol simulate --scenario paper --log ...` speed-up over real time.

Prints the median of several runs (wall and CPU time) of the in-process
simulation of the `paper` scenario at its 10 Hz control rate, with the MCAP
log on (with and without the Foxglove scene channel) and off. Not a test.

    .venv/bin/python benchmarks/bench_simulate.py [--runs 9]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from patrol import scenario
from patrol.mcaplog import LogWriter
from patrol.simulate import simulate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=9)
    args = ap.parse_args()
    sc = scenario.load("paper")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "x.mcap"

        def log_on(scene: bool) -> None:
            with LogWriter(path, scenario.to_json(sc), scene=scene) as log:
                simulate(sc, log=log)

        cases = {
            "log + scene (patrol simulate --log)": lambda: log_on(True),
            "log, scene=False": lambda: log_on(False),
            "no log": lambda: simulate(sc),
        }
        for name, fn in cases.items():
            walls, cpus = [], []
            for _ in range(args.runs):
                w0, c0 = time.perf_counter(), time.process_time()
                fn()
                walls.append(time.perf_counter() - w0)
                cpus.append(time.process_time() - c0)
            w, c = statistics.median(walls), statistics.median(cpus)
            print(
                f"{name:<38} median wall {w * 1e3:6.1f} ms ({sc.duration / w:5.0f}x real time), "
                f"CPU {c * 1e3:6.1f} ms ({sc.duration / c:5.0f}x)"
            )


if __name__ == "__main__":
    main()
