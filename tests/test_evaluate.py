"""patrol evaluate and its statistics (patrol.analysis.compare): small runs, known numbers."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from patrol import cli
from patrol.analysis import compare, defense


def test_mean_and_95_interval() -> None:
    m, h, n = compare.mean_ci([1.0, 2.0, 3.0, None])
    assert (m, n) == (2.0, 3)
    assert h == pytest.approx(4.303 * 1.0 / math.sqrt(3))  # t_{0.975, 2} s / sqrt(n), s = 1
    assert compare.mean_ci([5.0]) == (5.0, 0.0, 1)
    assert compare.mean_ci([None]) == (None, None, 0)
    assert compare.t975(9) == 2.262


def test_chi_square_tail() -> None:
    assert compare.chi2_sf(3.841, 1) == pytest.approx(0.05, abs=2e-4)
    assert compare.chi2_sf(14.067, 7) == pytest.approx(0.05, abs=2e-4)
    assert compare.chi2_sf(2.0, 2) == pytest.approx(math.exp(-1.0))  # df 2: exp(-x/2)
    assert compare.chi2_sf(0.0, 3) == 1.0
    chk = compare.share_check([30, 10, 60], [0.3, 0.1, 0.6])
    assert chk["max_share_deviation"] == 0.0 and chk["chi2"] == 0.0 and chk["chi2_p"] == 1.0
    chk = compare.share_check([50, 50, 0], [0.5, 0.25, 0.25])
    assert chk["max_share_deviation"] == pytest.approx(0.25)
    assert chk["chi2"] == pytest.approx(0 + 25**2 / 25 + 25**2 / 25)


def test_pareto_front_and_dominance() -> None:
    pts = {"a": (10.0, 0.5), "b": (20.0, 0.9), "c": (15.0, 0.4), "d": (10.0, 0.5)}
    assert compare.pareto_front(pts) == ["a", "d", "b"]  # c is dominated by a
    assert compare.dominates({"x": 1.0, "y": 0.6}, {"x": 1.0, "y": 0.5}, ["x"], ["y"])
    assert not compare.dominates({"x": 1.0, "y": 0.5}, {"x": 1.0, "y": 0.5}, ["x"], ["y"])
    assert not compare.dominates({"x": 2.0, "y": 0.9}, {"x": 1.0, "y": 0.5}, ["x"], ["y"])


def test_evaluate_json_table_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from patrol.harness import evaluate

    plots = tmp_path / "plots"
    args = ["evaluate", "--strategies", "paper,tempo", "--seeds", "2", "--duration", "100"]
    args += ["--warmup", "20", "--taus", "10,20", "--json", "--plots", str(plots)]
    assert cli.main([*args, "--workers", "1"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["seeds"] == [1, 2] and list(doc["strategies"]) == ["paper", "tempo"]
    assert [(r["strategy"], r["seed"]) for r in doc["runs"]] == [
        ("paper", 1),
        ("paper", 2),
        ("tempo", 1),
        ("tempo", 2),
    ]
    for name in ("paper", "tempo"):
        mean = doc["strategies"][name]["mean"]
        for key in defense.figure_keys((10.0, 20.0)):
            assert key in mean
        vals = [r["patrol"]["worst_idleness"] for r in doc["runs"] if r["strategy"] == name]
        assert mean["worst_idleness"] == pytest.approx(sum(vals) / 2)
        assert mean["time_below_r_s"] == 0.0
    assert set(doc["dominates_paper"]) == {"tempo"}
    assert (plots / "pareto.png").read_bytes().startswith(b"\x89PNG")
    table = evaluate.format_table(doc)
    assert "worst_idleness" in table and "capture_watcher_worst_sector_10" in table
    # deterministic: a pool of 2 workers gives the same runs
    assert cli.main([*args, "--workers", "2"]) == 0
    assert json.loads(capsys.readouterr().out)["runs"] == doc["runs"]


@pytest.mark.parametrize(
    ("flags", "needle"),
    [
        (["--strategies", "paper,clever"], "--strategies"),
        (["--strategies", "paper,paper"], "--strategies"),
        (["--seeds", "0"], "--seeds"),
        (["--duration", "50"], "--duration"),  # no start time after warm-up 60 s + tau 60 s
        (["--taus", "a"], "--taus"),
    ],
)
def test_bad_options_are_one_line(flags: list[str], needle: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "patrol.cli", "evaluate", *flags],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert needle in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "Traceback" not in proc.stderr
