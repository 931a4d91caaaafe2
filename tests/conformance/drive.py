"""The driver: start one vehicle, fly a plan of scripts on it, write the log.

    python -m tests.conformance.drive --vehicle arducopter|bundled --plan full --log LOG.jsonl

``arducopter`` is ArduPilot's ArduCopter 4.6.3 SITL (:mod:`tests.conformance.netns`: only in
a loopback-only network namespace; started anywhere else, the driver runs itself again inside
one with ``run_in_netns``, or exits 2 saying why it cannot); ``bundled`` is
``python -m sitl`` in its ideal world (no wind, the estimate the truth: ArduCopter's SITL has
neither wind nor sensor errors by default), same home, both at the same speed-up. The driver
writes every message the autopilot sent and the scripts' marks to LOG (JSON lines) and prints
one JSON line: the log, the scripts flown, the wall time and the error that stopped the plan,
if any (exit code 1 then). The metrics are computed from the log, by the caller, with one
module for both vehicles (:mod:`tests.conformance.metrics`).

:func:`run` is how the bench and the tests call the driver: in a subprocess of its own session,
killed with everything it started if it outlives its wall-clock guard.
"""

import argparse
import contextlib
import json
import pathlib
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from typing import Any

from pymavlink import DFReader

from tests.conformance import metrics, netns
from tests.conformance.client import Client, ScriptError
from tests.conformance.scripted import PLANS, SCRIPTS, prepare
from tests.e2e.mavclient import sitl

IDEAL_WORLD = netns.REPO / "tests" / "e2e" / "data" / "ideal_world.yaml"
VEHICLES = ("arducopter", "bundled")
SPEEDUP = 5.0
MODULE = "tests.conformance.drive"


@contextlib.contextmanager
def vehicle(
    kind: str, port: int, speedup: float, keep_logs: pathlib.Path | None = None
) -> Iterator[Any]:
    """The vehicle sending to ``udpin`` on ``port``; stopped (by its pid) on exit. ArduCopter's
    dataflash logs are copied to ``keep_logs`` when it stops."""
    if kind == "arducopter":
        with netns.ArduCopter(
            serial=[f"udpclient:127.0.0.1:{port}"], speedup=speedup, keep_logs=keep_logs
        ) as ac:
            yield ac
    elif kind == "bundled":
        with (
            tempfile.TemporaryDirectory(prefix="conformance-sitl-") as tmp,
            sitl(
                pathlib.Path(tmp),
                [f"udpout:127.0.0.1:{port}"],
                speedup=speedup,
                world=IDEAL_WORLD,
            ) as proc,
        ):
            yield proc
    else:
        raise ValueError(f"unknown vehicle {kind!r}")


def fly(kind: str, scripts: Sequence[str], speedup: float = SPEEDUP) -> dict[str, Any]:
    """Fly ``scripts`` on a fresh vehicle of ``kind``; the records and how it went."""
    wall0 = time.monotonic()
    client = Client.open(speedup)
    flown: list[str] = []
    error = None
    logs = tempfile.TemporaryDirectory(prefix="conformance-logs-")
    try:
        with vehicle(kind, client.port, speedup, pathlib.Path(logs.name)):
            current = "prepare"
            try:
                prepare(client)
                for current in scripts:
                    SCRIPTS[current](client)
                    flown.append(current)
            except ScriptError as exc:
                error = f"{current}: {exc}"
                client.mark("error", text=error)
        client.records += truth_records(pathlib.Path(logs.name))
    finally:
        client.close()
        logs.cleanup()
    return {
        "vehicle": kind,
        "records": client.records,
        "flown": flown,
        "error": error,
        "wall_s": round(time.monotonic() - wall0, 1),
        "sim_s": client.t,
        "speedup": speedup,
    }


TRUTH_PERIOD_MS = 20
"""One true-motion record per this many milliseconds (SIM2 is logged at the loop rate)."""


