"""Can the result be trusted? The survey from four starts, and campaigns of random worlds.

    python -m benchmarks.bench_trust survey [--seeds 10] [--workers 2]
    python -m benchmarks.bench_trust profiles [--seeds 10] [--workers 2]
    python -m benchmarks.bench_trust gnss [--seeds 10] [--workers 2]
    python -m benchmarks.bench_trust random [--runs 200] [--workers 2]

``survey``: the default avalanche, seeds 1..N, from four starts — home at the south edge's
centre (as configured), the mirrored pattern (the same area with its corners listed from the
other end, so that the start-corner tie goes the other way), home 30 m east and home 30 m
west (the area moved instead, in both files) — each in the ``realistic`` world (the default)
and the ``ideal`` one (the estimate the truth: the method alone).

``profiles``: the default avalanche, seeds 1..N, in the ``ideal``, ``realistic`` and
``harsh`` worlds side by side.

``gnss``: the same avalanche and seeds in the ``realistic`` world with its GNSS wander set to
0.25, 0.5 and 0.8 m (1 σ per horizontal axis; 0.8 is the profile's): how the error against the
truth follows the vehicle's own position error, and the error against that position does not.

Each campaign gives the mean L1 error against the truth and against the vehicle's own position
(the simulator's navigation log), and the calibration of the stated uncertainty: how often the
1-σ per axis and the 95 % radius held the true position.

``random``: N random worlds (uniform positions, depths 0.5–2.5 m, random orientations) with
the default search config, as a team would fly it. For every transmitter not found: whether
it lies in a hole the run reported, and whether that run said INCOMPLETE (never AREA_COVERED
or ALL_FOUND).

Everything is written under ``runs/trust/``; the summary is printed as JSON.
"""

import argparse
import json
import math
import pathlib
import sys
from typing import Any

import yaml

from companion.campaign import run_campaign
from companion.config import default_search_path, load_search_config

REPO = pathlib.Path(__file__).resolve().parents[1]
WORLD = REPO / "configs" / "world.yaml"
OUT = REPO / "runs" / "trust"


def _shift(corners: list[list[float]], de: float) -> list[list[float]]:
    return [[n, e + de] for n, e in corners]


def _variant(name: str, search: dict[str, Any], world: dict[str, Any]) -> tuple[dict, dict]:
    s, w = json.loads(json.dumps(search)), json.loads(json.dumps(world))
    corners = s["area"]["corners_ne_m"]
    if name == "mirrored":
        corners = corners[1:] + corners[:1]
    elif name == "east30":
        corners = _shift(corners, -30.0)  # home 30 m east of the centre = the area 30 m west
    elif name == "west30":
        corners = _shift(corners, 30.0)
    s["area"]["corners_ne_m"] = corners
    w["area"]["corners_ne_m"] = corners
    return s, w


def _inside(point: list[float], polygon: list[list[float]]) -> bool:
    """Point in a convex polygon (either orientation), north/east metres."""
    signs = []
    for (n0, e0), (n1, e1) in zip(polygon, polygon[1:] + polygon[:1], strict=True):
        signs.append((n1 - n0) * (point[1] - e0) - (e1 - e0) * (point[0] - n0))
    return all(x >= -1e-6 for x in signs) or all(x <= 1e-6 for x in signs)


def _misses(run_dir: pathlib.Path) -> list[dict[str, Any]]:
    """Transmitters of the run's truth that no victim of its report matched."""
    report = json.loads((run_dir / "report.json").read_text())
    truth = json.loads((run_dir / "sitl" / "truth.json").read_text())
    found = [v["truth_ned_m"] for v in report["victims"] if v.get("truth_ned_m")]
    out = []
    for t in truth["transmitters"]:
        pos = t["pos_ned_m"]
        if any(max(abs(a - b) for a, b in zip(pos, f, strict=True)) < 1e-3 for f in found):
            continue
        in_hole = any(_inside(pos[:2], h["polygon_ne_m"]) for h in report["holes"])
        out.append(
            {
                "seed": report["seed"],
                "pos_ned_m": [round(c, 2) for c in pos],
                "moment_ned": [round(c, 3) for c in t["moment_ned"]],
                "in_reported_hole": in_hole,
                "run_outcome": report["outcome"],
            }
        )
    return out


def _calibration(victims: list[dict[str, Any]]) -> dict[str, Any]:
    """How often the stated 1-σ per axis and the 95 % radius held the true position."""
    rated = [v for v in victims if v.get("sigma_ned_m") and v.get("truth_ned_m")]
    if not rated:
        return {"victims": 0}
    inside = [0, 0, 0]
    in_radius = 0
    for v in rated:
        err = [a - b for a, b in zip(v["estimate_ned_m"], v["truth_ned_m"], strict=True)]
        for axis in range(3):
            inside[axis] += abs(err[axis]) <= v["sigma_ned_m"][axis]
        in_radius += math.hypot(err[0], err[1]) <= v["uncertainty_m"]
    n = len(rated)
    return {
        "victims": n,
        "within_1sigma_ned": [round(k / n, 3) for k in inside],
        "within_r95": round(in_radius / n, 3),
    }


