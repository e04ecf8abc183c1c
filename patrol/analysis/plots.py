"""PNG figures of a run log, as in the paper: paths (Fig 5a), separation (Fig 5b),
distance to waypoint (Fig 6) and the sector weights over time.

matplotlib is imported inside the functions (Agg backend), so importing this
module costs nothing. Maps are drawn north up, east right (x north, y east).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from patrol import wire
from patrol.analysis.series import Series, series
from patrol.log.reader import Log
from patrol.wire.scenario import LogScenario


def _plt() -> Any:
    try:
        import matplotlib
    except ImportError:
        from patrol.errors import UserError

        raise UserError(
            "--plots needs matplotlib, an optional dependency: pip install 'patrol[plots]' "
            "(from a checkout: .venv/bin/pip install -e '.[plots]')"
        ) from None

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _grid(ax: Any, sc: LogScenario) -> None:
    """Grid lines, the base (excluded cells) and the sector waypoints with their indices."""
    grid = sc.region.grid
    if grid:
        rows, cols, cell = grid.rows, grid.cols, grid.cell
        ox, oy = grid.origin
        for r in range(rows + 1):
            ax.plot([oy, oy + cols * cell], [ox + r * cell] * 2, color="0.8", lw=0.8, zorder=0)
        for c in range(cols + 1):
            ax.plot([oy + c * cell] * 2, [ox, ox + rows * cell], color="0.8", lw=0.8, zorder=0)
        for i, (r, c) in enumerate(grid.exclude):
            ax.add_patch(
                _rect(oy + c * cell, ox + r * cell, cell, label="base" if i == 0 else None)
            )
    sectors = sc.sectors()
    if sectors:
        ax.scatter(
            [p[1] for p in sectors],
            [p[0] for p in sectors],
            marker="x",
            color="k",
            s=30,
            label="sector waypoints",
            zorder=2,
        )
        for k, p in enumerate(sectors):
            ax.annotate(str(k), (p[1], p[0]), textcoords="offset points", xytext=(4, 4), fontsize=8)


def _rect(x: float, y: float, size: float, label: str | None) -> Any:
    from matplotlib.patches import Rectangle

    return Rectangle((x, y), size, size, color="0.85", hatch="//", fill=True, label=label, zorder=0)


def plot_paths(log: Log, s: Series, path: Path) -> None:
    """Fig 5a: each UAV's path over the grid, with base, waypoints and conflict points."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    _grid(ax, log.scenario)
    for u in s.uavs:
        pts = [p for p in s.positions[u] if p is not None]
        if not pts:
            continue
        (line,) = ax.plot([p[1] for p in pts], [p[0] for p in pts], lw=1.2, label=u)
        ax.plot(pts[0][1], pts[0][0], "o", color=line.get_color(), ms=6)
        ax.plot(pts[-1][1], pts[-1][0], "s", color=line.get_color(), ms=6)
    starts = [
        r.msg for r in log.records if isinstance(r.msg, wire.Conflict) and r.msg.event == "start"
    ]
    if starts:
        ax.scatter(
            [c.intersection[1] for c in starts],
            [c.intersection[0] for c in starts],
            marker="*",
            s=80,
            color="tab:red",
            label="conflict (intersection)",
            zorder=3,
        )
    ax.set_aspect("equal")
    ax.set_xlabel("y east [m]")
    ax.set_ylabel("x north [m]")
    ax.set_title("Paths (o start, square end)")
    ax.legend(loc="upper left", fontsize=8, bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_separation(log: Log, s: Series, path: Path) -> None:
    """Fig 5b: minimum pair separation over time with the r_s and r_a lines."""
    plt = _plt()
    sc = log.scenario
    fig, ax = plt.subplots(figsize=(8, 4))
    pts = [(t, d) for t, d in zip(s.times, s.separation, strict=True) if math.isfinite(d)]
    ax.plot([p[0] for p in pts], [p[1] for p in pts], lw=1.2, label="separation")
    for name, value, style in (
        ("r_a", sc.r_a, "--"),
        ("r_s", sc.r_s, ":"),
        ("d_collision", sc.d_collision, "-."),
    ):
        ax.axhline(value, ls=style, color="k", lw=1, label=f"{name} = {value} m")
    for r in log.records:
        if isinstance(r.msg, wire.Status) and r.msg.mode == "emergency":
            ax.axvline(r.msg.stamp, color="tab:red", alpha=0.15, lw=1)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("separation [m]")
    ax.set_ylim(bottom=0.0)
    ax.set_title("Separation (red: a UAV in emergency)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_waypoint_distance(log: Log, s: Series, path: Path) -> None:
    """Fig 6: each UAV's distance to its current waypoint, with the tolerance."""
    plt = _plt()
    n = max(1, len(s.uavs))
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.6 * n), sharex=True, squeeze=False)
    tol = log.scenario.waypoint_tolerance
    for ax, u in zip(axes[:, 0], s.uavs, strict=False):
        changes = s.waypoint_changes.get(u, [])
        ts, ds = [], []
        j = -1
        for t, p in zip(s.times, s.positions[u], strict=True):
            while j + 1 < len(changes) and changes[j + 1][0] <= t:
                j += 1
            if j < 0 or p is None:
                continue
            wp = changes[j][1]
            ts.append(t)
            ds.append(math.hypot(p[0] - wp[0], p[1] - wp[1]))
        ax.plot(ts, ds, lw=1.2)
        ax.axhline(tol, ls="--", color="k", lw=1, label=f"tolerance {tol} m")
        for t, _wp, _sector in changes:
            ax.axvline(t, color="0.7", lw=0.6)
        ax.set_ylabel(f"{u} to waypoint [m]")
        ax.legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("t [s] (grey: new waypoint)")
    fig.suptitle("Distance to waypoint")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_weights(log: Log, s: Series, path: Path) -> None:
    """The sector weights (eqs 4-8) after every draw, as steps."""
    plt = _plt()
    init = log.scenario.initial_weights()
    assigns = [r.msg for r in log.records if isinstance(r.msg, wire.Assignment)]
    t0 = s.times[0] if s.times else 0.0
    t_end = s.times[-1] if s.times else t0
    times = [t0] + [float(a.stamp) for a in assigns] + [t_end]
    rows = [init or (list(assigns[0].weights_before) if assigns else [])]
    rows += [list(a.weights_after) for a in assigns]
    rows.append(rows[-1])
    fig, ax = plt.subplots(figsize=(8, 4))
    n = max((len(r) for r in rows), default=0)
    for k in range(n):
        ax.step(times, [r[k] if k < len(r) else math.nan for r in rows], where="post", label=f"{k}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("weight")
    ax.set_title("Sector weights after each draw")
    ax.legend(title="sector", fontsize=7, ncol=2, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


PLOTS = {
    "paths.png": plot_paths,
    "separation.png": plot_separation,
    "waypoint_distance.png": plot_waypoint_distance,
    "weights.png": plot_weights,
}


def write_all(
    log: Log,
    directory: str | Path,
    warmup: float = 60.0,
    taus: Sequence[float] = (10.0, 20.0, 30.0, 60.0),
) -> list[Path]:
    """Write every figure into `directory` (created if needed); returns the paths."""
    from patrol.analysis import defense_plots

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    s = series(log)
    written = []
    for name, fn in PLOTS.items():
        p = out / name
        fn(log, s, p)
        written.append(p)
    sectors = [(float(p[0]), float(p[1])) for p in log.scenario.sectors()]
    rho = log.scenario.rho
    plt = _plt()
    defense_plots.plot_idleness(
        s.times, s.positions, sectors, rho, warmup, out / "idleness.png", plt
    )
    defense_plots.plot_capture(
        s.times, s.positions, sectors, rho, warmup, taus, out / "capture.png", plt
    )
    written += [out / "idleness.png", out / "capture.png"]
    return written