def truth_records(logs: pathlib.Path) -> list[dict[str, Any]]:
    """ArduCopter SITL's true motion, from its dataflash logs' SIM2 messages (the simulator's
    own position and velocity, NED from home), as records of type
    :data:`tests.conformance.metrics.TRUTH` at 50 Hz; none where there is no log (the
    bundled SITL, whose telemetry in the ideal world is the truth)."""
    out: list[dict[str, Any]] = []
    last_ms = -TRUTH_PERIOD_MS
    for path in sorted(logs.glob("*.BIN")):
        log = DFReader.DFReader_binary(str(path))
        while (m := log.recv_match(type="SIM2")) is not None:
            ms = int(m.TimeUS // 1000)
            if ms - last_ms < TRUTH_PERIOD_MS:
                continue
            last_ms = ms
            out.append(
                {
                    "mavpackettype": metrics.TRUTH,
                    "time_boot_ms": ms,
                    "_t": m.TimeUS / 1e6,
                    **{k: getattr(m, f) for k, f in _SIM2.items()},
                }
            )
    return out


_SIM2 = {"x": "PN", "y": "PE", "z": "PD", "vx": "VN", "vy": "VE", "vz": "VD"}
"""LOCAL_POSITION_NED's fields from SIM2's."""


def write_log(path: pathlib.Path, result: dict[str, Any]) -> None:
    """The log as JSON lines: a header (vehicle, plan, outcome), then every record."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".part")
    with tmp.open("w") as f:
        header = {k: v for k, v in result.items() if k != "records"}
        f.write(json.dumps({"header": header}) + "\n")
        for rec in result["records"]:
            f.write(json.dumps(rec, default=_jsonable) + "\n")
    tmp.replace(path)


def read_log(path: pathlib.Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(header, records) of a log written by :func:`write_log`."""
    with path.open() as f:
        lines = [json.loads(line) for line in f if line.strip()]
    return lines[0]["header"], lines[1:]


def _jsonable(value: object) -> object:
    if isinstance(value, bytes | bytearray):
        return value.decode(errors="replace")
    return str(value)


def start(kind: str, args: Sequence[str]) -> subprocess.Popen[str]:
    """Start ``python -m tests.conformance.drive --vehicle kind args`` in a session of its own:
    ArduCopter inside a fresh loopback-only namespace, the bundled SITL on this machine's
    loopback. Collect it with :func:`tests.conformance.netns.finish`, which kills its whole
    process group (the vehicle too) on a timeout or an interrupted wait."""
    argv = ["--vehicle", kind, *args]
    if kind == "arducopter":
        return netns.popen_in_netns(MODULE, argv)
    return netns.popen([sys.executable, "-m", MODULE, *argv])


def run(
    kind: str, args: Sequence[str], timeout_s: float = 900.0
) -> subprocess.CompletedProcess[str]:
    """:func:`start`, then wait (at most ``timeout_s`` of wall time) for what it printed."""
    return netns.finish(start(kind, args), timeout_s)


def _in_namespace(argv: Sequence[str]) -> int:
    """The driver again, inside a loopback-only namespace (ArduCopter may run only there)."""
    why = netns.skip_reason()
    if why is not None:
        print(f"drive: cannot fly ArduCopter here: {why}", file=sys.stderr)
        return 2
    proc = netns.run_in_netns(MODULE, argv, timeout_s=3600.0)
    sys.stdout.write(proc.stdout)
    sys.stderr.write(proc.stderr)
    return proc.returncode


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.conformance.drive", description=__doc__)
    ap.add_argument("--vehicle", choices=VEHICLES, required=True)
    ap.add_argument("--plan", choices=sorted(PLANS), default="short")
    ap.add_argument("--scripts", help="comma-separated script names instead of a plan")
    ap.add_argument("--log", type=pathlib.Path, required=True)
    ap.add_argument("--speedup", type=float, default=SPEEDUP)
    args = ap.parse_args(argv)
    if args.vehicle == "arducopter" and not netns.loopback_only():
        again = list(sys.argv[1:] if argv is None else argv)
        again += ["--log", str(args.log.resolve())]  # the namespace's driver runs in REPO
        return _in_namespace(again)
    scripts = args.scripts.split(",") if args.scripts else list(PLANS[args.plan])
    unknown = [s for s in scripts if s not in SCRIPTS]
    if unknown:
        ap.error(f"unknown scripts: {', '.join(unknown)}")
    result = fly(args.vehicle, scripts, args.speedup)
    result["plan"] = args.scripts or args.plan
    write_log(args.log, result)
    summary = {k: v for k, v in result.items() if k != "records"}
    summary["log"] = str(args.log)
    print(json.dumps(summary), flush=True)
    return 1 if result["error"] else 0


if __name__ == "__main__":
    sys.exit(main())
