"""mission.png: the map of a mission and each victim close up (matplotlib, after landing).

Imported by :func:`companion.report.write_outputs` only when it draws, so that no flight waits
for matplotlib at start-up.
"""

import pathlib
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only: no display on a companion computer or in CI

import matplotlib.pyplot as plt
from matplotlib.patches import Circle, Polygon

from companion.report import MissionReport, PlotData, VictimReport, write_atomic

INSETS = 6
"""Victims shown close up below the map (the first ones found)."""
INSET_HALF_M = 2.0


def _inset(ax: Any, v: VictimReport) -> None:
    """One victim close up: the estimate, its 95 % circle, the truth if known."""
    n, e, _ = v.estimate_ned_m
    ax.add_patch(Circle((0.0, 0.0), v.uncertainty_m, fc="none", ec="#c0392b", lw=1.2))
    ax.plot(0.0, 0.0, "x", color="#c0392b", ms=8, mew=2)
    title = f"{v.id}: ±{v.uncertainty_m:.2f} m (95 %)"
    if v.truth_ned_m is not None:
        tn, te, _ = v.truth_ned_m
        ax.plot(te - e, tn - n, "o", mfc="none", mec="#27ae60", ms=9, mew=2)
        err = v.error()
        title += f"\noff {err['horizontal']:.2f} m" if err else ""  # two lines: insets are narrow
    half = max(INSET_HALF_M, 1.1 * v.uncertainty_m)
    ax.set_xlim(-half, half)
    ax.set_ylim(-half, half)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.4)
    ax.tick_params(labelsize=7)
    ax.set_title(title, fontsize=8)


def plot(path: pathlib.Path, report: MissionReport, data: PlotData) -> None:
    """mission.png: the area, the pattern, the flown track, flux arrows, the holes, estimates
    vs truth; below, each victim close up (metres from the estimate; circle: its 95 % radius)."""
    fig = plt.figure(figsize=(10, 9.5), dpi=110)
    ax = fig.add_axes((0.08, 0.30, 0.9, 0.65))
    _close_ups(fig, report)
    _area_and_paths(ax, data)
    _flux(ax, data)
    _holes(ax, report)
    _victims(ax, report)
    ax.plot(0, 0, "^", color="k", ms=8, label="home")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_title(
        f"{report.outcome}: {len(report.victims)}/{report.expected_victims} victims, "
        f"{report.mission_time_s:.0f} s"
    )
    ax.legend(loc="upper left", fontsize=8, framealpha=0.9)
    write_atomic(path, lambda p: fig.savefig(p, format="png"))
    plt.close(fig)


def _close_ups(fig: Any, report: MissionReport) -> None:
    """Below the map: the first :data:`INSETS` victims, each close up."""
    shown = report.victims[:INSETS]
    if shown:
        truth = "; green: the truth" if any(v.truth_ned_m is not None for v in shown) else ""
        fig.text(
            0.08,
            0.245,
            f"Close up, metres from each estimate: the circle is its 95 % radius{truth}",
            fontsize=8,
        )
    for i, v in enumerate(shown):
        width = 0.9 / INSETS
        _inset(fig.add_axes((0.08 + i * width + 0.01, 0.04, width - 0.03, 0.18)), v)


def _area_and_paths(ax: Any, data: PlotData) -> None:
    """The search area, the planned pattern and the flown track."""
    corners = [(e, n) for n, e in data.area.corners_ne_m]
    ax.add_patch(
        Polygon(
            corners, closed=True, fill=True, fc="#eef4fb", ec="#4a78b0", lw=1.5, label="search area"
        )
    )
    if data.planned_ne_m:
        pe = [p[1] for p in data.planned_ne_m]
        pn = [p[0] for p in data.planned_ne_m]
        ax.plot(pe, pn, color="#9bb7d4", lw=1.0, ls="--", label="planned pattern")
    if data.track_ne_m:
        ax.plot(
            [p[1] for p in data.track_ne_m],
            [p[0] for p in data.track_ne_m],
            color="#1f3b5c",
            lw=1.2,
            label="flown track",
        )


def _flux(ax: Any, data: PlotData) -> None:
    """The flux axis where the receiver was followed. It has no sign (457 kHz): drawn as a
    headless segment through the reading's position."""
    if not data.flux:
        return
    ax.quiver(
        [f[1] for f in data.flux],
        [f[0] for f in data.flux],
        [f[3] for f in data.flux],
        [f[2] for f in data.flux],
        color="#d9822b",
        scale=40,
        width=0.0025,
        headwidth=0,
        headlength=0,
        headaxislength=0,
        pivot="middle",
        label="flux axis where tracked",
    )


def _holes(ax: Any, report: MissionReport) -> None:
    """The parts of the area the flown track left uncovered."""
    for i, hole in enumerate(report.holes):
        ax.add_patch(
            Polygon(
                [(e, n) for n, e in hole.polygon_ne_m],
                closed=True,
                fc="#e74c3c",
                ec="#922b21",
                alpha=0.35,
                lw=1.0,
                label="uncovered (hole)" if i == 0 else None,
            )
        )


def _victims(ax: Any, report: MissionReport) -> None:
    """Each estimate with its 95 % radius and number, and the truth where it is known."""
    for v in report.victims:
        n, e, _ = v.estimate_ned_m
        ax.add_patch(Circle((e, n), max(v.uncertainty_m, 0.5), fc="none", ec="#c0392b", lw=1.2))
        ax.plot(e, n, "x", color="#c0392b", ms=8, mew=2)
        ax.annotate(f"{v.id}", (e, n), textcoords="offset points", xytext=(6, 6), color="#c0392b")
        if v.truth_ned_m is not None:
            tn, te, _ = v.truth_ned_m
            ax.plot(te, tn, "o", mfc="none", mec="#27ae60", ms=9, mew=2)
    ax.plot([], [], "x", color="#c0392b", label="estimate (circle: 95 % radius)")
    if any(v.truth_ned_m is not None for v in report.victims):
        ax.plot([], [], "o", mfc="none", mec="#27ae60", label="truth")
