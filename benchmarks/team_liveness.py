"""Liveness of teams from 4 to 100 UAVs: stuck runs and separation over several seeds.

    .venv/bin/python benchmarks/team_liveness.py [--sizes 4 8 16 32 64 100] [--seeds 5]
                                                 [--rotations 10]

For each team size N and seed S it runs ``patrol batch --team N --encounters 3 --seed S
--json`` (a swap, a convergence and a random crossing, each at its own random rotation,
with the default 3 rad/s turn limit) and sums the default configuration's runs, stuck
runs, samples below r_s, collisions and smallest separation. Then, in this process, the
antipodal swap itself at ROTATIONS rotations evenly spread over one slot of the circle (the
symmetric case that jams: a UAV pinned between two arrived peers), default configuration at
3 rad/s: how many of them did not get every UAV home. Prints one JSON object, a key per N.
Long (about 30 minutes on 2 cores in pure Python, most of it N = 100; a few minutes with
the compiled cores): a benchmark, not a test; tests/test_team.py flies the small versions.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _batch(n: int, seed: int) -> dict[str, float]:
    """The default configuration's figures of one ``patrol batch --team`` run."""
    cmd = [sys.executable, "-m", "patrol.cli", "batch", "--team", str(n), "--encounters", "3"]
    out = subprocess.run(
        [*cmd, "--seed", str(seed), "--json"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout
    return dict(json.loads(out[out.index("{") :])["default"])


def _swaps(n: int, rotations: int) -> tuple[int, float]:
    """(stuck runs, smallest separation [m]) of the antipodal swap of n at each rotation."""
    from patrol.harness import team
    from patrol.harness.inprocess import Perturb
    from patrol.wire import scenario

    sc = scenario.load("paper")
    stuck, min_sep = 0, float("inf")
    for k in range(rotations):
        enc = team.swap(n, sc.r_a, rotation=2.0 * math.pi / n * k / rotations)
        r = team.fly(sc, enc, "default", Perturb(), 1, 3.0)
        stuck += r.stuck
        min_sep = min(min_sep, r.min_sep)
    return stuck, min_sep


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[4, 8, 16, 32, 64, 100])
    ap.add_argument("--seeds", type=int, default=5, help="seeds 1..SEEDS per size")
    ap.add_argument("--rotations", type=int, default=10, help="swaps per size (0: none)")
    args = ap.parse_args()
    result: dict[str, dict[str, float]] = {}
    for n in args.sizes:
        runs = [_batch(n, s) for s in range(1, args.seeds + 1)]
        result[str(n)] = {
            "seeds": args.seeds,
            "runs": sum(r["runs"] for r in runs),
            "stuck": sum(r["stuck"] for r in runs),
            "los": sum(r["los"] for r in runs),
            "collisions": sum(r["collisions"] for r in runs),
            "min_sep": min(r["min_sep_min"] for r in runs),
        }
        if args.rotations > 0:
            stuck, min_sep = _swaps(n, args.rotations)
            result[str(n)] |= {"rotations": args.rotations, "swap_stuck": stuck}
            result[str(n)]["min_sep"] = min(result[str(n)]["min_sep"], min_sep)
        print(f"team_liveness: N = {n}: {result[str(n)]}", file=sys.stderr, flush=True)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
