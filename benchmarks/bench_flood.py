"""Does the SITL keep its pace and answer under a flood? As a ground station sees it.

    python -m benchmarks.bench_flood [--rate 20000] [--seconds 10] [--speedup 1]

Starts ``python -m sitl --speedup K`` sending to a pymavlink ground station, then floods it
from the station's own socket (a ground station gone mad: the one address a udpout link
listens to) with ``--rate`` SET_POSITION_TARGET_LOCAL_NED messages a second, one per
datagram, each with a different absurd position (rejected, every one). Meanwhile the station
counts the vehicle's heartbeats per wall second, sends a command every 1.5 s and times its
COMMAND_ACK. Prints the heartbeat rate (whole run and the worst one-second window), the
command latencies, the STATUSTEXTs received, the sim-to-wall ratio and the SITL's memory
before and after. Run it on an otherwise idle machine.
"""

import argparse
import contextlib
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import threading
import time

import psutil  # type: ignore[import-untyped]

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

REPO = pathlib.Path(__file__).resolve().parents[1]
PROBE_COMMAND = 31337  # unsupported: answered at once with MAV_RESULT_UNSUPPORTED


class _Flood(threading.Thread):
    def __init__(self, conn: mavutil.mavudp, target: tuple[str, int], rate: float) -> None:
        super().__init__(daemon=True)
        enc = mavlink.MAVLink(None, 255, 190)
        self.frames = [
            bytes(
                mavlink.MAVLink_set_position_target_local_ned_message(
                    i, 1, 1, 1, 0, 1e9 + i, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
                ).pack(enc)
            )
            for i in range(5000)
        ]
        self.sock, self.target, self.rate = conn.port, target, rate
        self.sent = 0
        self.stop = threading.Event()

    def run(self) -> None:
        t0 = time.perf_counter()
        while not self.stop.is_set():
            due = (time.perf_counter() - t0) * self.rate
            while self.sent < due:
                with contextlib.suppress(OSError):  # a full buffer: UDP drops
                    self.sock.sendto(self.frames[self.sent % len(self.frames)], self.target)
                self.sent += 1
            time.sleep(0.0005)


def run(rate: float = 20000.0, seconds: float = 10.0, speedup: float = 1.0) -> dict[str, object]:
    gcs = mavutil.mavlink_connection(
        "udpin:127.0.0.1:0", source_system=255, source_component=190, dialect="ardupilotmega"
    )
    port = gcs.port.getsockname()[1]
    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(tmp) / "sitl.out"
        with out.open("w") as f:
            proc = subprocess.Popen(
                [
                    *(sys.executable, "-m", "sitl", "--speedup", str(speedup)),
                    *("--out", f"udpout:127.0.0.1:{port}", "--log-dir", tmp),
                ],
                cwd=REPO,
                stdout=f,
                stderr=subprocess.STDOUT,
            )
        try:
            return _measure(gcs, proc, rate, seconds, speedup) | {"exit_line": _last(out, proc)}
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            gcs.close()


def _last(out: pathlib.Path, proc: subprocess.Popen[bytes]) -> str:
    proc.terminate()
    proc.wait(30)
    lines = out.read_text(errors="replace").strip().splitlines()
    return lines[-1] if lines else ""


def _measure(
    gcs: mavutil.mavudp, proc: subprocess.Popen[bytes], rate: float, seconds: float, k: float
) -> dict[str, object]:
    gcs.wait_heartbeat(timeout=30)
    (sitl_addr,) = gcs.clients
    heartbeats: list[float] = []
    texts = 0
    sim_ms: list[tuple[float, int]] = []

    def pump(until: float, command_sent: float | None = None) -> float | None:
        nonlocal texts
        while time.monotonic() < until:
            m = gcs.recv_match(blocking=True, timeout=0.02)
            if m is None:
                continue
            mtype, now = m.get_type(), time.monotonic()
            if mtype == "HEARTBEAT" and m.get_srcComponent() == 1:
                heartbeats.append(now)
            elif mtype == "STATUSTEXT":
                texts += 1
            elif mtype == "SYSTEM_TIME":
                sim_ms.append((now, m.time_boot_ms))
            elif mtype == "COMMAND_ACK" and m.command == PROBE_COMMAND and command_sent:
                return now - command_sent
        return None

    pump(time.monotonic() + 2.0)
    rss0 = psutil.Process(proc.pid).memory_info().rss
    flood = _Flood(gcs, sitl_addr, rate)
    t0 = time.monotonic()
    flood.start()
    latencies: list[float | None] = []
    while time.monotonic() - t0 < seconds:
        pump(min(time.monotonic() + 1.5, t0 + seconds))
        sent = time.monotonic()
        gcs.mav.command_long_send(1, 1, PROBE_COMMAND, 0, 0, 0, 0, 0, 0, 0, 0)
        latencies.append(pump(sent + 5.0, sent))
    t1 = time.monotonic()
    flood.stop.set()
    flood.join()
    rss1 = psutil.Process(proc.pid).memory_info().rss
    during = [h for h in heartbeats if t0 <= h <= t1]
    windows = [sum(1 for h in during if t0 + i <= h < t0 + i + 1) for i in range(int(t1 - t0))]
    inside = [(w, s) for w, s in sim_ms if t0 <= w <= t1]
    ratio = (
        (inside[-1][1] - inside[0][1]) / 1000.0 / (inside[-1][0] - inside[0][0])
        if len(inside) > 1
        else None
    )
    return {
        "speedup": k,
        "flood_rate_per_s": round(flood.sent / (t1 - t0)),
        "seconds": round(t1 - t0, 1),
        "heartbeats_per_s": round(len(during) / (t1 - t0), 2),
        "heartbeats_per_1s_window": [min(windows, default=0), max(windows, default=0)],
        "command_latency_s": [None if x is None else round(x, 3) for x in latencies],
        "statustexts": texts,
        "sim_per_wall": None if ratio is None else round(ratio, 2),
        "sitl_rss_mb": [round(rss0 / 2**20, 1), round(rss1 / 2**20, 1)],
    }


def main() -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_flood")
    p.add_argument("--rate", type=float, default=20000.0)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--speedup", type=float, default=1.0)
    args = p.parse_args()
    print(json.dumps(run(args.rate, args.seconds, args.speedup), indent=2))


if __name__ == "__main__":
    main()
