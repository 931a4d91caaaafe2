"""Missions over a bad link: loss, latency and an outage, each over the same seeds.

    python -m benchmarks.bench_links [--seeds 10] [--workers 2] [--case NAME]...

Every case is a campaign of ``companion sim --fast`` missions (seeds 1..N, the default
avalanche and search) with the SITL's link faults (sitl/linkfaults.py): each datagram lost
with a probability, delayed (± half the delay), or everything dropped for 10 s from 150 s
(mid-search). Per case it counts missions completed (ALL_FOUND or AREA_COVERED), victims found
of expected, the companion's failsafes (its named faults), the autopilot's own failsafes
(its STATUSTEXTs: setpoint timeout braking, GCS, fence, battery), and touch-downs: the
vehicle on the snow while armed, anywhere but its final landing.

Everything is written under ``runs/links/``; a Markdown table and the JSON are printed.
"""

import argparse
import json
import pathlib
import re
import sys
from typing import Any

from companion.campaign import run_campaign
from companion.config import load_search_config
from companion.tlog import read_tlog

REPO = pathlib.Path(__file__).resolve().parents[1]
OUT = REPO / "runs" / "links"
CASES: dict[str, tuple[str, ...]] = {
    "clean": (),
    "loss 10 %": ("--link-loss", "0.1"),
    "loss 20 %": ("--link-loss", "0.2"),
    "loss 30 %": ("--link-loss", "0.3"),
    "latency 100 ms": ("--link-latency", "0.1"),
    "latency 200 ms": ("--link-latency", "0.2"),
    "loss 20 % + latency 100 ms": ("--link-loss", "0.2", "--link-latency", "0.1"),
    "outage 10 s at 150 s": ("--link-outage", "150:10"),
}
SUCCESS = ("ALL_FOUND", "AREA_COVERED")
AUTOPILOT_FAILSAFE = re.compile(r"failsafe|fence breach|setpoint timeout|battery", re.I)
ON_GROUND = 1


def _flight_events(tlog: pathlib.Path) -> tuple[int, int]:
    """(autopilot failsafe messages, touch-downs before the last) in a flight's tlog."""
    failsafes = 0
    touchdowns = 0
    armed = on_ground = False
    for item in read_tlog(tlog):
        m = item.msg
        if m.get_srcComponent() != 1:
            continue
        mtype = m.get_type()
        if mtype == "STATUSTEXT" and AUTOPILOT_FAILSAFE.search(m.text):
            failsafes += 1
        elif mtype == "HEARTBEAT":
            armed = bool(m.base_mode & 128)
        elif mtype == "EXTENDED_SYS_STATE":
            now_on_ground = m.landed_state == ON_GROUND
            if armed and now_on_ground and not on_ground:
                touchdowns += 1
            on_ground = now_on_ground
    # The mission's own landing is the last touch-down (when it landed at all).
    return failsafes, max(touchdowns - 1, 0)


def run_case(name: str, faults: tuple[str, ...], seeds: int, workers: int) -> dict[str, Any]:
    out = OUT / re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")
    summary = run_campaign(
        load_search_config(None),
        runs=seeds,
        seed=1,
        out_dir=out,
        link_faults=faults,
        workers=workers,
    )
    runs = []
    for seed in summary["seeds"]:
        run_dir = out / f"seed-{seed:05d}"
        report = json.loads((run_dir / "report.json").read_text())
        failsafes, touchdowns = _flight_events(run_dir / "flight.tlog")
        runs.append(
            {
                "seed": seed,
                "outcome": report["outcome"],
                "found": report["found"],
                "expected": report["expected_victims"],
                "fault": report.get("fault"),
                "autopilot_failsafes": failsafes,
                "touchdowns": touchdowns,
            }
        )
    return {
        "case": name,
        "faults": " ".join(faults) or "none",
        "missions": len(runs),
        "completed": sum(r["outcome"] in SUCCESS for r in runs),
        "found": sum(r["found"] for r in runs),
        "expected": sum(r["expected"] for r in runs),
        "companion_failsafes": sorted(r["fault"] for r in runs if r["fault"]),
        "autopilot_failsafes": sum(r["autopilot_failsafes"] for r in runs),
        "touchdowns": sum(r["touchdowns"] for r in runs),
        "outcomes": summary["outcomes"],
        "runs": runs,
    }


def table(results: list[dict[str, Any]]) -> str:
    lines = [
        "| link | missions completed | victims found | companion failsafes "
        "| autopilot failsafes | touch-downs |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        faults = ", ".join(r["companion_failsafes"]) or "none"
        lines.append(
            f"| {r['case']} | {r['completed']}/{r['missions']} | {r['found']}/{r['expected']} "
            f"| {faults} | {r['autopilot_failsafes']} | {r['touchdowns']} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_links")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--case", action="append", choices=sorted(CASES), help="only these cases")
    args = p.parse_args(argv)
    results = []
    for name in args.case or CASES:
        results.append(run_case(name, CASES[name], args.seeds, args.workers))
        print(table(results[-1:]).splitlines()[-1], file=sys.stderr, flush=True)
    print(table(results))
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
