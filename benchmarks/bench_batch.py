"""Benchmark: `patrol batch --encounters N` wall time over the four configurations.

Runs the command as a subprocess (the way a user does, worker start-up
included) several times and prints the median wall time. Not a test.

    .venv/bin/python benchmarks/bench_batch.py [--encounters 10000] [--workers 2] [--runs 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--encounters", type=int, default=10_000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    cmd = [sys.executable, "-m", "patrol.cli", "batch", "--encounters", str(args.encounters)]
    cmd += ["--seed", str(args.seed), "--workers", str(args.workers), "--json"]
    walls = []
    doc = {}
    for _ in range(args.runs):
        t0 = time.perf_counter()
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
        walls.append(time.perf_counter() - t0)
        doc = json.loads(out)
    print(" ".join(cmd[1:]))
    print(
        f"median wall {statistics.median(walls):.1f} s over {args.runs} runs "
        f"({', '.join(f'{w:.1f}' for w in walls)} s); "
        f"{4 * (args.encounters + len(doc['edge_cases']))} flights"
    )
    for c in ("none", "emergency", "paper", "default"):
        d = doc[c]
        print(
            f"  {c:<10} LOS {d['los_rate']:.4f} (<= {d['los_rate_upper95']:.1e}) "
            f"collisions {d['collision_rate']:.4f} p1 {d['min_sep_p1']:.3f} m "
            f"extra path {100 * d['extra_path_mean']:.2f} % stuck {d['stuck_rate']:.4f} "
            f"undefined {d['undefined_geometry']}"
        )


if __name__ == "__main__":
    main()
