"""Every process turns a wrong scenario or option into one line and exit status 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

MODULES = [
    ["sim"],
    ["planner"],
    ["onboard", "--uav", "uav1"],
    ["recorder", "--log", "{tmp}/x.mcap"],
]


BAD = {
    "missing": ["--scenario", "no-such.toml"],
    "unknown-field": ["--scenario", "{tmp}/bad.toml"],
    "duration": ["--duration", "-1"],  # an option of the sim and the recorder only
}
CASES = [
    (module, name)
    for module in MODULES
    for name in BAD
    if name != "duration" or module[0] in ("sim", "recorder")
]


@pytest.mark.parametrize(("module", "case"), CASES, ids=lambda v: v if isinstance(v, str) else v[0])
def test_bad_input_is_one_line(tmp_path: Path, module: list[str], case: str) -> None:
    (tmp_path / "bad.toml").write_text('name = "x"\nr_ss = 1.0\n')
    argv = [a.replace("{tmp}", str(tmp_path)) for a in [*module, *BAD[case]]]
    proc = subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "error:" in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
