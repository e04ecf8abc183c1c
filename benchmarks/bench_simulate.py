"""Benchmark: `patrol simulate --scenario paper --log ...` speed-up over real time.

Runs the in-process simulation of the `paper` scenario (120 s at its 10 Hz
control rate) as ``patrol simulate --log`` does (patrol.inprocess.simulate_to_log:
the log with the Foxglove scene), the same without the scene channel, and
without a log, round robin so that drift on a shared machine hits all three
alike. Prints each case's median wall and CPU time, its speed-up over real
time, and its time relative to the no-log run of the same process (the
baseline: the log's cost does not drift with the machine the way absolute
times do). Not a test.

    .venv/bin/python benchmarks/bench_simulate.py [--runs 15]

With a mypyc build (patrol.runtime.native) it runs the compiled cores; PATROL_PURE=1
runs the Python sources of the same tree.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from patrol.runtime import native


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=15)
    args = ap.parse_args()
    native.honour_pure_env()  # before the cores are imported
    from patrol.harness.inprocess import simulate, simulate_to_log
    from patrol.wire import scenario

    sc = scenario.load("paper")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "x.mcap"
        cases: dict[str, Callable[[], object]] = {
            "log + scene (patrol simulate --log)": lambda: simulate_to_log(sc, path),
            "log, no scene": lambda: simulate_to_log(sc, path, scene=False),
            "no log (baseline)": lambda: simulate(sc),
        }
        walls: dict[str, list[float]] = {k: [] for k in cases}
        cpus: dict[str, list[float]] = {k: [] for k in cases}
        for fn in cases.values():  # warm-up: imports, schema generation
            fn()
        for _ in range(args.runs):
            for name, fn in cases.items():
                w0, c0 = time.perf_counter(), time.process_time()
                fn()
                walls[name].append(time.perf_counter() - w0)
                cpus[name].append(time.process_time() - c0)
    base = statistics.median(walls["no log (baseline)"])
    print(
        f"paper scenario, {sc.duration:.0f} s at {sc.control_rate:.0f} Hz, {args.runs} runs each"
        f" ({native.describe()})"
    )
    for name in cases:
        w, c = statistics.median(walls[name]), statistics.median(cpus[name])
        print(
            f"{name:<36} median wall {w * 1e3:6.1f} ms ({sc.duration / w:5.0f}x real time), "
            f"CPU {c * 1e3:6.1f} ms ({sc.duration / c:5.0f}x); {w / base:4.2f}x the baseline"
        )


if __name__ == "__main__":
    main()
