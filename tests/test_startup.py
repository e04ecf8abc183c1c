"""Start-up order: the planner joins (declares its token, which the sim waits for) only once
the recorder's subscription reached it, so the first draws are in the log.

In the peer mesh the hub does not route between peers: a recorder the sim already hears may
not be linked to the planner yet, and the planner's t = 0 assignments were then lost (a CI
flake of tests/test_faults.py; planner/node.py)."""

from __future__ import annotations

from pathlib import Path

from patrol import wire
from patrol.log import reader
from tests.procs import Proc, bus, free_port, node_args, sim_args, wait_for


def test_the_planner_joins_after_the_recorder_and_the_first_draws_are_logged(
    tmp_path: Path,
) -> None:
    port = free_port()
    log_path = tmp_path / "start.mcap"
    waits = ["--wait", "onboard/uav1", "--wait", "onboard/uav2", "--wait", "planner/planner"]
    waits += ["--wait", "recorder/recorder"]
    sim = Proc(tmp_path, "sim", "sim", *sim_args(port, "paper", "--speedup", "10", *waits))
    procs = [sim]
    try:
        with bus(port) as b:
            procs.append(
                Proc(
                    tmp_path,
                    "planner",
                    "planner",
                    *node_args(port, "paper", "--wait", "recorder/recorder"),
                )
            )
            wait_for(lambda: "before joining" in procs[1].stderr(), "the planner to wait")
            for u in ("uav1", "uav2"):
                procs.append(
                    Proc(tmp_path, f"onboard {u}", "onboard", *node_args(port, "paper", "--uav", u))
                )
            b.until(lambda: {"onboard/uav1", "onboard/uav2"} <= b.alive, "the onboards")
            b.poll()
            assert "planner/planner" not in b.alive  # no recorder yet: the planner waits
            procs.append(
                Proc(
                    tmp_path,
                    "recorder",
                    "recorder",
                    *node_args(port, "paper", "--log", str(log_path)),
                )
            )
            b.until(lambda: "planner/planner" in b.alive, "the planner to join")
            b.until(lambda: len({a.uav for a in b.assignments()}) == 2, "the first draws")
            heard = [(a.uav, a.stamp) for a in b.assignments()]
    finally:
        codes = {p.name: p.stop() for p in reversed(procs)}
    assert codes["planner"] == 0 and codes["recorder"] == 0, codes
    logged = [
        (r.msg.uav, r.msg.stamp)
        for r in reader.read(log_path).records
        if isinstance(r.msg, wire.Assignment)
    ]
    first = [h for h in heard if h[1] <= min(t for _u, t in heard)]
    assert first and all(h in logged for h in first), (first, logged[:4])


def test_a_planner_whose_recorder_never_comes_says_so_and_exits(tmp_path: Path) -> None:
    port = free_port()
    sim = Proc(tmp_path, "sim", "sim", *sim_args(port, "paper", "--wait", "planner/planner"))
    planner = Proc(
        tmp_path,
        "planner",
        "planner",
        *node_args(port, "paper", "--wait", "recorder/recorder", "--wait-timeout", "1"),
    )
    try:
        assert planner.wait() == 1
    finally:
        planner.stop()
        sim.stop()
    err = planner.stderr().strip().splitlines()
    assert "error: gave up after 1.0 s waiting for ['recorder/recorder']" in err[-2], err
    assert "Traceback" not in planner.stderr()


def test_a_bad_wait_timeout_is_one_line(tmp_path: Path) -> None:
    planner = Proc(tmp_path, "planner", "planner", "--scenario", "paper", "--wait-timeout", "nan")
    assert planner.wait() == 2
    planner.stop()
    assert (
        planner.stderr().strip() == "planner: error: --wait-timeout nan is not a finite number >= 0"
    )


def test_a_wait_name_that_is_not_role_slash_name_is_refused(tmp_path: Path) -> None:
    for module in ("planner", "sim"):
        p = Proc(tmp_path, module, module, "--scenario", "paper", "--wait", "recorder/*")
        assert p.wait() == 2
        p.stop()
        last = p.stderr().strip().splitlines()[-1]
        assert last.endswith("'recorder/*' is not ROLE/NAME (e.g. recorder/recorder)"), last
