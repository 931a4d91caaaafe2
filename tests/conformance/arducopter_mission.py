"""``make arducopter-mission``: whole searches flown by ``companion fly`` on ArduCopter 4.6.3
SITL with the attached receiver, beside the same worlds flown by the bundled SITL.

    python -m tests.conformance.arducopter_mission [--worlds small,default] [--seed N]
                                                   [--speedup K] [--out-dir runs/arducopter-mission]

For each world: :mod:`tests.conformance.fly_arducopter` inside a loopback-only network
namespace (ArduCopter opens sockets on every interface), then ``companion sim --fast`` with
the same world, search and seed, twice: the world as written, and the same world with the
vehicle's own errors set to ArduCopter SITL's (:func:`as_arducopter_senses`). All are judged
the same way, from the report's latitude, longitude and altitude against the truth file of
the run (the receiver's, the bundled SITL's). Prints a table and the acceptance of issue 8, and
writes every figure to ``OUT/table.json``; each run's folder stays under ``OUT/<world>/``.

Why two bundled runs: ArduCopter's SITL simulates a perfect GNSS, compass and barometer in
still air (its EKF3 ends within about 3 cm of the truth; the receiver's ``nav_error.csv``),
while the bundled SITL gives the vehicle the world's ``realism`` (``realistic``: a GNSS
wander of 0.8 m per axis, a 2° heading bias, wind). The receiver is the same on all three (the
world's transmitters and receiver unit, from the seed). Against the truth, the bundled run of
the world as written carries about 2 m of navigation error that ArduCopter's never has; the
like-for-like run is the one with ArduCopter's senses, and the acceptance compares those.

Exit 0 only when every run ends ALL_FOUND and the acceptance holds on every world.
"""

import argparse
import json
import pathlib
import subprocess
import sys
import time
from typing import Any

import yaml

from tests.conformance import netns
from tests.conformance.fly_arducopter import summary

WORLDS: dict[str, tuple[str, str]] = {
    "small": ("tests/e2e/data/small_world.yaml", "tests/e2e/data/small_search.yaml"),
    "default": ("configs/world.yaml", "configs/search.yaml"),
    "ideal": ("tests/e2e/data/ideal_world.yaml", "configs/search.yaml"),
}
"""name -> (world, search): two transmitters on 140 m x 90 m; the default avalanche (four on
300 m x 150 m, the realistic profile); the same avalanche in the ideal profile (no navigation
error on the bundled SITL, the seed's receiver on both)."""
FLIGHT_TIMEOUT_S = {"small": 600.0, "default": 1500.0, "ideal": 1500.0}
"""Wall seconds each ArduCopter flight may take (about 1 and 3 minutes on an idle machine at
5x)."""
SIM_TIMEOUT_S = 900.0
ACCEPT_L1_M = 0.2
"""Issue 8: ArduCopter's mean L1 within this of the bundled SITL's, same world and seed."""
ARDUCOPTER_SENSES: dict[str, dict[str, float]] = {
    "wind": {"speed_m_s": 0.0, "gust_m_s": 0.0},
    "gps": {"horizontal_m": 0.0, "vertical_m": 0.0, "latency_s": 0.0},
    "estimator": {"attitude_deg": 0.0, "heading_deg": 0.0, "velocity_m_s": 0.0, "baro_m": 0.0},
}
"""What ArduCopter 4.6.3's SITL gives its vehicle with copter.parm: no wind, and an EKF3 on
perfect simulated sensors (measured: within 3 cm of the truth all flight)."""
BUNDLED = "bundled SITL"
BUNDLED_LIKE = "bundled, AC senses"


