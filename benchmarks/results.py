"""The results document: every measured figure, written by running the benchmarks.

    .venv/bin/python benchmarks/results.py                  # every entry this machine can run
    .venv/bin/python benchmarks/results.py latency demo     # only these; the others stay
    .venv/bin/python benchmarks/results.py --list           # the entries and their commands
    .venv/bin/python benchmarks/results.py --render         # no runs: re-render from the data

``docs/results.json`` holds each entry's command, figures, date, machine load and commit;
``docs/results.md`` is rendered from it, and so is every figure quoted in README.md or
docs/ as ``<!--r:ENTRY.FIGURE-->text<!--/r-->``. ``tests/test_docs.py`` fails when the
document or a quoted figure was edited by hand, so a figure is refreshed by running its
entry, never by typing it.

Each entry runs one command from the tree's root with this interpreter's environment (the
venv's ``patrol`` and ``python``) and reads its figures from what it prints (JSON where the
command has ``--json``). Entries that need root or Docker are run only where those are
there; a skipped entry keeps its last row.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "docs" / "results.json"
DOC = ROOT / "docs" / "results.md"
MARK = re.compile(r"<!--r:([A-Za-z0-9_.-]+)-->(.*?)<!--/r-->", re.S)
SECTIONS = ("Safety", "Teams", "Patrol quality", "Speed", "Deployment", "Network faults")

Figures = dict[str, str]


@dataclass(frozen=True)
class Entry:
    name: str
    section: str
    what: str
    command: str  # as a user types it from the tree's root (``patrol`` = the venv's)
    read: Callable[[str], Figures]  # the command's stdout -> named figures
    row: str  # the table's figure cell, formatted from the figures: "{collisions} ..."
    needs: tuple[str, ...] = ()  # "root", "docker", or a Python module ("pyrvo")


# --- readers: a command's output -> its figures (strings, as the docs quote them) ---------


def _json(out: str) -> Any:
    """The last JSON object a command printed (some print a progress line first)."""
    start = out.find("{")
    if start < 0:
        raise ValueError("no JSON object in the output")
    return json.loads(out[start:])


def _m(x: float | None, digits: int = 3) -> str:
    return "n/a" if x is None else f"{x:.{digits}f} m"


def _g(x: float) -> str:
    return f"{x:.2g}"


def _pct(x: float) -> str:
    return f"{100.0 * x:.1f} %"


def read_batch(out: str) -> Figures:
    d = _json(out)
    figs: Figures = {}
    for cfg in ("none", "emergency", "paper", "default"):
        c = d.get(cfg)
        if c is None:
            continue
        figs[f"{cfg}.collisions"] = str(c["collisions"])
        figs[f"{cfg}.los"] = str(c["los"])
        figs[f"{cfg}.los_upper95"] = _g(c["los_rate_upper95"])
        figs[f"{cfg}.min_sep_p1"] = _m(c["min_sep_p1"])
        figs[f"{cfg}.extra_path"] = _pct(c["extra_path_mean"])
        figs[f"{cfg}.stuck"] = str(c["stuck"])
        figs[f"{cfg}.undefined"] = str(c["undefined_geometry"])
        figs[f"{cfg}.runs"] = str(c["runs"])
    return figs


def read_edge_cases(out: str) -> Figures:
    """Each deterministic edge case's minimum separation per configuration, with its flags
    (C collision, L loss of separation, S stuck, U undefined geometry)."""
    figs: Figures = {}
    for name, case in _json(out)["edge_cases"].items():
        if case.get("skipped"):
            continue
        for cfg, r in case["configs"].items():
            flags = "".join(
                f for f, on in (("C", r["collision"]), ("L", r["los"]), ("S", r["stuck"]),
                                ("U", r["undefined_geometry"])) if on
            )  # fmt: skip
            figs[f"{name}.{cfg}"] = f"{r['min_sep']:.3f} m" + (f" {flags}" if flags else "")
    return figs


def read_simulate(out: str) -> Figures:
    """bench_simulate.py's lines: each case's median wall, speed-up, and time against the
    no-log baseline of the same process."""
    figs: Figures = {}
    cases = {"log + scene": "log", "log, no scene": "no_scene", "no log": "no_log"}
    for line in out.splitlines():
        for prefix, key in cases.items():
            if line.startswith(prefix):
                m = re.search(r"median wall\s+([\d.]+) ms \(\s*(\d+)x.*; ([\d.]+)x", line)
                if m:
                    figs[f"{key}.wall"] = f"{m.group(1)} ms"
                    figs[f"{key}.speedup"] = f"{m.group(2)}x"
                    figs[f"{key}.ratio"] = f"{m.group(3)}x"
    return figs


def read_team_bench(out: str) -> Figures:
    """bench_team.py's lines: the planner and onboard steps' p50 / p99, team16's speed-up."""
    figs: Figures = {}
    keys = {
        "default (no pairwise": "planner",
        "baseline: pairwise on": "planner_pairwise",
        "default, 15 peers within reach": "onboard_dense",
        "default, peers spread out": "onboard_spread",
        "default, emergency": "onboard_emergency",
        "baseline: no filter": "onboard_nofilter",
        "with the log": "team16_log",
        "the log without": "team16_noscene",
        "baseline: no log": "team16_nolog",
    }
    for line in out.splitlines():
        text = line.strip()
        for prefix, key in keys.items():
            if not text.startswith(prefix):
                continue
            m = re.search(r"p50\s+([\d.]+) (ms|us)\s+p99\s+([\d.]+) (ms|us)", text)
            if m:
                figs[f"{key}.p50"] = f"{float(m.group(1)):.3g} {m.group(2)}"
                figs[f"{key}.p99"] = f"{float(m.group(3)):.3g} {m.group(4)}"
            m = re.search(r"=\s*(\d+)x real time", text)
            if m:
                figs[f"{key}.speedup"] = f"{m.group(1)}x"
    return figs


