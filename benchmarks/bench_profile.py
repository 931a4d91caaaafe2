"""Where a ``companion sim --fast`` mission spends its time, by process and by stage.

    python -m benchmarks.bench_profile [--seed 1] [--out runs/profile]

Flies one lockstep mission on the default avalanche with both processes under cProfile (the
companion in this process, the SITL as its own process, as ``companion sim`` runs it) and
sorts every function's own time (cProfile's tottime) into stages by the module it lives in:

- SITL: the compiled 400 Hz loop (``sitl/_kernel.c``: inner loop and physics), physics and
  autopilot where they run in Python (modes, control), ARVA receiver, telemetry (building
  messages), MAVLink encoding and decoding (pymavlink and ``avalanche/mavframes.py``), transport
  and waits (sockets, select: the lockstep wait for the companion is here), the rest of its loop;
- companion: transport and waits (the wait for the SITL is here), MAVLink decoding and
  encoding, the telemetry decoder, the mission tick, Ruckig, planning (TOPPRA), coverage and
  fits, the tlog, the rest.

cProfile slows Python code by about 1.5-2x, more for small functions; the shares, not the
seconds, are what to read. Prints a table (and writes ``profile.json`` and both ``.prof``
files to ``--out``).
"""

import argparse
import cProfile
import json
import pathlib
import pstats
import time
from typing import Any

from companion.config import load_search_config
from companion.lockstep import SimRequest, simulate

REPO = pathlib.Path(__file__).resolve().parents[1]
WAIT = ("select", "poll", "epoll", "sleep", "recvfrom", "sendto", "recv", "send", "acquire")
SITL_STAGES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("physics", ("sitl/physics.py", "sitl/airframe.py", "sitl/battery.py")),
    ("autopilot", ("sitl/autopilot/",)),
    ("ARVA receiver", ("sitl/arva.py", "sitl/peripheral.py")),
    ("sensors, vehicle", ("sitl/sensors.py", "sitl/vehicle.py", "sitl/world.py")),
    ("telemetry messages", ("sitl/telemetry.py",)),
    ("MAVLink encode/decode", ("pymavlink/", "avalanche/mavframes.py")),
    ("link faults, routing, framing", ("sitl/mavlink_io.py", "sitl/routing.py", "linkfaults")),
    ("simulation loop", ("sitl/sim.py", "sitl/clock.py")),
)
COMPANION_STAGES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("MAVLink encode/decode", ("pymavlink/", "avalanche/mavframes.py")),
    ("telemetry decoder, link", ("companion/vehicle.py", "companion/peer.py", "udplink")),
    ("mission tick", ("companion/mission/", "companion/supervise.py")),
    # Ruckig's C++ (pybind11) calls are not seen by cProfile: their time is the own time of
    # the one function that makes them.
    ("Ruckig", ("ruckig", "companion/trajectory.py:_calculate", "companion/trajectory.py:_retry")),
    ("trajectory (setpoints, TOPPRA)", ("companion/trajectory.py", "toppra")),
    (
        "coverage, fits (background)",
        (
            "companion/coverage.py",
            "companion/flown.py",
            "companion/localise.py",
            "companion/detection.py",
            "companion/background.py",
            "scipy",
            "numpy",
        ),
    ),
    ("tlog", ("companion/tlog.py",)),
    ("run loop", ("companion/runner.py", "companion/lockstep.py")),
)


STARTUP = (
    "<frozen importlib",
    "importlib/",
    "inspect.py",
    "typing.py",
    "enum.py",
    "dataclasses.py",
)
REPORT = (
    "matplotlib",
    "PIL/",
    "companion/report.py",
    "companion/figure.py",
    "companion/exports.py",
)


def _stage(path: str, name: str, stages: tuple[tuple[str, tuple[str, ...]], ...]) -> str:
    """The stage of a function: ``path`` its file (``~`` for a built-in), ``name``
    ``path:function``. A pattern may name a function (``file.py:function``) as well as a file;
    built-ins are matched by their file only (``~``: they go to their callers)."""
    if "selectors.py" in path or "socket.py" in path:
        return "transport and waits"
    if path == "~" and any(w in name for w in WAIT):
        return "transport and waits"
    if path == "~" and "sitl._kernel" in name:
        return "400 Hz loop (compiled)"
    where = path if path == "~" else name
    for stage, patterns in stages:
        if any(p in where for p in patterns):
            return stage
    if any(p in path for p in REPORT):
        return "report, plots (after the flight)"
    if any(p in path for p in STARTUP):
        return "start-up (imports)"
    return "other"


def by_stage(
    prof: pathlib.Path, stages: tuple[tuple[str, tuple[str, ...]], ...]
) -> dict[str, float]:
    """Seconds of own time (tottime) per stage in a cProfile output.

    A built-in (``len``, ``struct.unpack``, ``math.sqrt``) has no module of its own: its time
    goes to its callers' stages, shared as cProfile recorded it per caller.
    """
    stats: dict[Any, Any] = pstats.Stats(str(prof)).stats  # type: ignore[attr-defined]
    out: dict[str, float] = {}

    def add(key: str, seconds: float) -> None:
        out[key] = out.get(key, 0.0) + seconds

    for (path, _line, name), (_cc, _nc, tottime, _ct, callers) in stats.items():
        key = _stage(path, f"{path}:{name}", stages)
        if path == "~" and key == "other" and callers:
            for (cpath, _cl, cname), caller in callers.items():
                add(_stage(cpath, f"{cpath}:{cname}", stages), caller[2])
            continue
        add(key, tottime)
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def run(seed: int, out: pathlib.Path) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    sitl_prof, comp_prof = out / "sitl.prof", out / "companion.prof"
    req = SimRequest(
        config=load_search_config(None),
        out_dir=out / "run",
        seed=seed,
        sitl_python_args=("-m", "cProfile", "-o", str(sitl_prof)),
    )
    profiler = cProfile.Profile()
    t0 = time.perf_counter()
    profiler.enable()
    result = simulate(req)
    profiler.disable()
    wall = time.perf_counter() - t0
    profiler.dump_stats(str(comp_prof))
    sim_s = float(result.report.mission_time_s)
    summary = {
        "seed": seed,
        "outcome": result.report.outcome,
        "wall_s": round(wall, 2),
        "mission_s": sim_s,
        "sim_per_wall": round(sim_s / wall, 1) if wall else None,
        "sitl_s": {k: round(v, 2) for k, v in by_stage(sitl_prof, SITL_STAGES).items()},
        "companion_s": {k: round(v, 2) for k, v in by_stage(comp_prof, COMPANION_STAGES).items()},
    }
    (out / "profile.json").write_text(json.dumps(summary, indent=2))
    return summary


def table(summary: dict[str, Any]) -> str:
    wall = summary["wall_s"]
    lines = [
        f"seed {summary['seed']}: {summary['outcome']}, {summary['mission_s']:.0f} s of mission "
        f"in {wall:.1f} s under the profiler ({summary['sim_per_wall']}x)",
    ]
    for who in ("sitl_s", "companion_s"):
        lines.append(f"  {who[:-2]}:")
        for stage, s in summary[who].items():
            lines.append(f"    {stage:<32} {s:7.2f} s  {100 * s / wall:5.1f} % of the wall time")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_profile")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", type=pathlib.Path, default=REPO / "runs" / "profile")
    args = p.parse_args()
    print(table(run(args.seed, args.out)))


if __name__ == "__main__":
    main()
