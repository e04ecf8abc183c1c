"""The command reference, from the parsers themselves: ``python -m patrol.cli.reference``.

It prints docs/reference/commands.md: every ``patrol`` subcommand and every process's
``python -m`` entry point with its ``--help``, so the page cannot drift from the flags
(tests/test_docs.py compares the two).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Iterator

from patrol.cli.parser import CommandParser

INTRO = """\
# Command reference

Every `patrol` subcommand and every process, with its `--help` as it prints it (written by
`python -m patrol.cli.reference > docs/reference/commands.md`; `tests/test_docs.py` fails
when this page and the parsers differ). A user's mistake in any of them is one line and
exit status 2.

The processes, `patrol op` and `patrol replay` take the Zenoh flags `--zenoh-config FILE`,
`--mode peer|client`, `--connect EP`, `--listen EP` and `--secure DIR`, with the
environment's `PATROL_ZENOH_CONFIG`, `PATROL_ZENOH_MODE`, `PATROL_ZENOH_CONNECT`,
`PATROL_ZENOH_LISTEN` (comma separated) and `PATROL_SECURE` as defaults; `--scenario` and
`--run` default to `PATROL_SCENARIO` and `PATROL_RUN`.
"""


def commands(parser: argparse.ArgumentParser, path: str) -> Iterator[tuple[str, str]]:
    """(command line, its --help) of `parser` and of every subcommand below it."""
    yield path, parser.format_help()
    if isinstance(parser, CommandParser):
        for name, child in parser.subcommands.items():
            yield from commands(child, f"{path} {name}")


def processes() -> Iterator[tuple[str, argparse.ArgumentParser]]:
    from live import layout
    from live import node as live
    from onboard import node as onboard
    from patrol.runtime import router
    from patrol.runtime.radio import node as radio
    from planner import node as planner
    from recorder import node as recorder
    from sim import node as sim

    yield "python -m sim", sim.build_parser()
    yield "python -m planner", planner.build_parser()
    yield "python -m onboard", onboard.build_parser()
    yield "python -m recorder", recorder.build_parser()
    yield "python -m live", live.build_parser()
    yield "python -m live.layout", layout.build_parser()
    yield "python -m patrol.runtime.router", router.build_parser()
    yield "python -m patrol.runtime.radio", radio.build_parser()


def render() -> str:
    """The page, with a fixed terminal width (the help's wrapping) and no environment."""
    from patrol.cli import build_parser

    before = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"  # argparse wraps the help to it
    try:
        sections = [("The `patrol` command", list(commands(build_parser(), "patrol")))]
        sections.append(("The processes", [(n, p.format_help()) for n, p in processes()]))
    finally:
        if before is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = before
    out = [INTRO]
    for title, entries in sections:
        out.append(f"## {title}\n")
        for cmd, text in entries:
            out.append(f"### `{cmd}`\n\n```text\n{text.rstrip()}\n```\n")
    return "\n".join(out)


if __name__ == "__main__":
    sys.stdout.write(render())
