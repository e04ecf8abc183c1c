"""The layers of the tree, enforced: every import points down (README, Development).

    patrol.cli                                  top: the command, imported by nothing
    patrol.harness                              in-process simulator, batch, latency, up, replay
    patrol.analysis                             report, plots, statistics
    onboard  planner  sim  recorder  live       the roles (processes: pure core + node shell)
    patrol.runtime   patrol.log                 Zenoh config and process shell; the MCAP log
    patrol.wire  patrol.geometry  patrol.errors  bottom: messages, keys, codec, scenario; geometry

A module may import its own layer group and the groups below it, as listed in
ALLOWED. The pure cores, in addition, import no Zenoh, no runtime and no log.

Command lines: every ``patrol`` subcommand's parser is in patrol/cli/ (``add_parser``,
``add_subparsers`` and ``register(subparsers)`` nowhere else). A ``python -m X`` command
outside it is an entry point of its own (ENTRY_POINTS: the processes, the router, the
live layout, two tools): its module builds an ``ArgumentParser`` of flags, without
subcommands but for ``patrol.harness.runcheck wait|verify`` (deploy/compose-test's
command line). Shared flag helpers (``add_args``, ``wait_args``, ...) add arguments to a
parser they are given.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OURS = ("patrol", "onboard", "planner", "sim", "recorder", "live")

BOTTOM = {"patrol.errors", "patrol.wire", "patrol.geometry"}
ROLES = {"onboard", "planner", "sim", "recorder"}
ALLOWED: dict[str, set[str]] = {
    "patrol.errors": set(),
    "patrol.geometry": set(),
    "patrol.wire": {"patrol.errors"},
    "patrol.runtime": BOTTOM,
    "patrol.log": BOTTOM,
    "onboard": BOTTOM | {"patrol.runtime"},
    "planner": BOTTOM | {"patrol.runtime"},
    "sim": BOTTOM | {"patrol.runtime"},
    "recorder": BOTTOM | {"patrol.runtime", "patrol.log"},
    "live": BOTTOM | {"patrol.runtime", "patrol.log"},
    "patrol.analysis": BOTTOM | {"patrol.log"},
    "patrol.harness": BOTTOM | {"patrol.runtime", "patrol.log", "patrol.analysis"} | ROLES,
    "patrol.cli": BOTTOM
    | {"patrol.runtime", "patrol.log", "patrol.analysis", "patrol.harness", "live"}
    | ROLES,
    "patrol": set(),  # patrol/__init__.py
}
# Pure cores: decisions only (no I/O, no network, no clock): STYLE.md's "pure core".
CORES = [
    "onboard/core.py",
    "onboard/avoidance.py",
    "onboard/guard.py",
    "planner/core.py",
    "planner/conflicts.py",
    "planner/silence.py",
    "planner/params.py",
    "planner/state.py",
    "planner/deconfliction.py",
    "planner/roulette.py",
    "planner/strategies.py",
    "planner/operator.py",
    "sim/core.py",
    "sim/unicycle.py",
    "live/services.py",
    "live/view.py",  # may import patrol.log.scene (CORE_ALLOWED)
]
CORE_FORBIDDEN = (
    "zenoh",
    "foxglove",
    "patrol.runtime",
    "patrol.log",
    "time",
    "socket",
    "threading",
)
# a pure module of the log a core may use: the live view builds the log's own scene
CORE_ALLOWED = {"live/view.py": ("patrol.log.scene",)}
# the python -m X commands outside patrol/cli/: a parser of flags each (module docstring)
ENTRY_POINTS = {
    "onboard/node.py",
    "planner/node.py",
    "sim/node.py",
    "recorder/node.py",
    "live/node.py",
    "live/layout.py",
    "patrol/runtime/router.py",
    "patrol/runtime/radio/node.py",
    "patrol/runtime/native.py",
    "patrol/harness/runcheck.py",
}
# an entry point with sub-modes, as deploy/compose-test calls it
ENTRY_SUBCOMMANDS = {"patrol/harness/runcheck.py"}
CLI = "patrol/cli/"


def group_of(module: str) -> str:
    parts = module.split(".")
    if parts[0] == "patrol" and len(parts) > 1:
        return f"patrol.{parts[1]}"
    return parts[0]


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import of the file, including those inside functions."""
    tree = ast.parse(path.read_text(), str(path))
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
            # `from patrol import wire` imports the module patrol.wire
            out += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
    return out


