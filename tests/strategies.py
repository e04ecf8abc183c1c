"""Hypothesis strategies shared by the property tests."""

from __future__ import annotations

from hypothesis import strategies as st

coord = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False, allow_infinity=False)
point = st.tuples(coord, coord)
radius = st.floats(min_value=0.2, max_value=5.0)
angle = st.floats(min_value=-3.14159, max_value=3.14159)
unit_draw = st.floats(min_value=0.0, max_value=1.0, exclude_max=True)


@st.composite
def weights(draw: st.DrawFn, min_size: int = 2, max_size: int = 20) -> list[float]:
    """Operator weights: >= 0, summing to 1 (eq 8)."""
    raw = draw(
        st.lists(st.floats(min_value=0.0, max_value=1.0), min_size=min_size, max_size=max_size)
    )
    total = sum(raw)
    if total <= 0.0:
        return [1.0 / len(raw)] * len(raw)
    w = [x / total for x in raw]
    w[-1] = max(0.0, 1.0 - sum(w[:-1]))
    return w


# a radio receiver's arrivals: offsets [us] from a start, repeats and reordering included
arrivals = st.lists(st.integers(min_value=0, max_value=3_000_000), min_size=1, max_size=200)
