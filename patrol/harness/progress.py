"""Progress bars for long runs (``patrol batch``, ``patrol simulate``), with tqdm.

A bar, with the rate and an estimate of the time left, goes to stderr only
when stdout and stderr are both terminals and the output is not ``--json``:
piped or redirected output and machine-readable output get nothing extra.
It appears only once a run has taken ``DELAY`` seconds (environment
``PATROL_PROGRESS_DELAY`` to change it), so short runs print exactly what they
printed before, and it is erased when the run ends. The bar is drawn around the work; the
work itself never looks at it (results do not depend on it).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

DELAY = 1.0  # [s] wall before a bar appears


def _delay() -> float:
    try:
        d = float(os.environ.get("PATROL_PROGRESS_DELAY", DELAY))
    except ValueError:
        return DELAY
    return d if d >= 0.0 else DELAY


def wanted(json_output: bool = False) -> bool:
    """Whether to draw a bar: a terminal on stdout and stderr, and not --json."""
    if json_output:
        return False
    try:
        return sys.stdout.isatty() and sys.stderr.isatty()
    except (AttributeError, ValueError):  # replaced or closed streams
        return False


class _Quiet:
    """A bar that draws nothing (the same calls as tqdm's)."""

    n = 0.0

    def update(self, k: float = 1) -> None:
        self.n += k


@contextmanager
def bar(total: float, desc: str, unit: str, enabled: bool, **kw: Any) -> Iterator[Any]:
    """A tqdm bar on stderr when `enabled`, else one that draws nothing."""
    if not enabled:
        yield _Quiet()
        return
    from tqdm import tqdm

    with tqdm(
        total=total,
        desc=desc,
        unit=unit,
        delay=_delay(),
        file=sys.stderr,
        dynamic_ncols=True,
        leave=False,
        **kw,
    ) as t:
        yield t
