"""The example scenario files load and fly; three UAVs are handled (nothing assumes two)."""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest

from patrol.harness.inprocess import simulate
from patrol.wire import scenario

EXAMPLES = sorted(scenario.EXAMPLES.glob("*.toml"))


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_example_scenario_flies_without_collision(path: Path) -> None:
    sc = scenario.load(str(path))
    st = simulate(msgspec.structs.replace(sc, duration=min(sc.duration, 120.0)))
    assert st.min_sep > sc.d_collision
    assert all(d > 0.0 for d in st.path.values())


def test_there_is_a_three_uav_example() -> None:
    assert any(len(scenario.load(str(p)).vehicles) >= 3 for p in EXAMPLES)


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_examples_load_by_name(path: Path) -> None:
    """`--scenario fig5` works from an installed wheel, with no checkout at hand."""
    assert scenario.load(path.stem) == scenario.load(str(path))
    assert path.stem in scenario.names()
