"""Planning and setpoint-generation cost: the figures the design quotes, reproducible.

Run ``python -m benchmarks.bench_planning``. Measures, for the default area (300 m × 150 m)
and one ten times larger (each side × √10): the pattern planning time, TOPPRA's planning time
and their sum, each also as a share of the control period (40 ms at 25 Hz); the path length and
TOPPRA's duration against the lower bound length / speed. Then the cost of one
:class:`~companion.trajectory.SetpointGenerator` tick (follow, goto, track_velocity) in µs,
next to a bare Ruckig update.
"""

from __future__ import annotations

import json
import math
import statistics
import time
from collections.abc import Callable
from typing import Any

import ruckig

from avalanche import Geodetic, Parallelogram
from companion.config import SearchConfig, load_search_config
from companion.coverage import Pattern, plan_pattern
from companion.trajectory import PathTrajectory, SetpointGenerator, State, plan_trajectory

HOME = Geodetic(47.4210, 10.9850, 2600.0)
REPEATS = 15


def _median_s(fn: Callable[[], object], repeats: int = REPEATS) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _planning(area: Parallelogram, config: SearchConfig) -> dict[str, float]:
    _, terrain = config.area.resolve(HOME)

    def pattern() -> Pattern:
        return plan_pattern(area, terrain, HOME.alt_m, (0.0, 0.0), config)

    pat = pattern()
    pattern_s = _median_s(pattern)
    toppra_runs = [plan_trajectory(pat, config.limits) for _ in range(REPEATS)]
    toppra_s = statistics.median(t.planning_time_s for t in toppra_runs)
    traj = toppra_runs[0]
    period = config.setpoint_period_s
    lower_bound = pat.length_m / config.limits.speed_m_s
    return {
        "area_m2": area.area_m2,
        "lines": pat.n_lines,
        "grid_points": len(traj.grid_s_m),
        "solved_grid_points": traj.solved_points,
        "pattern_ms": pattern_s * 1e3,
        "toppra_ms": toppra_s * 1e3,
        "total_ms": (pattern_s + toppra_s) * 1e3,
        "toppra_per_control_period": toppra_s / period,
        "total_per_control_period": (pattern_s + toppra_s) / period,
        "path_length_m": pat.length_m,
        "toppra_duration_s": traj.duration_s,
        "lower_bound_s": lower_bound,
        "duration_over_bound": traj.duration_s / lower_bound,
    }


def _per_call_us(traj: PathTrajectory, config: SearchConfig) -> dict[str, float]:
    period = config.setpoint_period_s

    def generator() -> SetpointGenerator:
        return SetpointGenerator(config.limits, period, traj.state_at(0.0), traj.frame_yaw_rad)

    gen = generator()
    gen.start_following(traj)
    ticks = 0
    t0 = time.perf_counter()
    while not gen.finished:
        gen.follow()
        ticks += 1
    follow_us = (time.perf_counter() - t0) / ticks * 1e6

    gen = generator()
    n = 5000
    t0 = time.perf_counter()
    for k in range(n):
        # A new wanted velocity every 25 ticks (about once a second, as flux readings come).
        gen.track_velocity((math.cos(k // 25), math.sin(k // 25), 0.1))
    velocity_us = (time.perf_counter() - t0) / n * 1e6

    gen = generator()
    target = State((60.0, 40.0, -15.0))
    t0 = time.perf_counter()
    for _ in range(n):
        gen.goto(target)
    goto_us = (time.perf_counter() - t0) / n * 1e6

    otg, inp, out = ruckig.Ruckig(3, period), ruckig.InputParameter(3), ruckig.OutputParameter(3)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [3.5, 3.5, 1.5], [1.4] * 3, [2.8] * 3
    inp.current_position, inp.current_velocity = [0.0] * 3, [0.0] * 3
    inp.current_acceleration, inp.target_velocity = [0.0] * 3, [0.0] * 3
    t0 = time.perf_counter()
    for k in range(n):
        inp.target_position = [float(k % 50), 2.0, 1.0]  # a new calculation every tick
        otg.update(inp, out)
        out.pass_to_input(inp)
    ruckig_us = (time.perf_counter() - t0) / n * 1e6
    return {
        "follow_us": follow_us,
        "follow_ticks": ticks,
        "track_velocity_us": velocity_us,
        "goto_us": goto_us,
        "bare_ruckig_update_us": ruckig_us,
    }


def run() -> dict[str, Any]:
    """All figures, as a JSON-ready dict."""
    config = load_search_config()
    area, _ = config.area.resolve(HOME)
    scale = math.sqrt(10.0)
    big = Parallelogram.from_corners([(n * scale, e * scale) for n, e in area.corners_ne_m])
    _, terrain = config.area.resolve(HOME)
    traj = plan_trajectory(
        plan_pattern(area, terrain, HOME.alt_m, (0.0, 0.0), config), config.limits
    )
    return {
        "control_period_ms": config.setpoint_period_s * 1e3,
        "default_area": _planning(area, config),
        "area_x10": _planning(big, config),
        "setpoint_generator": _per_call_us(traj, config),
    }


def _print(results: dict[str, Any]) -> None:
    period = results["control_period_ms"]
    for name in ("default_area", "area_x10"):
        r = results[name]
        print(
            f"{name:>12}: {r['area_m2'] / 1e4:6.1f} ha, {r['lines']} lines, "
            f"{r['path_length_m']:7.0f} m; pattern {r['pattern_ms']:5.1f} ms + TOPPRA "
            f"{r['toppra_ms']:5.1f} ms ({r['solved_grid_points']} of {r['grid_points']} grid "
            f"points solved) = {r['total_ms']:5.1f} ms "
            f"= {r['total_per_control_period']:.2f} control periods of {period:.0f} ms; "
            f"duration {r['toppra_duration_s']:.0f} s vs length/speed {r['lower_bound_s']:.0f} s "
            f"(×{r['duration_over_bound']:.2f})"
        )
    g = results["setpoint_generator"]
    print(
        f"SetpointGenerator per tick: follow {g['follow_us']:.1f} µs "
        f"({g['follow_ticks']} ticks), track_velocity {g['track_velocity_us']:.1f} µs, "
        f"goto {g['goto_us']:.1f} µs; a bare Ruckig update {g['bare_ruckig_update_us']:.1f} µs"
    )
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    _print(run())
