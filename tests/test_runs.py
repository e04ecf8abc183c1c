"""The runs on this machine (patrol.runtime.runs): found by id, prefix, or as the only one."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from patrol.runtime import runs, zenoh_config


@pytest.fixture(autouse=True)
def runs_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    d = tmp_path / "runs"
    monkeypatch.setenv("PATROL_RUNS_DIR", str(d))
    return d


def _run(run: str, hub: str, pid: int | None = None, started: float = 0.0) -> runs.Run:
    return runs.Run(run=run, hub=hub, pid=os.getpid() if pid is None else pid, started=started)


def test_no_run_is_none_and_one_run_is_found_without_a_name() -> None:
    assert runs.find(None) is None
    with runs.registered(_run("1a2b3c4d", "tcp/127.0.0.1:40001")):
        found = runs.find(None)
        assert found is not None and found.hub == "tcp/127.0.0.1:40001"
    assert runs.find(None) is None  # unregistered at the end of the block


def test_several_runs_need_a_name_and_the_error_lists_them() -> None:
    a, b = (
        _run("aaaa1111", "tcp/127.0.0.1:40001", started=1.0),
        _run("bbbb2222", "tcp/127.0.0.1:40002", started=2.0),
    )
    with runs.registered(a), runs.registered(b):
        with pytest.raises(runs.RunsError) as exc:
            runs.find(None)
        assert "aaaa1111" in str(exc.value) and "bbbb2222" in str(exc.value)
        assert "--run" in str(exc.value) and "\n" not in str(exc.value)
        assert runs.find("bbbb2222") == b
        assert runs.find("aaaa") == a  # a prefix
        with pytest.raises(runs.RunsError, match="no such run"):
            runs.find("cccc")


def test_a_run_whose_launcher_died_is_stale_and_removed(runs_dir: Path) -> None:
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    pid = int(dead.stdout)
    with runs.registered(_run("deadbeef", "tcp/127.0.0.1:40003", pid=pid)) as path:
        assert runs.running() == []
        assert not path.exists()


def test_a_half_written_file_is_not_a_run(runs_dir: Path) -> None:
    runs.folder()
    (runs_dir / "junk.json").write_text("{not json")
    assert runs.running() == []


def test_a_secure_process_never_joins_a_run_without_the_profile() -> None:
    """A recorder given --secure DIR and no endpoint, on a machine where a development
    `patrol up` flies, connects as its profile says, not in plain TCP to that run's hub."""
    bus = zenoh_config.BusConfig(secure="profile")
    with runs.registered(_run("1a2b3c4d", "tcp/127.0.0.1:40001")):
        assert runs.join(bus, None, named=False) == (bus, None)
        plain = zenoh_config.BusConfig()
        joined, run = runs.join(plain, None, named=False)
        assert run is not None and joined.connect == ("tcp/127.0.0.1:40001",)
