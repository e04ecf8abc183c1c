"""The opt-in mypyc build (patrol.runtime.native): compiled cores decide exactly as the sources.

On the default install (pure Python: CI, the docker image) only the source-first switch is
tested and the rest is skipped. On a tree built with ``PATROL_MYPYC=1 pip install -e .``
every test here runs and fails on any difference: the logs of ``patrol simulate`` byte for
byte, the golden logs message for message, ``patrol batch``'s JSON but its wall time.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from patrol.log import reader
from patrol.runtime import native
from tests.golden import rerecord

ROOT = Path(__file__).resolve().parent.parent
COMPILED = native.compiled_modules()
compiled_only = pytest.mark.skipif(
    not COMPILED, reason="no mypyc build in this tree (PATROL_MYPYC=1 pip install -e .)"
)


def _patrol(args: list[str], pure: bool) -> str:
    env = dict(os.environ, PATROL_PURE="1" if pure else "0")
    out = subprocess.run(
        [sys.executable, "-m", "patrol.cli", *args],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    return out.stdout


def test_pure_env_loads_every_listed_module_from_its_source() -> None:
    code = (
        "from patrol.runtime import native; native.honour_pure_env(); "
        "import importlib; "
        "print(all(importlib.import_module(m).__file__.endswith('.py') for m in native.MODULES),"
        " native.describe(), sep=';')"
    )
    env = dict(os.environ, PATROL_PURE="1")
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "True;pure Python"
    for rel in native.source_paths():
        assert (ROOT / rel).is_file(), rel


@compiled_only
def test_the_build_is_whole() -> None:
    # a partial build mixes compiled and source modules of one group: rebuild
    assert list(native.MODULES) == COMPILED
    # and built from the sources as they are (else the compiled runs fly older code)
    assert native.stale_modules() == []


SIMULATE = {
    "team16": ["--scenario", "team16", "--duration", "120"],
    "team16-emergency": ["--scenario", "team16", "--mode", "emergency", "--duration", "60"],
    "team8-paper": ["--scenario", "team8", "--mode", "paper", "--duration", "120"],
    "team4": ["--scenario", "team4", "--duration", "120"],
    "three_uavs": ["--scenario", "three_uavs", "--duration", "120"],
    "fig5": ["--scenario", "fig5", "--duration", "120"],
    "paper": ["--scenario", "paper", "--duration", "120"],
    "crossing-emergency": [
        *("--scenario", str(ROOT / "tests/golden/crossing.toml")),
        *("--mode", "emergency", "--duration", "30"),
    ],
}


@compiled_only
@pytest.mark.parametrize("name", list(SIMULATE))
def test_simulate_log_is_byte_identical_compiled_and_pure(tmp_path: Path, name: str) -> None:
    logs = {}
    for pure in (False, True):
        path = tmp_path / f"{'pure' if pure else 'compiled'}.mcap"
        out = _patrol(["simulate", *SIMULATE[name], "--log", str(path)], pure)
        assert ("pure Python" if pure else "mypyc-compiled cores") in out.splitlines()[0]
        logs[pure] = path.read_bytes()
    assert logs[False] == logs[True]


@compiled_only
@pytest.mark.parametrize("name", list(rerecord.GOLDEN))
def test_compiled_cores_record_the_golden_logs(tmp_path: Path, name: str) -> None:
    """This process runs the compiled cores: recorded again, each golden log has the
    committed one's messages, in order and equal (not only within replay's 1e-9)."""
    path = rerecord.record(name, *rerecord.GOLDEN[name], out=tmp_path)
    new, old = reader.read(path), reader.read(rerecord.HERE / f"{name}.mcap")
    assert new.bad == old.bad == 0
    assert new.records == old.records


BATCH = {
    "pairwise-perturbed": [
        *("--encounters", "40", "--seed", "1"),
        *("--pose-noise", "0.02", "--latency", "0.2", "--drop", "0.3"),
    ],
    "team6": ["--team", "6", "--encounters", "4", "--seed", "2"],
    # from SWEEP_FROM UAVs the compiled team view sweeps (onboard.neighbours), pure is numpy
    "team32": ["--team", "32", "--encounters", "2", "--seed", "2"],
}


@compiled_only
@pytest.mark.parametrize("name", list(BATCH))
def test_batch_results_are_identical_compiled_and_pure(name: str) -> None:
    # compiled: in 2 spawned workers; pure: in the patrol process itself (--workers 1), where
    # PATROL_PURE is certain to apply (a batch's results do not depend on its workers)
    res = [
        json.loads(_patrol(["batch", *BATCH[name], "--workers", w, "--json"], pure))
        for w, pure in (("2", False), ("1", True))
    ]
    for r, workers in zip(res, (2, 1), strict=True):
        assert r["settings"].pop("wall_s") > 0
        assert r["settings"].pop("workers") == workers
    assert res[0] == res[1]