def read_rvo2(out: str) -> Figures:
    """bench_rvo2.py --json: per build and team size, the medians [us] and the ratios of
    the project's filter and full step to RVO2's step."""
    figs: Figures = {}
    for d in _json(out)["builds"]:
        for r in d["rows"]:
            key = f"{d['build']}.n{r['n']}"
            figs[f"{key}.rvo2"] = f"{r['us']['rvo2']:.0f} us"
            figs[f"{key}.filter"] = f"{r['us']['filter']:.0f} us"
            figs[f"{key}.step"] = f"{r['us']['step']:.0f} us"
            figs[f"{key}.filter_ratio"] = f"{r['filter_ratio']:.1f}x"
            figs[f"{key}.step_ratio"] = f"{r['step_ratio']:.1f}x"
            lo, hi = r.get("step_ratio_range", (r["step_ratio"], r["step_ratio"]))
            figs[f"{key}.step_range"] = f"{lo:.1f}-{hi:.1f}x"
            figs[f"{key}.runs"] = str(r.get("runs", 1))
    return figs


def read_team_batch(out: str) -> Figures:
    figs = read_batch(out)
    d = _json(out)
    for cfg in ("none", "emergency", "default"):
        if cfg in d:
            figs[f"{cfg}.deadlock"] = _g(d[cfg]["deadlock_rate"])
            figs[f"{cfg}.min_sep"] = _m(d[cfg]["min_sep"])
    return figs


def read_liveness(out: str) -> Figures:
    d = _json(out)
    figs: Figures = {}
    for n, r in d.items():
        figs[f"n{n}.stuck"] = str(r["stuck"])
        figs[f"n{n}.runs"] = str(r["runs"])
        figs[f"n{n}.los"] = str(r["los"])
        figs[f"n{n}.min_sep"] = _m(r["min_sep"])
    figs["stuck"] = str(sum(r["stuck"] for r in d.values()))
    figs["runs"] = str(sum(r["runs"] for r in d.values()))
    figs["los"] = str(sum(r["los"] for r in d.values()))
    figs["min_sep"] = _m(min(r["min_sep"] for r in d.values()))
    figs["sizes"] = ", ".join(d)
    figs["rotations"] = str(max(r.get("rotations", 0) for r in d.values()))
    figs["swap_stuck"] = str(sum(r.get("swap_stuck", 0) for r in d.values()))
    return figs


