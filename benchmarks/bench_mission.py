"""Whole missions: wall time, simulated seconds per wall second, mission time vs its bound.

Run ``python -m benchmarks.bench_mission``. Flies ``companion sim --fast`` (the SITL and the
companion as two processes in lockstep over UDP) on the default avalanche for a few seeds and
reports, per run: wall time and the sim/wall ratio; the mission time against a lower bound —
each phase's flown distance at that phase's top speed (the pattern, transits and return at the
horizontal speed limit, approaches at the approach speed limit, fine searches at their speed)
plus the climb to take-off height and the descent to land; peak memory of the companion
process and of the SITL process.
"""

from __future__ import annotations

import itertools
import json
import math
import pathlib
import resource
import tempfile
import time
from typing import Any

from companion.config import SearchConfig, load_search_config
from companion.lockstep import SimRequest, simulate
from companion.mission import Mission

SEEDS = (1, 2, 3)
SLOW_PHASES = {"approach": "max_speed_m_s", "fine-search": "fine_search_speed_m_s"}


def _lower_bound_s(mission: Mission, config: SearchConfig) -> float:
    """The fastest the flown track could have been flown, phase by phase."""
    changes = [(t, to) for t, _, to, _ in mission.record.transitions]
    bound = 0.0
    track = mission.record.track
    for (t0, n0, e0, d0), (_, n1, e1, d1) in itertools.pairwise(track):
        phase = max((c for c in changes if c[0] <= t0), default=(0.0, "connect"))[1]
        step = math.dist((n0, e0, d0), (n1, e1, d1))
        if phase in ("connect", "wait-healthy", "set-guided", "arm", "takeoff", "land", "done"):
            continue
        speed = config.limits.speed_m_s
        if phase in SLOW_PHASES:
            speed = getattr(config.approach, SLOW_PHASES[phase])
        bound += step / speed
    climb = config.takeoff_alt_m / config.limits.climb_m_s
    land = config.pattern.altitude_m / config.limits.descent_m_s
    return bound + climb + land


def run(seeds: tuple[int, ...] = SEEDS) -> dict[str, Any]:
    config = load_search_config(None)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            t0 = time.perf_counter()
            result = simulate(
                SimRequest(
                    config=config,
                    out_dir=pathlib.Path(tmp) / f"seed{seed}",
                    seed=seed,
                )
            )
            wall = time.perf_counter() - t0
            report = result.report
            sim_s = result.mission.record.track[-1][0] if result.mission.record.track else 0.0
            bound = _lower_bound_s(result.mission, config)
            rows.append(
                {
                    "seed": seed,
                    "outcome": report.outcome,
                    "found": len(report.victims),
                    "wall_s": round(wall, 2),
                    "sim_per_wall": round(sim_s / wall, 1),
                    "mission_time_s": round(report.mission_time_s, 1),
                    "lower_bound_s": round(bound, 1),
                    "time_over_bound": round(report.mission_time_s / bound, 2),
                }
            )
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    sitl = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return {"runs": rows, "peak_rss_mb": {"companion": round(own, 1), "sitl": round(sitl, 1)}}


def main() -> None:
    print(json.dumps(run(), indent=2))


if __name__ == "__main__":
    main()
