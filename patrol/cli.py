"""The ``patrol`` command: one subcommand per job.

Every user mistake (a wrong scenario, a bad log, an out-of-range option) ends
in a one-line ``patrol: error: ...`` and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from collections.abc import Sequence

from patrol import scenario as scen


class UserError(ValueError):
    """A mistake of the user's: printed as one line, exit status 2.

    A ValueError, so that it is caught as one even when this module also runs as
    ``python -m patrol.cli`` (then ``__main__.UserError`` and ``patrol.cli.UserError``
    are two classes).
    """


def _scenario(args: argparse.Namespace) -> scen.Scenario:
    sc = scen.load(args.scenario)
    changes: dict[str, object] = {}
    if getattr(args, "seed", None) is not None:
        changes["seed"] = args.seed
    if getattr(args, "duration", None) is not None:
        if args.duration <= 0:
            raise UserError(f"--duration: {args.duration} is not > 0")
        changes["duration"] = args.duration
    if getattr(args, "mode", None) is not None:
        changes["mode"] = args.mode
    if changes:
        import msgspec

        sc = msgspec.structs.replace(sc, **changes)
    return sc


def cmd_simulate(args: argparse.Namespace) -> int:
    from patrol.simulate import simulate, simulate_to_log

    sc = _scenario(args)
    t0 = time.perf_counter()
    st = simulate_to_log(sc, args.log) if args.log else simulate(sc)
    wall = time.perf_counter() - t0
    print(
        f"simulated {st.t_end:.1f} s of scenario {sc.name!r} (mode {sc.mode}, seed {sc.seed}) "
        f"in {wall:.2f} s wall ({st.t_end / wall:.0f}x real time)"
    )
    print(
        f"min separation {st.min_sep:.3f} m at t={st.min_sep_time:.1f} s; "
        f"emergencies {st.emergencies}; conflicts {st.conflicts}"
    )
    if args.log:
        print(f"log: {args.log}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="patrol", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="run sim, planner and onboard in one process")
    s.add_argument("--scenario", default="paper", help="built-in name or TOML/JSON file")
    s.add_argument("--seed", type=int)
    s.add_argument("--duration", type=float, help="sim time [s]")
    s.add_argument("--mode", choices=scen.AVOID_MODES, help="avoidance configuration")
    s.add_argument("--log", help="MCAP log path")
    s.set_defaults(func=cmd_simulate)

    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return p


# Modules that add subcommands: each has ``register(subparsers)`` and imports its
# heavy dependencies (zenoh, matplotlib) inside its handlers, not at import time.
COMMAND_MODULES: tuple[str, ...] = (
    "patrol.report",
    "patrol.replay",
    "patrol.recover",
    "patrol.up",
    "patrol.op",
    "patrol.batch",
    "patrol.bench",
)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (UserError, scen.ScenarioError, ValueError, OSError) as exc:
        print(f"patrol: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("patrol: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
