"""patrol report: the analysis on a hand-made log with known answers, on a simulated
run (it must agree with the simulator's own statistics), the CLI and its plots, and
bad input (one line, exit 2, no traceback)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from patrol import cli, wire
from patrol.analysis import report
from patrol.harness.inprocess import simulate
from patrol.log import reader
from patrol.log.reader import LogError
from patrol.log.writer import LogWriter
from patrol.wire import Conflict, Pose, Status, Target
from patrol.wire import scenario as scen

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _pose(t: float, uav: str, x: float, y: float) -> Pose:
    return Pose(stamp=t, uav=uav, x=x, y=y, heading=0.0, speed=0.5)


def _status(t: float, uav: str, mode: str) -> Status:
    return Status(stamp=t, uav=uav, mode=mode, target=None, sector=None)  # type: ignore[arg-type]


def _target(
    t: float, uav: str, pt: tuple[float, float], sector: int | None, mode: str = "transit"
) -> Target:
    return Target(stamp=t, uav=uav, target=pt, sector=sector, mode=mode)  # type: ignore[arg-type]


@pytest.fixture()
def handmade(tmp_path: Path) -> Path:
    """A log with every quantity of the report known by hand (paper scenario: r_s 0.5, r_a 1)."""
    path = tmp_path / "hand.mcap"
    sc = scen.paper()
    uav2_x = [2.0, 1.5, 0.9, 0.45, 0.4, 0.8, 1.2, 2.0, 2.0, 2.0, 2.0]
    with LogWriter(path, scen.to_json(sc)) as log:
        for k, x2 in enumerate(uav2_x):
            t = float(k)
            p1 = (1.0, 1.0) if k == 10 else (0.0, 0.0)
            log.write(wire.pose_key("uav1"), _pose(t, "uav1", *p1))
            log.write(wire.pose_key("uav2"), _pose(t, "uav2", x2, 0.0))
            for uav, mode in {
                0: [("uav1", "transit"), ("uav2", "transit")],
                3: [("uav1", "emergency")],
                6: [("uav1", "transit")],
                7: [("uav1", "emergency")],
                8: [("uav1", "hold")],
            }.get(k, []):
                log.write(wire.status_key(uav), _status(t, uav, mode))
            targets = {
                0: [("uav1", (1.0, 1.0), 0, "transit"), ("uav2", (1.0, 1.0), 0, "transit")],
                2: [("uav1", (0.5, 0.5), 0, "yield"), ("uav1", (1.0, 1.0), 0, "transit")],
                4: [("uav1", (3.0, 1.0), 3, "transit")],
                6: [("uav2", (5.0, 5.0), 7, "transit")],
                8: [("uav2", (1.0, 3.0), 1, "transit")],
                9: [("uav1", (1.0, 1.0), 0, "transit")],
            }.get(k, [])
            for uav, pt, sector, mode in targets:
                log.write(wire.target_key(uav), _target(t, uav, pt, sector, mode))
            if k in (1, 5, 8):
                c = Conflict(
                    stamp=t,
                    leader="uav1",
                    follower="uav2",
                    intersection=(0.5, 0.0),
                    event="release" if k == 5 else "start",
                    reason="leader passed" if k == 5 else "",
                )
                log.write(wire.CONFLICT_KEY, c)
    return path


def test_handmade_log_gives_the_numbers_worked_out_by_hand(handmade: Path) -> None:
    rep = report.analyse(report.load(handmade), handmade)
    assert rep.min_separation == pytest.approx(0.4)
    assert rep.min_separation_time == 4.0
    assert rep.min_separation_pair == ["uav1", "uav2"]
    assert rep.time_below_r_s == pytest.approx(2.0)  # samples at t=3 (0.45) and t=4 (0.4)
    assert rep.time_below_r_a == pytest.approx(4.0)  # t=2..5
    assert rep.time_below_d_collision == 0.0
    assert rep.emergency_activations == 2
    assert [(e.uav, e.start, e.end) for e in rep.emergencies] == [
        ("uav1", 3.0, 6.0),
        ("uav1", 7.0, 8.0),
    ]
    assert rep.per_uav["uav1"].time_in_mode["emergency"] == pytest.approx(4.0)
    assert rep.idle_time == {"uav1": pytest.approx(2.0), "uav2": 0.0}
    assert [(c.start, c.release, c.reason) for c in rep.conflicts] == [
        (1.0, 5.0, "leader passed"),
        (8.0, None, "open"),
    ]
    assert rep.conflicts[1].duration == pytest.approx(2.0)  # open until the end of the log
    assert rep.conflict_releases == {"leader passed": 1, "open": 1}
    # uav1: sector 0 visited at 4 (replaced), sector 3 at 9, sector 0 again at 10 (within tolerance)
    # uav2: sector 0 at 6, sector 7 at 8, sector 1 never reached
    assert rep.waypoints_visited == {"uav1": 3, "uav2": 2}
    assert rep.visits_per_sector == [3, 0, 0, 1, 0, 0, 0, 1]
    # sector 0 visits at 4, 6, 10: gaps 2 and 4
    assert rep.revisit_gaps == 2
    assert rep.revisit_gap_mean == pytest.approx(3.0)
    assert rep.revisit_gap_max == pytest.approx(4.0)
    assert rep.revisit_gap_p99 == pytest.approx(2.0 + 2.0 * 0.99)


def test_report_agrees_with_the_simulator(tmp_path: Path) -> None:
    sc = scen.load(str(Path(__file__).parent / "golden" / "crossing.toml"))
    for mode in ("default", "emergency"):
        path = tmp_path / f"{mode}.mcap"
        with LogWriter(path, scen.to_json(sc)) as log:
            st = simulate(sc, mode=mode, duration=20.0, log=log)
        rep = report.analyse(report.load(path), path)
        assert rep.min_separation == pytest.approx(st.min_sep, abs=1e-12)
        assert rep.min_separation_time == pytest.approx(st.min_sep_time)
        assert rep.emergency_activations == st.emergencies
        assert rep.conflicts_started == st.conflicts
        assert sum(rep.visits_per_sector) <= sum(rep.waypoints_visited.values())
        for u, summary in rep.per_uav.items():
            assert summary.path_length == pytest.approx(st.path[u], rel=0.02)
            assert math.fsum(summary.time_in_mode.values()) == pytest.approx(
                rep.end - rep.start, abs=0.2
            )
    assert rep.emergency_activations > 0  # the emergency configuration did exercise it


def test_cli_json_has_the_documented_keys_and_plots_are_pngs(
    handmade: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plots = tmp_path / "plots"
    assert cli.main(["report", str(handmade), "--json", "--plots", str(plots)]) == 0
    doc = json.loads(capsys.readouterr().out)
    for key in (
        "min_separation",
        "time_below_r_s",
        "time_below_r_a",
        "emergency_activations",
        "conflicts",
        "visits_per_sector",
        "revisit_gap_mean",
        "revisit_gap_p99",
        "revisit_gap_max",
        "waypoints_visited",
        "idle_time",
    ):
        assert key in doc, key
    assert doc["min_separation"] == pytest.approx(0.4)
    names = sorted(p.name for p in plots.iterdir())
    assert names == [
        "capture.png",
        "idleness.png",
        "paths.png",
        "separation.png",
        "waypoint_distance.png",
        "weights.png",
    ]
    for p in plots.iterdir():
        data = p.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000


def test_print_report_is_what_patrol_up_calls(
    handmade: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    report.print_report(handmade)
    out = capsys.readouterr().out
    assert "min separation" in out and "0.400 m at t=4.0 s" in out
    assert "revisit gap" in out


def _bad_inputs(tmp_path: Path) -> dict[str, Path]:
    text = tmp_path / "notes.mcap"
    text.write_text("this is not an MCAP file\n" * 10)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    no_contract = tmp_path / "nocontract.mcap"
    with LogWriter(no_contract, scen.to_json(scen.paper())) as log:
        log.write_raw("other/topic", b"{}", 0)
    no_meta = tmp_path / "nometa.mcap"
    from mcap.writer import Writer

    with open(no_meta, "wb") as f:
        w = Writer(f)
        w.start()
        ch = w.register_channel("patrol/uav/uav1/pose", "json", 0)
        w.add_message(ch, log_time=0, publish_time=0, data=b"{}")
        w.finish()
    return {
        "missing": tmp_path / "nope.mcap",
        "text": text,
        "empty": empty,
        "no_contract": no_contract,
        "no_metadata": no_meta,
        "directory": tmp_path,
    }


def test_bad_input_is_a_log_error(tmp_path: Path) -> None:
    for name, path in _bad_inputs(tmp_path).items():
        with pytest.raises((LogError, OSError)) as info:
            report.load(path)
        msg = str(info.value)
        assert "\n" not in msg and msg, name


def test_bad_input_cli_one_line_exit_2_no_traceback(tmp_path: Path) -> None:
    for name, path in _bad_inputs(tmp_path).items():
        proc = subprocess.run(
            [sys.executable, "-m", "patrol.cli", "report", str(path)],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert proc.returncode == 2, (name, proc.stderr)
        assert "Traceback" not in proc.stderr, name
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("patrol: error: "), (name, proc.stderr)
        assert proc.stdout == ""


def test_reading_keeps_contract_records_only(handmade: Path) -> None:
    log = reader.read(handmade)
    assert all(wire.type_of_key(r.topic) is not None for r in log.records)


def test_plots_without_matplotlib_is_one_line(
    handmade: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    # `pip install -e .` has no matplotlib (it is the `plots` extra): --plots must say so
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    assert cli.main(["report", str(handmade), "--plots", str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "patrol[plots]" in err[0]


def test_a_channel_carrying_another_uav_s_poses_is_flagged(tmp_path: Path) -> None:
    """The issue's probe: a log whose `patrol/uav/uav1/pose` carries uav2's poses reported
    "1 UAVs, min separation n/a" (a 0.05 m pass hidden) and the contract check passed it."""
    from patrol.log import contract

    path = tmp_path / "swapped.mcap"
    with LogWriter(path, scen.to_json(scen.paper())) as log:
        for k in range(20):
            t = 0.1 * k
            # uav1's channel carries uav2's poses, 0.05 m from where uav1 would be
            log.write_raw(
                wire.pose_key("uav1"), wire.encode(_pose(t, "uav2", 1.05, 1.0)), int(t * 1e9)
            )
            for u in ("uav1", "uav2"):
                log.write(wire.status_key(u), _status(t, u, "transit"))
                log.write(wire.target_key(u), _target(t, u, (3.0, 3.0), 0))
        after = [0.0] + [1 / 7] * 7
        draw = wire.Assignment(
            stamp=0.0,
            uav="uav1",
            sector=0,
            waypoint=(3.0, 3.0),
            draw=0.1,
            weights_before=[0.125] * 8,
            weights_after=after,
        )
        log.write(wire.ASSIGNMENT_KEY, draw)
    problems = contract.check(path)
    assert any(
        p.startswith("patrol/uav/uav1/pose: 20 messages of another UAV (uav2 20)") for p in problems
    ), problems
    proc = subprocess.run(
        [sys.executable, "-m", "patrol.cli", "report", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert "CONTRACT BROKEN    patrol/uav/uav1/pose: 20 messages of another UAV" in proc.stdout
    doc = json.loads(
        subprocess.run(
            [sys.executable, "-m", "patrol.cli", "report", str(path), "--json"],
            capture_output=True,
            text=True,
            timeout=60,
        ).stdout
    )
    assert doc["contract"] and "another UAV" in doc["contract"][0]


def test_contract_check_of_a_log_with_a_schema_that_is_not_json_is_a_problem(
    tmp_path: Path,
) -> None:
    """The issue's probe: a corrupt schema made contract.check raise JSONDecodeError."""
    from mcap.writer import Writer

    from patrol.log import contract
    from patrol.log.writer import SCENARIO_METADATA

    path = tmp_path / "badschema.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata(SCENARIO_METADATA, {"json": scen.to_json(scen.paper()).decode()})
        sid = w.register_schema("Pose", "jsonschema", b"{not json")
        ch = w.register_channel(wire.pose_key("uav1"), "json", sid)
        w.add_message(ch, log_time=0, publish_time=0, data=wire.encode(_pose(0.0, "uav1", 1, 1)))
        w.finish()
    problems = contract.check(path)
    assert any("schema 'Pose' is not JSON" in p for p in problems), problems


def test_a_status_vouches_for_its_mode_for_a_few_seconds_only() -> None:
    """A stalled link (the secure radio set-up's TLS at heavy loss) leaves a gap in a UAV's
    statuses: the last mode heard counts for STATUS_VOUCHES at most, not the whole gap (a
    UAV that held 0.2 s read as 8 s in hold), and the rest of the gap in no mode."""
    seq = [_status(0.0, "uav1", "transit"), _status(1.0, "uav1", "hold")]
    seq += [_status(9.0, "uav1", "transit"), _status(10.0, "uav1", "transit")]
    modes, _ = report._modes("uav1", seq, 11.0)
    assert modes["hold"] == report.STATUS_VOUCHES
    assert modes["transit"] == pytest.approx(3.0)  # 0-1, 9-10, 10-11