def _campaign(
    label: str, search: dict[str, Any], world: dict[str, Any], runs: int, workers: int
) -> dict[str, Any]:
    folder = OUT / label
    folder.mkdir(parents=True, exist_ok=True)
    search_path, world_path = folder / "search.yaml", folder / "world.yaml"
    search_path.write_text(yaml.safe_dump(search))
    world_path.write_text(yaml.safe_dump(world))
    summary = run_campaign(
        load_search_config(search_path),
        runs=runs,
        seed=1,
        out_dir=folder,
        world_path=world_path,
        workers=workers,
        on_result=lambda r, done, total: print(
            f"{label} [{done}/{total}] seed {r['seed']}: {r['outcome']} "
            f"{r.get('found', 0)}/{r.get('expected_victims')}",
            file=sys.stderr,
            flush=True,
        ),
    )
    misses = [m for k in range(runs) for m in _misses(folder / f"seed-{k + 1:05d}")]
    victims = [
        v
        for k in range(runs)
        for v in json.loads((folder / f"seed-{k + 1:05d}" / "report.json").read_text())["victims"]
        if v.get("error_m")
    ]
    l1 = [v["error_m"]["l1"] for v in victims]
    own = [v["error_own_m"]["l1"] for v in victims if v.get("error_own_m")]
    return {
        "mean_l1_m": round(sum(l1) / len(l1), 3) if l1 else None,
        "mean_l1_own_m": round(sum(own) / len(own), 3) if own else None,
        "worst_l1_own_m": max(own) if own else None,
        "calibration": _calibration(victims),
        "recall": summary["recall"],
        "found": summary["victims_found"],
        "expected": summary["victims_expected"],
        "l1_m": summary["error_m"]["l1"],
        "outcomes": summary["outcomes"],
        "misses": misses,
        "misses_outside_holes": sum(not m["in_reported_hole"] for m in misses),
        "misses_in_claimed_success": sum(
            m["run_outcome"] in ("ALL_FOUND", "AREA_COVERED") for m in misses
        ),
    }


def survey(seeds: int, workers: int) -> dict[str, Any]:
    search = yaml.safe_load(default_search_path().read_text())
    world = yaml.safe_load(WORLD.read_text())
    out = {}
    for start in ("south-centre", "mirrored", "east30", "west30"):
        for realism in ("realistic", "ideal"):
            s, w = _variant(start, search, world)
            w["realism"] = realism
            out[f"{start}/{realism}"] = _campaign(f"survey-{start}-{realism}", s, w, seeds, workers)
    return out


def profiles(seeds: int, workers: int) -> dict[str, Any]:
    """The default avalanche, seeds 1..N, in each world profile (issue 8's side-by-side)."""
    search = yaml.safe_load(default_search_path().read_text())
    world = yaml.safe_load(WORLD.read_text())
    out = {}
    for realism in ("ideal", "realistic", "harsh"):
        w = json.loads(json.dumps(world))
        w["realism"] = realism
        out[realism] = _campaign(f"profile-{realism}", search, w, seeds, workers)
    return out


def gnss(seeds: int, workers: int) -> dict[str, Any]:
    """The realistic profile with its GNSS wander (1 σ per horizontal axis) set to each value,
    the rest as the profile has it: how the error against the truth follows the GNSS."""
    search = yaml.safe_load(default_search_path().read_text())
    world = yaml.safe_load(WORLD.read_text())
    out = {}
    for sigma in (0.25, 0.5, 0.8):
        w = json.loads(json.dumps(world))
        w["realism"] = "realistic"
        w["gps"] = {**(w.get("gps") or {}), "horizontal_m": sigma}
        out[f"gnss-{sigma:g}"] = _campaign(f"gnss-{sigma:g}", search, w, seeds, workers)
    return out


def random_worlds(runs: int, workers: int) -> dict[str, Any]:
    search = yaml.safe_load(default_search_path().read_text())
    world = yaml.safe_load(WORLD.read_text())
    world["transmitters"]["depth_m"] = [0.5, 2.5]
    return {"random": _campaign("random", search, world, runs, workers)}


def main() -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_trust")
    sub = p.add_subparsers(dest="what", required=True)
    a = sub.add_parser("survey")
    a.add_argument("--seeds", type=int, default=10)
    a.add_argument("--workers", type=int, default=2)
    c = sub.add_parser("profiles")
    c.add_argument("--seeds", type=int, default=10)
    c.add_argument("--workers", type=int, default=2)
    g = sub.add_parser("gnss")
    g.add_argument("--seeds", type=int, default=10)
    g.add_argument("--workers", type=int, default=2)
    b = sub.add_parser("random")
    b.add_argument("--runs", type=int, default=200)
    b.add_argument("--workers", type=int, default=2)
    args = p.parse_args()
    if args.what == "survey":
        result = survey(args.seeds, args.workers)
    elif args.what == "profiles":
        result = profiles(args.seeds, args.workers)
    elif args.what == "gnss":
        result = gnss(args.seeds, args.workers)
    else:
        result = random_worlds(args.runs, args.workers)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
