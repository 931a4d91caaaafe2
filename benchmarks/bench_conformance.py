"""The bundled SITL against ArduPilot's ArduCopter 4.6.3 SITL, command by command (issue 8).

    python -m benchmarks.bench_conformance [--runs 2] [--plan full] [--speedup 5]

Flies the plan (``tests/conformance/scripted.py``: take-off, position and velocity steps, a
PVA line, mask 3523, a setpoint timeout, a far setpoint, LAND, RTL, an AUTO mission) on
ArduCopter ``--runs`` times (each in its own loopback-only network namespace) and once on the
bundled SITL, one vehicle after the other, and prints the side-by-side table of their
responses (rise and settling time, overshoot, tracking error, final state), marking which of
the bundled SITL's figures are within 15 % (or 0.3 s / 0.3 m / 0.3 m/s, whichever is larger)
of ArduCopter's mean, then the acceptance rows that miss and by how much.

Everything is written under ``runs/conformance/``: each flight's log (JSON lines), the table
(``table.md``) and the rows (``rows.json``). It needs the ArduCopter binary (see
``tests/conformance/netns.py``); without it, it says why and exits 2. About 4 minutes at 5x.
"""

import argparse
import dataclasses
import json
import pathlib
import sys
import time
from collections.abc import Sequence
from typing import Any

from tests.conformance import drive, metrics, netns
from tests.conformance.scripted import PLANS

OUT = netns.REPO / "runs" / "conformance"
TIMEOUT_S = 1200.0
"""Wall-clock guard of one flight (the full plan takes about 80 s at 5x on an idle machine)."""


def fly(kind: str, plan: str, speedup: float, log: pathlib.Path) -> list[dict[str, Any]]:
    """One flight of ``plan`` on ``kind``; its records. SystemExit if it did not complete."""
    args = ["--plan", plan, "--speedup", f"{speedup:g}", "--log", str(log)]
    proc = drive.run(kind, args, TIMEOUT_S)
    if proc.returncode != 0:
        sys.exit(f"bench_conformance: {kind} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    header, records = drive.read_log(log)
    print(
        f"# {kind}: {', '.join(header['flown'])} in {header['wall_s']} s wall, "
        f"{header['sim_s']:.0f} s simulated",
        file=sys.stderr,
        flush=True,
    )
    return records


def _fmt(v: float | None) -> str:
    return "—" if v is None else f"{v:.2f}"


def tolerance(reference: float, unit: str) -> float:
    return max(metrics.TOLERANCE_FRACTION * abs(reference), metrics.TOLERANCE_FLOOR.get(unit, 0.0))


def misses_table(rows: Sequence[metrics.Row]) -> str:
    """The acceptance rows outside the tolerance: by how much, and by how much beyond it."""
    lines = [
        "| command | metric | unit | ArduCopter | bundled SITL | difference | tolerance "
        "| beyond tolerance |",
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        if not r.acceptance or r.ok:
            continue
        if r.reference is None or r.value is None:
            lines.append(
                f"| {r.script} | {r.name} | {r.unit} | {_fmt(r.reference)} "
                f"| {_fmt(r.value)} | — | — | — |"
            )
            continue
        diff = r.value - r.reference
        tol = tolerance(r.reference, r.unit)
        lines.append(
            f"| {r.script} | {r.name} | {r.unit} | {r.reference:.2f} | {r.value:.2f} "
            f"| {diff:+.2f} | {tol:.2f} | {abs(diff) - tol:.3f} |"
        )
    return "\n".join(lines)


SOURCES = {
    metrics.TELEMETRY: "The bundled SITL against ArduCopter 4.6.3 SITL's telemetry "
    "(LOCAL_POSITION_NED: what its EKF believed)",
    metrics.TRUTH: "The bundled SITL against ArduCopter 4.6.3 SITL's true motion "
    "(its simulator's SIM2 log)",
}
"""ArduCopter's motion from either source; the bundled SITL's telemetry is its truth (ideal
world)."""


def section(heading: str, rows: Sequence[metrics.Row]) -> str:
    """One comparison: the table, the count within tolerance, the misses, ArduCopter's spread."""
    accepted = [r for r in rows if r.acceptance]
    n_ok = sum(r.ok for r in accepted)
    unsteady = [f"{r.script}: {r.name}" for r in accepted if not r.runs_agree]
    return "\n\n".join(
        [
            f"## {heading}",
            metrics.markdown_table(rows),
            f"**{n_ok} of {len(accepted)}** acceptance figures (bold) within 15 % "
            "(or 0.3 s / 0.3 m / 0.3 m/s) of ArduCopter's mean. The misses:",
            misses_table(rows),
            "ArduCopter's own runs outside that tolerance of their mean: "
            + (", ".join(unsteady) if unsteady else "none")
            + ".",
        ]
    )


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_conformance")
    ap.add_argument("--runs", type=int, default=2, help="ArduCopter flights (default 2)")
    ap.add_argument("--plan", choices=sorted(PLANS), default="full")
    ap.add_argument("--speedup", type=float, default=drive.SPEEDUP)
    ap.add_argument("--out", type=pathlib.Path, default=OUT)
    args = ap.parse_args(argv)
    why = netns.skip_reason()
    if why is not None:
        print(f"bench_conformance: cannot fly ArduCopter here: {why}", file=sys.stderr)
        return 2
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    wall0 = time.monotonic()
    flights = [
        fly("arducopter", args.plan, args.speedup, out / f"arducopter-{i}.jsonl")
        for i in range(1, args.runs + 1)
    ]
    bundled = metrics.analyse(fly("bundled", args.plan, args.speedup, out / "bundled.jsonl"))
    title = f"{args.plan} plan, {args.speedup:g}x, {args.runs} ArduCopter run(s)"
    texts, tables = [], {}
    for source, what in SOURCES.items():
        rows = metrics.compare([metrics.analyse(f, source) for f in flights], bundled)
        texts.append(section(f"{what} ({title})", rows))
        tables[source] = [dataclasses.asdict(r) for r in rows]
    text = "\n\n".join(texts)
    (out / "table.md").write_text(text + "\n")
    (out / "rows.json").write_text(json.dumps(tables, indent=1) + "\n")
    print(text)
    print(f"\n# {time.monotonic() - wall0:.0f} s wall; written to {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
