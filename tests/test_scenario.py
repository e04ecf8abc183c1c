"""Scenario files: a wrong file is a one-line error naming the field."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from patrol.cli import main
from patrol.wire import scenario

GOOD = """
name = "small"
r_a = 1.0
r_s = 0.5
d_collision = 0.3
seed = 4
duration = 10.0

[region.grid]
rows = 2
cols = 3
cell = 2.0
exclude = [[0, 0]]

[[vehicles]]
id = "a"
start = [0.5, 0.5]

[[vehicles]]
id = "b"
start = [3.5, 5.5]
heading = 3.14
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_builtin_paper() -> None:
    sc = scenario.load("paper")
    assert sc.vehicle_ids() == ["uav1", "uav2"]
    assert sc.r_s < sc.r_a and sc.d_collision < sc.r_s
    assert all(v.turn_rate is None for v in sc.vehicles)  # paper: instantaneous heading


def test_toml_file(tmp_path: Path) -> None:
    sc = scenario.load(str(write(tmp_path, GOOD)))
    assert sc.name == "small"
    assert len(sc.sectors()) == 5
    assert sc.sectors()[0] == (1.0, 3.0)  # row 0, column 1: (0,0) is excluded


def test_json_roundtrip_through_the_log_metadata() -> None:
    sc = scenario.load("paper")
    back = scenario.from_json(scenario.to_json(sc))
    assert back.sectors() == sc.sectors()
    assert back.initial_weights() == sc.initial_weights()


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda t: t.replace("r_s = 0.5", "r_ss = 0.5"), "r_ss"),
        (lambda t: t.replace("rows = 2", 'rows = "two"'), "rows"),
        (lambda t: t.replace("r_s = 0.5", "r_s = 2.0"), "r_s"),
        (lambda t: t.replace("exclude = [[0, 0]]", "exclude = [[5, 5]]"), "exclude"),
        (lambda t: "weights = [0.5, 0.5, 0.5, 0.0, 0.0]\n" + t, "sum to"),
        (lambda t: "weights = [0.2, 0.2, 0.2, 0.2]\n" + t, "4 weights for 5"),
        (lambda t: "weights = [-0.2, 0.4, 0.4, 0.2, 0.2]\n" + t, "weights[0]"),
        (lambda t: t.replace('id = "b"', 'id = "a"'), "duplicate"),
        (lambda t: t.replace("cell = 2.0", "cell = -1.0"), "cell"),
        (lambda t: t.replace("[region.grid]", "[region.grdi]"), "grdi"),
        (lambda t: t + "\n[scripted]\nzz = [[1.0, 1.0]]\n", "zz"),
        (lambda t: t.replace("name =", "name ="[:-1]), "TOML"),
    ],
)
def test_bad_file_names_the_problem(tmp_path: Path, edit, needle: str) -> None:  # type: ignore[no-untyped-def]
    p = write(tmp_path, edit(GOOD))
    with pytest.raises(scenario.ScenarioError) as exc:
        scenario.load(str(p))
    msg = str(exc.value)
    assert needle in msg
    assert "\n" not in msg


def test_missing_file() -> None:
    with pytest.raises(scenario.ScenarioError, match="no such file or built-in"):
        scenario.load("no-such-scenario.toml")


def test_cli_prints_one_line_and_no_traceback(tmp_path: Path) -> None:
    p = write(tmp_path, GOOD.replace("r_s = 0.5", "rs = 0.5"))
    proc = subprocess.run(
        [sys.executable, "-m", "patrol.cli", "simulate", "--scenario", str(p), "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("patrol: error:")
    assert "rs" in lines[0] and "Traceback" not in proc.stderr


def test_cli_rejects_a_bad_duration(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--duration", "-5"]) == 2
    assert "--duration" in capsys.readouterr().err