def sources() -> list[Path]:
    return sorted(p for pkg in OURS for p in (ROOT / pkg).rglob("*.py"))


def test_every_import_points_down() -> None:
    wrong = []
    for path in sources():
        own = group_of(module_name(path))
        assert own in ALLOWED, f"{path}: package {own} has no layer in ALLOWED"
        for line, mod in imports_of(path):
            if mod.split(".")[0] not in OURS:
                continue
            target = group_of(mod)
            if target == "patrol" or target == own:
                continue
            if target not in ALLOWED[own] and target in ALLOWED:
                wrong.append(f"{path.relative_to(ROOT)}:{line}: {own} imports {mod}")
    assert not wrong, "imports pointing up or sideways:\n" + "\n".join(wrong)


def test_pure_cores_do_no_io() -> None:
    wrong = []
    for rel in CORES:
        allowed = CORE_ALLOWED.get(rel, ())
        for line, mod in imports_of(ROOT / rel):
            if any(mod == a or mod.startswith(a + ".") for a in allowed):
                continue
            if any(mod == f or mod.startswith(f + ".") for f in CORE_FORBIDDEN):
                wrong.append(f"{rel}:{line}: imports {mod}")
    assert not wrong, "\n".join(wrong)


def test_the_rule_can_fail(tmp_path: Path) -> None:
    """The walker sees an import inside a function (how the lazy imports are written)."""
    p = tmp_path / "m.py"
    p.write_text("def f():\n    from patrol.cli import main\n    import zenoh\n")
    mods = [m for _, m in imports_of(p)]
    assert "patrol.cli" in mods and "zenoh" in mods and "patrol.cli.main" in mods


def test_no_import_cycles() -> None:
    """No two modules import each other, directly or round a loop (lazy imports count)."""
    files = {module_name(p): p for p in sources()}
    graph: dict[str, set[str]] = {}
    for mod, path in files.items():
        graph[mod] = {m for _, m in imports_of(path) if m in files and m != mod}
    state: dict[str, int] = {}  # 1 on the DFS stack, 2 done
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycles.append([*stack[stack.index(n) :], n])
            elif n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def parsers_in(path: Path) -> list[tuple[int, str]]:
    """(line, what) of every argparse parser the file builds: ``add_parser``,
    ``add_subparsers`` and ``ArgumentParser`` calls, and ``register`` functions."""
    tree = ast.parse(path.read_text(), str(path))
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name == "register":
            out.append((node.lineno, "register"))
        elif isinstance(node, ast.Call):
            f = node.func
            name = (
                f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
            )
            if name in ("add_parser", "add_subparsers", "ArgumentParser"):
                out.append((node.lineno, name))
    return out


def test_subcommand_parsers_are_in_patrol_cli() -> None:
    wrong = []
    for path in sources():
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith(CLI):
            continue
        for line, what in parsers_in(path):
            if what == "ArgumentParser" and rel in ENTRY_POINTS:
                continue
            if what in ("add_parser", "add_subparsers") and rel in ENTRY_SUBCOMMANDS:
                continue
            wrong.append(f"{rel}:{line}: {what} outside {CLI}")
    assert not wrong, "command-line parsers outside patrol/cli/:\n" + "\n".join(wrong)


def test_the_parser_rule_can_fail(tmp_path: Path) -> None:
    """The walker sees a subcommand registered the way the cli modules do it."""
    p = tmp_path / "m.py"
    p.write_text(
        "import argparse\n"
        "def register(sub):\n"
        "    p = sub.add_parser('x')\n"
        "    p.add_subparsers(dest='y')\n"
        "    argparse.ArgumentParser(add_help=False)\n"
    )
    assert [w for _, w in parsers_in(p)] == [
        "register",
        "add_parser",
        "add_subparsers",
        "ArgumentParser",
    ]