def read_evaluate(out: str) -> Figures:
    d = _json(out)
    figs: Figures = {}
    for name, s in d["strategies"].items():

        def pm(key: str, s: dict[str, Any] = s) -> str:
            return f"{s['mean'][key]:.3g} ± {s['ci95'].get(key, 0.0):.2g}"

        figs[f"{name}.worst_idleness"] = pm("worst_idleness") + " s"
        figs[f"{name}.capture_worst_10"] = pm("capture_worst_sector_10")
        figs[f"{name}.capture_worst_30"] = pm("capture_worst_sector_30")
        figs[f"{name}.watcher_worst_10"] = pm("capture_watcher_worst_sector_10")
        figs[f"{name}.entropy"] = pm("decision_entropy_bits") + " bits"
        figs[f"{name}.min_sep"] = _m(s["mean"]["min_separation_min"])
        figs[f"{name}.share_deviation"] = f"{s['shares']['max_share_deviation']:.3f}"
    return figs


def read_latency(out: str) -> Figures:
    d = _json(out)
    return {
        "reaction_p50": f"{d['reaction']['p50_us']:.0f} us",
        "raw_p50": f"{d['raw']['p50_us']:.0f} us",
        "ratio_p50": f"{d['ratio']['p50']:.2f}",
        "reaction_p99": f"{d['reaction']['p99_us'] / 1000.0:.1f} ms",
    }


def read_recorder(out: str) -> Figures:
    d = _json(out)
    return {
        "offered": f"{d['offered_rate']:.0f} msg/s",
        "recorded": str(d["recorded"]),
        "published": str(d["published"]),
        "lost": str(d["lost"]),
    }


def read_report(out: str) -> Figures:
    d = _json(out)
    hold = d.get("idle_time") or {}
    return {
        "min_sep": _m(d["min_separation"]),
        "assignments": str(d["assignments"]),
        "emergencies": str(d["emergency_activations"]),
        "hold_max": f"{max(hold.values(), default=0.0):.1f} s",
    }


def read_netfaults(out: str) -> Figures:
    d = _json(out)
    hold = d["hold"] or {}
    return {
        "min_sep": _m(d["min_separation"]),
        "below_r_s": f"{d['time_below_r_s']:.1f} s",
        "assignments": " / ".join(str(v) for v in d["assignments"].values()),
        "hold": " / ".join(f"{v:.1f}" for v in hold.values()) + " s",
        "hold_share": " / ".join(f"{100 * v / d['duration']:.1f}" for v in hold.values()) + " %",
        "duration": f"{d['duration']:.0f} s",
    }


# --- the entries -----------------------------------------------------------------------

NETFAULTS_ROW = (
    "{duration}: min sep {min_sep}, {below_r_s} below r_s, assignments {assignments}, "
    "in hold {hold} ({hold_share})"
)