def arducopter(
    name: str, world: str, search: str, seed: int, speedup: float, out: pathlib.Path
) -> dict[str, Any]:
    timeout = FLIGHT_TIMEOUT_S.get(name, 1500.0)
    args = ["--world", world, "--search", search, "--seed", str(seed)]
    args += ["--speedup", f"{speedup:g}", "--timeout", f"{timeout:g}", "--out-dir", str(out)]
    proc = netns.run_in_netns("tests.conformance.fly_arducopter", args, timeout_s=timeout + 120)
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        tail = proc.stderr.strip().splitlines()[-3:]
        return {"vehicle": "ArduCopter 4.6.3", "outcome": "DRIVER_FAILED", "why": tail}
    return dict(json.loads(lines[-1]))


def as_arducopter_senses(world: pathlib.Path, out: pathlib.Path) -> pathlib.Path:
    """``world`` with the vehicle's wind, GNSS and estimator errors those of ArduCopter's SITL
    (:data:`ARDUCOPTER_SENSES`, explicit keys win over the realism profile), written to
    ``out``. Its transmitters and receiver are the world's: they do not depend on those
    sections."""
    doc = yaml.safe_load(world.read_text())
    for section, keys in ARDUCOPTER_SENSES.items():
        doc[section] = {**(doc.get(section) or {}), **keys}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(yaml.safe_dump(doc, sort_keys=False))
    return out


def bundled(
    world: str, search: str, seed: int, out: pathlib.Path, vehicle: str = BUNDLED
) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "companion", "sim", "--fast", "--world", world]
    cmd += ["--search", search, "--seed", str(seed), "--out-dir", str(out)]
    wall0 = time.monotonic()
    out.parent.mkdir(parents=True, exist_ok=True)
    timed_out = False
    with (out.parent / f"{out.name}.log").open("w") as log:
        try:
            subprocess.run(
                cmd,
                cwd=netns.REPO,
                stdout=log,
                stderr=subprocess.STDOUT,
                timeout=SIM_TIMEOUT_S,
                check=False,
            )
        except subprocess.TimeoutExpired:
            timed_out = True  # run() killed it; its SITL dies with it (die_with_parent)
    wall = time.monotonic() - wall0
    report_path, truth_path = out / "report.json", out / "sitl" / "truth.json"
    report = json.loads(report_path.read_text()) if report_path.is_file() else None
    truth = json.loads(truth_path.read_text()) if truth_path.is_file() else None
    row = summary(report, truth, vehicle, wall)
    if timed_out:
        row["timed_out"] = True
    row["out_dir"] = str(out)
    return row


