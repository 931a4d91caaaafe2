"""``python -m benchmarks``: the figures issue 10 sets goals for, measured on this machine in
one run, printed as ratios against their goals (then everything as JSON)."""

import json
import os
import platform
from typing import Any

from benchmarks import (
    bench_campaign,
    bench_floor,
    bench_mission,
    bench_planning,
    bench_startup,
    bench_vehicle,
)


def _cpu() -> str:
    """The processor's model name (Linux), else the architecture."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.machine()


def _summary(r: dict[str, Any]) -> list[str]:
    v, p, m, s, c = r["vehicle"], r["planning"], r["mission"], r["startup"], r["campaign"]
    ratios = [run["sim_per_wall"] for run in m["runs"]]
    return [
        f"machine: {_cpu()}, {os.cpu_count()} cores, Python {platform.python_version()}",
        f"vehicle alone: {v['hover']['sim_per_wall']:.0f}x real time hovering, "
        f"{v['pattern']['sim_per_wall']:.0f}x flying setpoints (goal 500x); "
        f"the compiled 400 Hz loop {v['compiled_speedup']:.2f}x the Python one"
        + ("" if v["compiled"] else " (not built here)"),
        f"mission (companion sim --fast): {min(ratios):.1f}-{max(ratios):.1f}x real time "
        f"(goal 200x)",
        f"mission floor (its vehicle, round trips, MAVLink bytes, tlog and Ruckig alone, "
        f"seed {r['floor']['seed']}): {r['floor']['floor_sim_per_wall']:.0f}x real time; the "
        f"mission took {r['floor']['wall_over_floor']:.1f}x its floor",
        f"planning: default area {p['default_area']['total_per_control_period']:.2f} control "
        f"periods (goal 0.25), 10x area {p['area_x10']['total_per_control_period']:.2f} (goal 1)",
        "start-up: "
        + ", ".join(
            f"{name} {s[name]['median']:.2f} s (goal {goal:g})"
            for name, goal in bench_startup.GOALS_S.items()
        ),
        f"campaign of {c['runs']}: two workers {c['two_over_one']:.2f}x one worker's throughput "
        f"(goal 1.85x)",
    ]


def main() -> None:
    results = {
        "vehicle": bench_vehicle.run(),
        "planning": bench_planning.run(),
        "mission": bench_mission.run(),
        "floor": bench_floor.run(),
        "startup": bench_startup.run(),
        "campaign": bench_campaign.scaling(),
    }
    print("\n".join(_summary(results)))
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