ENTRIES: tuple[Entry, ...] = (
    Entry(
        "pairwise",
        "Safety",
        "random pairwise encounters in `paper`, each flown in the four configurations",
        "patrol batch --encounters 10000 --seed 1 --json",
        read_batch,
        "default: {default.collisions} collisions, {default.los} below r_s (upper 95 % "
        "{default.los_upper95}), min sep p1 {default.min_sep_p1}, extra path "
        "{default.extra_path}; paper: {paper.los} below r_s, {paper.undefined} undefined; "
        "emergency: {emergency.los} below r_s; none: {none.collisions} collisions",
    ),
    Entry(
        "edge_cases",
        "Safety",
        "deterministic edge cases, min separation [m] (C collision, L below r_s, S stuck, "
        "U undefined)",
        "patrol batch --encounters 0 --json",
        read_edge_cases,
        "head-on: default {head_on.default}, paper {head_on.paper}, emergency "
        "{head_on.emergency}, none {head_on.none}; 170 deg: default {near_head_on.default}, "
        "paper {near_head_on.paper}; waypoints 0.3 r_a apart: default "
        "{waypoints_very_close.default}, paper {waypoints_very_close.paper}, emergency "
        "{waypoints_very_close.emergency}",
    ),
    Entry(
        "team8",
        "Teams",
        "8-UAV swaps, convergences and random crossings, 3 rad/s",
        "patrol batch --team 8 --encounters 30 --seed 0 --json",
        read_team_batch,
        "default: {default.collisions} collisions, {default.los} below r_s, min sep "
        "{default.min_sep}, {default.stuck} stuck of {default.runs}; emergency: "
        "{emergency.los} below r_s, {emergency.stuck} stuck",
    ),
    Entry(
        "team16",
        "Teams",
        "16-UAV swaps, convergences and random crossings, 3 rad/s",
        "patrol batch --team 16 --encounters 15 --seed 1 --json",
        read_team_batch,
        "default: {default.collisions} collisions, {default.los} below r_s, min sep "
        "{default.min_sep}, {default.stuck} stuck of {default.runs}",
    ),
    Entry(
        "team_liveness",
        "Teams",
        "teams of 4 to 100 UAVs, 5 seeds of a swap, a convergence and a random crossing each, "
        "and the antipodal swap at 10 rotations of a slot; 3 rad/s, default configuration",
        "python benchmarks/team_liveness.py",
        read_liveness,
        "{stuck} stuck of {runs} runs (N = {sizes}), {los} below r_s, min sep {min_sep}; "
        "N = 100: {n100.stuck} stuck of {n100.runs}; the swap at {rotations} rotations per N: "
        "{swap_stuck} stuck",
    ),
    Entry(
        "evaluate_paper",
        "Patrol quality",
        "strategies in `paper`, 10 seeds of 1800 s",
        "patrol evaluate --scenario paper --seeds 10 --duration 1800 --json",
        read_evaluate,
        "worst idleness: paper {paper.worst_idleness}, tempo {tempo.worst_idleness}; "
        "worst-sector capture at 10 s: paper {paper.capture_worst_10}, tempo "
        "{tempo.capture_worst_10}; entropy: paper {paper.entropy}, tempo {tempo.entropy}",
    ),
    Entry(
        "evaluate_three",
        "Patrol quality",
        "strategies in `three_uavs`, 10 seeds of 1800 s",
        "patrol evaluate --scenario three_uavs --seeds 10 --duration 1800 --json",
        read_evaluate,
        "worst idleness: paper {paper.worst_idleness}, tempo {tempo.worst_idleness}; "
        "min sep {paper.min_sep}",
    ),
    Entry(
        "evaluate_weighted",
        "Patrol quality",
        "visit shares against operator weights (`weighted`), 5 seeds of 1800 s",
        "patrol evaluate --scenario weighted --seeds 5 --duration 1800 --json",
        read_evaluate,
        "largest share deviation: paper {paper.share_deviation}, uniform "
        "{uniform.share_deviation}, maxent {maxent.share_deviation}, tempo "
        "{tempo.share_deviation}",
    ),
    Entry(
        "simulate",
        "Speed",
        "`patrol simulate --log` of `paper`, 120 s at 10 Hz, against no log in the same process",
        "python benchmarks/bench_simulate.py --runs 9",
        read_simulate,
        "log + scene {log.wall} ({log.speedup} real time, {log.ratio} the no-log run); "
        "no scene {no_scene.wall} ({no_scene.speedup}); no log {no_log.wall} "
        "({no_log.speedup})",
    ),
    Entry(
        "team_bench",
        "Speed",
        "the team's hot paths: planner step (100 UAVs), onboard step (15 peers), team16 600 s",
        "python benchmarks/bench_team.py --runs 3 --cpu",
        read_team_bench,
        "planner p50 {planner.p50}, p99 {planner.p99} (pairwise on: {planner_pairwise.p99}); "
        "onboard, 15 peers in reach: p50 {onboard_dense.p50}, p99 {onboard_dense.p99}; in "
        "emergency p50 {onboard_emergency.p50}; team16 600 s with the log "
        "{team16_log.speedup} real time, no log {team16_nolog.speedup}",
    ),
    Entry(
        "rvo2",
        "Speed",
        "the onboard step and the ORCA filter against RVO2's step (pyrvo) on the same "
        "antipodal-swap inputs, every agent, per-tick medians of thread CPU time",
        "python benchmarks/bench_rvo2.py --runs 5 --json",
        read_rvo2,
        "medians of {pure.n16.runs} runs; pure: full step {pure.n16.step_ratio} RVO2 at "
        "N = 16, {pure.n100.step_ratio} at 100 (filter {pure.n16.filter_ratio}, "
        "{pure.n100.filter_ratio}); "
        "compiled: {compiled.n16.step_ratio} ({compiled.n16.step_range} over the runs), "
        "{compiled.n100.step_ratio} ({compiled.n100.step_range}) (filter "
        "{compiled.n16.filter_ratio}, {compiled.n100.filter_ratio}); RVO2 {pure.n16.rvo2} at 16, "
        "{pure.n100.rvo2} at 100",
        needs=("pyrvo",),
    ),
    Entry(
        "latency",
        "Speed",
        "reaction path (state in, command out) against a raw Zenoh round trip",
        "patrol bench latency --json",
        read_latency,
        "p50 {reaction_p50} against {raw_p50}: ratio {ratio_p50}; p99 {reaction_p99}",
    ),
    Entry(
        "latency_secure",
        "Speed",
        "the same through a router with mTLS and access control",
        "patrol bench latency --secure --json",
        read_latency,
        "p50 {reaction_p50} against {raw_p50}: ratio {ratio_p50}",
    ),
    Entry(
        "recorder",
        "Speed",
        "recorder throughput, ~104-byte poses on one key",
        "python benchmarks/bench_recorder.py --rate 50000 --seconds 10 --json",
        read_recorder,
        "{offered} offered: {recorded} of {published} recorded, {lost} lost",
    ),
    Entry(
        "demo",
        "Deployment",
        "the Quick start's flight, every process over Zenoh",
        "patrol up --duration 60 --speedup 10 --log {tmp}/demo.mcap --no-status "
        "&& patrol report {tmp}/demo.mcap --json",
        read_report,
        "min separation {min_sep}, {assignments} assignments, {emergencies} emergencies, "
        "at most {hold_max} in hold per UAV",
    ),
    Entry(
        "lossy_radio",
        "Network faults",
        "three UAVs, a radio each with 30 % loss and 200 ms each way, TCP and UDP links",
        "python benchmarks/netfaults.py --duration 60 --loss 0.3 --delay 0.2",
        read_netfaults,
        "{duration}: min sep {min_sep}, {below_r_s} below r_s, assignments {assignments}, "
        "in hold {hold}",
        needs=("root",),
    ),
    Entry(
        "lossy_radio_tcp",
        "Network faults",
        "the same radios over TCP only (the secure profile's transport)",
        "python benchmarks/netfaults.py --duration 60 --loss 0.3 --delay 0.2 --tcp-only",
        read_netfaults,
        "{duration}: min sep {min_sep}, {below_r_s} below r_s, assignments {assignments}, "
        "in hold {hold}",
        needs=("root",),
    ),
    Entry(
        "lossy_radio_secure",
        "Network faults",
        "the same radios for 600 s in the secure profile: a router per UAV joined to the "
        "ground's over TLS (mTLS, the ACL), the radio bridge's sealed datagrams beside it",
        "python benchmarks/netfaults.py --duration 600 --loss 0.3 --delay 0.2 --secure",
        read_netfaults,
        NETFAULTS_ROW,
        needs=("root", "cryptography"),
    ),
    Entry(
        "lossy_radio_600",
        "Network faults",
        "the same radios for 600 s in the insecure profile (TCP and UDP links)",
        "python benchmarks/netfaults.py --duration 600 --loss 0.3 --delay 0.2",
        read_netfaults,
        NETFAULTS_ROW,
        needs=("root",),
    ),
    Entry(
        "mild_radio_secure",
        "Network faults",
        "10 % loss and 50 ms each way for 600 s, secure profile (router per UAV, radio bridge)",
        "python benchmarks/netfaults.py --duration 600 --loss 0.1 --delay 0.05 --secure",
        read_netfaults,
        NETFAULTS_ROW,
        needs=("root", "cryptography"),
    ),
    Entry(
        "mild_radio",
        "Network faults",
        "10 % loss and 50 ms each way for 600 s, insecure profile",
        "python benchmarks/netfaults.py --duration 600 --loss 0.1 --delay 0.05",
        read_netfaults,
        NETFAULTS_ROW,
        needs=("root",),
    ),
    Entry(
        "mild_radio_secure_flat",
        "Network faults",
        "10 % loss and 50 ms each way for 600 s, secure profile without the radio set-up "
        "(every process a client of the ground's router over TLS, the onboards over their radios)",
        "python benchmarks/netfaults.py --duration 600 --loss 0.1 --delay 0.05 --secure "
        "--topology flat",
        read_netfaults,
        NETFAULTS_ROW,
        needs=("root", "cryptography"),
    ),
)
BY_NAME = {e.name: e for e in ENTRIES}


