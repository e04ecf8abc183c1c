"""Progress bars: on a terminal `patrol batch` and `patrol simulate` show one (with the time
left); piped output and --json get nothing extra. The terminal is a real pseudo-terminal."""

from __future__ import annotations

import fcntl
import os
import pty
import select
import struct
import subprocess
import sys
import termios

from tests.procs import DEADLINE


def _on_terminal(*argv: str) -> tuple[int, str]:
    """Run `patrol ARGV` with stdout and stderr on a pseudo-terminal; (status, what it showed)."""
    master, slave = pty.openpty()
    # a terminal of 40 rows x 120 columns (a fresh pty has 0 x 0: nothing would fit)
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
    env = {**os.environ, "PATROL_PROGRESS_DELAY": "0"}
    p = subprocess.Popen(
        [sys.executable, "-m", "patrol.cli", *argv],
        stdin=subprocess.DEVNULL,
        stdout=slave,
        stderr=slave,
        env=env,
    )
    os.close(slave)
    chunks = []
    try:
        while True:
            ready, _, _ = select.select([master], [], [], DEADLINE)
            if not ready:
                raise AssertionError(f"patrol {argv}: no output for {DEADLINE} s")
            try:
                data = os.read(master, 65536)
            except OSError:  # EIO: the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
    finally:
        os.close(master)
        rc = p.wait(DEADLINE)
    return rc, b"".join(chunks).decode(errors="replace")


def test_batch_shows_a_bar_on_a_terminal() -> None:
    rc, shown = _on_terminal("batch", "--encounters", "40", "--workers", "1")
    assert rc == 0, shown
    assert "batch:" in shown and ("run/s" in shown or "s/run" in shown), shown
    assert "<" in shown  # tqdm's elapsed<left
    assert "config" in shown and "default" in shown  # and then the tables, as without a bar


def test_batch_json_on_a_terminal_has_no_bar() -> None:
    rc, shown = _on_terminal("batch", "--encounters", "20", "--workers", "1", "--json")
    assert rc == 0, shown
    assert "batch:" not in shown and "run/s" not in shown
    assert shown.lstrip().startswith("{")


def test_simulate_shows_a_bar_on_a_terminal_and_not_when_piped() -> None:
    rc, shown = _on_terminal("simulate", "--duration", "600")
    assert rc == 0, shown
    assert "simulate:" in shown and "<" in shown, shown
    assert "simulated 600.0 s" in shown
    piped = subprocess.run(
        [sys.executable, "-m", "patrol.cli", "simulate", "--duration", "600"],
        capture_output=True,
        text=True,
        env={**os.environ, "PATROL_PROGRESS_DELAY": "0"},
        timeout=DEADLINE,
    )
    assert piped.returncode == 0 and piped.stderr == ""
    assert piped.stdout.startswith("simulated 600.0 s")
