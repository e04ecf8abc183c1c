"""The Monte Carlo safety harness: `patrol batch` on a small sample plus every edge case."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from patrol import cli
from patrol.analysis import stats
from patrol.harness import encounters
from patrol.harness.batch import CONFIGS, fly
from patrol.harness.inprocess import InProcess, Perturb
from patrol.wire import scenario as scen
from planner.core import PlannerCore

KEYS = {
    "runs",
    "collision_rate",
    "los_rate",
    "los_rate_upper95",
    "min_sep_p1",
    "min_sep_p5",
    "min_sep_p50",
    "extra_path_mean",
    "emergency_per_run",
    "stuck_rate",
    "undefined_geometry",
}


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = cli.main(["batch", *argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def doc() -> dict:
    # 200 random encounters + every edge case, four configurations, in this process
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "patrol.cli",
            "batch",
            *("--encounters", "200", "--seed", "7"),
            *("--json", "--workers", "2"),
        ],
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    return json.loads(proc.stdout)


def test_json_has_every_key_for_every_configuration(doc: dict) -> None:
    for config in CONFIGS:
        assert set(doc[config]) >= KEYS, config
        assert doc[config]["runs"] == 200
    assert isinstance(doc["rejected_draws"], int)
    cases = doc["edge_cases"]
    assert {"head_on", "perpendicular_tie", "beyond_leader_waypoint", "start_near_path"} <= set(
        cases
    )


def test_default_keeps_separation_on_random_encounters_and_every_edge_case(doc: dict) -> None:
    d = doc["default"]
    assert d["collision_rate"] == 0.0
    assert d["los_rate"] == 0.0
    assert d["stuck_rate"] == 0.0
    assert d["extra_path_mean"] <= 0.05
    for name, case in doc["edge_cases"].items():
        if case["skipped"]:
            continue
        r = case["configs"]["default"]
        assert not r["los"] and not r["collision"] and not r["stuck"], name


def test_unprotected_configuration_collides_and_paper_shows_its_weaknesses(doc: dict) -> None:
    assert doc["none"]["collision_rate"] > 0.0  # the sample really has close encounters
    cases = [c for c in doc["edge_cases"].values() if not c["skipped"]]
    paper = [c["configs"]["paper"] for c in cases]
    assert any(r["undefined_geometry"] > 0 or r["stuck"] for r in paper)
    # head-on: the phantom paths never intersect, the paper declares no conflict
    head_on = doc["edge_cases"]["head_on"]["configs"]["paper"]
    assert head_on["los"] and head_on["emergencies"] > 0


def test_wilson_upper_bound() -> None:
    assert stats.wilson_upper(0, 10_000) == pytest.approx(3.84e-4, rel=0.01)
    assert stats.wilson_upper(5, 10) == pytest.approx(0.763, abs=1e-3)


def test_draws_are_stratified_and_rejections_counted() -> None:
    items, rejected = encounters.generate(400, 3, r_a=1.0, v=(0.5, 0.5))
    assert len(items) == 400 and rejected >= 0
    assert all(e.initial_separation > 1.0 for e in items)

    def angle(e: encounters.Encounter) -> float:
        d1 = (e.uav1.goal[0] - e.uav1.start[0], e.uav1.goal[1] - e.uav1.start[1])
        d2 = (e.uav2.goal[0] - e.uav2.start[0], e.uav2.goal[1] - e.uav2.start[1])
        c = (d1[0] * d2[0] + d1[1] * d2[1]) / (math.hypot(*d1) * math.hypot(*d2))
        return math.degrees(math.acos(max(-1.0, min(1.0, c))))

    near_head_on = sum(angle(e) >= 150.0 - 1e-9 for e in items)
    assert near_head_on >= 0.3 * 400  # the fixed share, plus uniform draws landing there
    assert encounters.generate(50, 3, 1.0, (0.5, 0.5)) == encounters.generate(
        50, 3, 1.0, (0.5, 0.5)
    )


@pytest.mark.patches_cores
def test_early_stop_is_exact() -> None:
    sc = scen.load("paper")
    items, _ = encounters.generate(40, 11, sc.r_a, (0.5, 0.5))
    items += [e for e in encounters.edge_cases(sc.r_a, (0.5, 0.5)) if not e.skip]
    original = InProcess.run_to_rest
    for config in CONFIGS:
        for e in items:
            fast = fly(sc, e, config, Perturb(), 0)
            try:
                InProcess.run_to_rest = lambda self, limit, early_stop=True: original(  # type: ignore[method-assign]
                    self, limit, False
                )
                slow = fly(sc, e, config, Perturb(), 0)
            finally:
                InProcess.run_to_rest = original  # type: ignore[method-assign]
            assert fast.ticks == slow.ticks and fast.stuck == slow.stuck, (config, e)
            assert fast.min_sep == slow.min_sep, (config, e)
            assert fast.emergencies == slow.emergencies and fast.undefined == slow.undefined
            assert fast.extra_path == pytest.approx(slow.extra_path, abs=1e-12)


@pytest.mark.patches_cores
def test_fast_forward_skips_most_quiet_ticks() -> None:
    """The cores' quiet_until lets the harness skip: a crossing flown with early stop
    runs the planner on a small share of its ticks (else the exactness test above
    would pass with a fast-forward that never skips)."""
    sc = scen.load("paper")
    items, _ = encounters.generate(20, 5, sc.r_a, (0.5, 0.5))
    original = PlannerCore.step
    for config in CONFIGS:
        real = total = 0
        for e in items:
            steps = 0

            def counting(self: PlannerCore, now: float, poses: Any) -> Any:
                nonlocal steps
                steps += 1
                return original(self, now, poses)

            PlannerCore.step = counting  # type: ignore[method-assign]
            try:
                r = fly(sc, e, config, Perturb(), 0)
            finally:
                PlannerCore.step = original  # type: ignore[method-assign]
            real += steps
            total += r.ticks
        assert real < 0.5 * total, (config, real, total)


def test_encounters_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "enc.json"
    f.write_text(
        json.dumps(
            [
                {
                    "uav1": {"start": [-4, 0], "goal": [4, 0]},
                    "uav2": {"start": [4, 0], "goal": [-4, 0]},
                },
                {
                    "uav1": {"start": [-4, 0], "goal": [4, 0]},
                    "uav2": {"start": [0, -4], "goal": [0, 4]},
                },
            ]
        )
    )
    code, out, err = run_cli(capsys, "--encounters-file", str(f), "--json", "--workers", "1")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["settings"]["source"] == "file"
    for config in CONFIGS:
        assert doc[config]["runs"] == 2
    assert doc["none"]["collision_rate"] == 1.0  # both fly straight through each other
    assert doc["default"]["los_rate"] == 0.0


SAME_POINT = json.dumps(
    [{"uav1": {"start": [0, 0], "goal": [0, 0]}, "uav2": {"start": [3, 0], "goal": [4, 0]}}]
)


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ("not json", "not valid JSON"),
        ('{"uav1": 1}', "Expected `array`"),
        ('[{"uav1": {"start": [0, 0], "goal": [1, 0]}}]', "uav2"),
        (SAME_POINT, "start equals goal"),
        ("[]", "no encounters"),
    ],
)
def test_bad_encounters_file_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str, needle: str
) -> None:
    f = tmp_path / "bad.json"
    f.write_text(content)
    code, out, err = run_cli(capsys, "--encounters-file", str(f), "--workers", "1")
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("patrol: error: --encounters-file")
    assert needle in lines[0]


def test_missing_file_and_bad_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run_cli(capsys, "--encounters-file", str(tmp_path / "nope.json"))
    assert code == 2 and "cannot read" in err and len(err.strip().splitlines()) == 1
    code, _, err = run_cli(capsys, "--encounters", "-1")
    assert code == 2 and "--encounters" in err
    code, _, err = run_cli(capsys, "--drop", "1.5", "--encounters", "1")
    assert code == 2 and "--drop" in err


def test_human_table_and_perturbations(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run_cli(
        capsys, "--encounters", "5", "--pose-noise", "0.02", "--latency", "0.1", "--workers", "1"
    )
    assert code == 0, err
    assert "perturbations" in out and "default" in out and "edge cases" in out