# --- running ---------------------------------------------------------------------------


def missing(e: Entry) -> list[str]:
    """What this machine lacks for entry `e` (empty: it can run)."""
    lack = []
    if "root" in e.needs and os.geteuid() != 0:
        lack.append("root")
    if "docker" in e.needs and shutil.which("docker") is None:
        lack.append("docker")
    for name in e.needs:
        if name not in ("root", "docker") and importlib.util.find_spec(name) is None:
            lack.append(name)
    return lack


def run(e: Entry) -> dict[str, Any]:
    """Run entry `e` once; its row's data (figures, date, load, commit, machine)."""
    bindir = str(Path(sys.executable).parent)
    env = dict(os.environ, PATH=bindir + os.pathsep + os.environ.get("PATH", ""))
    with tempfile.TemporaryDirectory(prefix="results-") as tmp:
        load0 = os.getloadavg()[0]
        t0 = time.monotonic()
        proc = subprocess.run(
            e.command.format(tmp=tmp),
            shell=True,
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            check=False,
        )
        wall = time.monotonic() - t0
        load1 = os.getloadavg()[0]
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"{e.name}: exit status {proc.returncode}: {tail}")
    figures = e.read(proc.stdout)
    return {
        "what": e.what,
        "command": e.command.replace("{tmp}", "/tmp"),
        "figures": figures,
        "figure": fill(e.row, figures),
        "date": datetime.date.today().isoformat(),
        "load": f"{min(load0, load1):.1f}-{max(load0, load1):.1f}",
        "wall_s": round(wall, 1),
        "commit": _commit(),
        "machine": f"{os.cpu_count()} CPUs, {platform.system()} {platform.machine()}, "
        f"Python {platform.python_version()}",
    }