def acceptance(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per world: ArduCopter ALL_FOUND, and its mean L1 against the truth within
    :data:`ACCEPT_L1_M` of the like-for-like bundled run's (and, for the record, how far it
    is from the bundled run of the world as written)."""
    out = []
    for name in dict.fromkeys(r["world"] for r in rows):
        by = {r["vehicle"]: r for r in rows if r["world"] == name}
        ac, like, asis = by.get("ArduCopter 4.6.3"), by.get(BUNDLED_LIKE), by.get(BUNDLED)
        l1 = {k: (r or {}).get("mean_l1_m") for k, r in (("ac", ac), ("like", like))}
        delta = (
            round(l1["ac"] - l1["like"], 3)
            if l1["ac"] is not None and l1["like"] is not None
            else None
        )
        asis_l1 = (asis or {}).get("mean_l1_m")
        out.append(
            {
                "world": name,
                "all_found": all((r or {}).get("outcome") == "ALL_FOUND" for r in (ac, like, asis)),
                "l1_minus_like_m": delta,
                "l1_minus_as_written_m": (
                    round(l1["ac"] - asis_l1, 3)
                    if l1["ac"] is not None and asis_l1 is not None
                    else None
                ),
                "holds": delta is not None
                and abs(delta) <= ACCEPT_L1_M
                and (ac or {}).get("outcome") == "ALL_FOUND",
            }
        )
    return out


def _fmt(v: Any, spec: str = ".3f") -> str:
    return "-" if v is None else format(v, spec)


def table(rows: list[dict[str, Any]]) -> str:
    head = (
        f"{'world':<8} {'vehicle':<18} {'outcome':<14} {'found':>5} {'L1 truth':>9} "
        f"{'L1 own':>7} {'mission s':>9} {'wall s':>7}"
    )
    out = [head, "-" * len(head)]
    for r in rows:
        found = f"{r.get('found', '-')}/{r.get('expected', '-')}"
        out.append(
            f"{r['world']:<8} {r['vehicle']:<18} {r['outcome']:<14} {found:>5} "
            f"{_fmt(r.get('mean_l1_m')):>9} {_fmt(r.get('own_position_mean_l1_m')):>7} "
            f"{_fmt(r.get('mission_time_s'), '.0f'):>9} {_fmt(r.get('wall_s'), '.0f'):>7}"
        )
    out.append(
        "L1 truth: mean |dn|+|de|+|dd| of the reported lat/lon/alt against the run's truth file; "
        "L1 own: the report's error against the vehicle's own position (its navigation error "
        f"taken out). {BUNDLED_LIKE}: the same world with ArduCopter SITL's senses (no wind, "
        "no GNSS, compass, barometer or tilt error); the receiver unchanged."
    )
    for a in acceptance(rows):
        out.append(
            f"{a['world']}: ArduCopter L1 - like-for-like bundled L1 = "
            f"{_fmt(a['l1_minus_like_m'], '+.3f')} m (within {ACCEPT_L1_M} m: "
            f"{'yes' if a['holds'] else 'NO'}); - the world as written: "
            f"{_fmt(a['l1_minus_as_written_m'], '+.3f')} m"
        )
    return "\n".join(out)


def main() -> int:
    p = argparse.ArgumentParser(prog="python -m tests.conformance.arducopter_mission")
    p.add_argument(
        "--worlds", default="small,default", help="comma-separated: small, default, ideal"
    )
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--speedup", type=float, default=5.0, help="ArduCopter's --speedup")
    p.add_argument("--out-dir", type=pathlib.Path, default=pathlib.Path("runs/arducopter-mission"))
    args = p.parse_args()
    names = [n.strip() for n in args.worlds.split(",") if n.strip()]
    unknown = [n for n in names if n not in WORLDS]
    if unknown:
        print(f"arducopter-mission: error: --worlds: unknown {', '.join(unknown)}", file=sys.stderr)
        return 2
    why = netns.skip_reason()
    if why is not None:
        print(f"arducopter-mission: cannot run: {why}", file=sys.stderr)
        return 2
    out = args.out_dir.resolve()
    rows = []
    for name in names:
        world, search = WORLDS[name]
        print(f"{name}: ArduCopter 4.6.3 ...", file=sys.stderr, flush=True)
        rows.append(
            {
                "world": name,
                **arducopter(
                    name, world, search, args.seed, args.speedup, out / name / "arducopter"
                ),
            }
        )
        print(f"{name}: bundled SITL ...", file=sys.stderr, flush=True)
        rows.append({"world": name, **bundled(world, search, args.seed, out / name / "bundled")})
        print(f"{name}: bundled SITL with ArduCopter's senses ...", file=sys.stderr, flush=True)
        like = as_arducopter_senses(netns.REPO / world, out / name / "world-ac-senses.yaml")
        rows.append(
            {
                "world": name,
                **bundled(
                    str(like), search, args.seed, out / name / "bundled-ac-senses", BUNDLED_LIKE
                ),
            }
        )
    text = table(rows)
    print(text)
    verdicts = acceptance(rows)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.json").write_text(
        json.dumps({"rows": rows, "acceptance": verdicts}, indent=2) + "\n"
    )
    (out / "table.txt").write_text(text + "\n")
    print(f"runs in {out}", file=sys.stderr)
    ok = all(r["outcome"] == "ALL_FOUND" for r in rows) and all(v["holds"] for v in verdicts)
    return 0 if ok else 1


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        # run_in_netns has stopped the driver with everything it started; subprocess.run the
        # bundled SITL's companion, whose SITL dies with it.
        print(
            "arducopter-mission: interrupted; every process it started is stopped", file=sys.stderr
        )
        sys.exit(130)