def fill(row: str, figures: Figures) -> str:
    """`row` with each ``{name}`` replaced by that figure (names hold dots: not str.format)."""
    return re.sub(r"\{([A-Za-z0-9_.]+)\}", lambda m: figures[m.group(1)], row)


def _commit() -> str:
    out = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
        capture_output=True,
        text=True,
        check=False,
    )
    return out.stdout.strip() or "?"


# --- rendering -------------------------------------------------------------------------


def load() -> dict[str, dict[str, Any]]:
    return json.loads(DATA.read_text()) if DATA.exists() else {}


def render(data: dict[str, dict[str, Any]]) -> str:
    """docs/results.md from the data: one table per section, entries in ENTRIES' order."""
    lines = [
        "# Results",
        "",
        "Every figure the documentation quotes, with the command that measured it, the date,",
        "the machine's load average during the run (1-minute, at its start and end) and the",
        "commit. Written by `benchmarks/results.py` from `docs/results.json`; do not edit it by",
        "hand: run `.venv/bin/python benchmarks/results.py NAME` to refresh an entry.",
        "Times are medians where the benchmark repeats; the machine is shared, so absolute",
        "times drift, and the benchmarks compare against a baseline run in the same process.",
        "",
    ]
    machines = sorted({d["machine"] for d in data.values()})
    if machines:
        lines += ["Machines: " + "; ".join(machines) + ".", ""]
    for section in SECTIONS:
        rows = [e for e in ENTRIES if e.section == section and e.name in data]
        if not rows:
            continue
        lines += [f"## {section}", "", "| entry | what | figure | command | date | load |"]
        lines += ["|---|---|---|---|---|---|"]
        for e in rows:
            d = data[e.name]
            cells = (e.name, d["what"], d["figure"], f"`{d['command']}`", d["date"], d["load"])
            lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
        lines.append("")
    return "\n".join(lines)


def figure(data: dict[str, dict[str, Any]], ref: str) -> str | None:
    """The figure ``ENTRY.KEY`` of the data (KEY may hold dots), or None."""
    name, _, key = ref.partition(".")
    return data.get(name, {}).get("figures", {}).get(key)


def doc_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def refresh_marks(text: str, data: dict[str, dict[str, Any]]) -> str:
    def sub(m: re.Match[str]) -> str:
        value = figure(data, m.group(1))
        return m.group(0) if value is None else f"<!--r:{m.group(1)}-->{value}<!--/r-->"

    return MARK.sub(sub, text)


def _replace(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (a run stopped mid-write, e.g. by a
    signal, leaves the old file, not half of the new one)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write(data: dict[str, dict[str, Any]]) -> None:
    _replace(DATA, json.dumps(data, indent=1, sort_keys=True, ensure_ascii=False) + "\n")
    _replace(DOC, render(data))
    for path in doc_files():
        if path == DOC:
            continue
        text = path.read_text()
        new = refresh_marks(text, data)
        if new != text:
            _replace(path, new)


def main(argv: Iterable[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="entries to run (default: all)")
    ap.add_argument("--list", action="store_true", help="list the entries and exit")
    ap.add_argument("--render", action="store_true", help="re-render only, run nothing")
    args = ap.parse_args(list(argv) if argv is not None else None)
    if args.list:
        for e in ENTRIES:
            needs = f"  (needs {', '.join(e.needs)})" if e.needs else ""
            print(f"{e.name:18} {e.command}{needs}")
        return 0
    unknown = [n for n in args.names if n not in BY_NAME]
    if unknown:
        print(f"results: unknown entries {', '.join(unknown)} (see --list)", file=sys.stderr)
        return 2
    data = load()
    if not args.render:
        for e in [BY_NAME[n] for n in args.names] or list(ENTRIES):
            lack = missing(e)
            if lack:
                print(f"results: {e.name}: skipped, needs {', '.join(lack)}", file=sys.stderr)
                continue
            print(f"results: {e.name}: {e.command}", file=sys.stderr, flush=True)
            try:
                data[e.name] = run(e)
            except (RuntimeError, ValueError, KeyError) as exc:
                print(f"results: {e.name}: failed: {exc}", file=sys.stderr)
                continue
            print(f"results: {e.name}: {data[e.name]['figure']}", file=sys.stderr)
            write(data)  # after each entry: a long run keeps what it measured
    write(data)
    return 0


if __name__ == "__main__":
    sys.exit(main())
