"""Start-up: how soon each program is doing its job after ``exec``, in wall seconds.

Run ``python -m benchmarks.bench_startup``. Two figures, each the median of a few runs:

- ``sitl_first_heartbeat_s``: ``python -m sitl`` (the default world, paced) from the moment it
  is started until its first HEARTBEAT arrives on a UDP socket of this process;
- ``sim_takeoff_s``: ``python -m companion sim --fast`` from the moment it is started until it
  announces the take-off phase (its phase lines on stderr); then it is stopped with SIGINT, as
  a user's Ctrl-C, and must exit within its own shutdown.

Both include Python's own start-up and every import; the machine should be otherwise idle.
"""

from __future__ import annotations

import json
import pathlib
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

REPO = pathlib.Path(__file__).resolve().parents[1]
REPEATS = 5
TIMEOUT_S = 60.0
GOALS_S = {"sitl_first_heartbeat_s": 1.2, "sim_takeoff_s": 3.0}
"""Issue 10's goals for both figures, seconds."""


def _sitl_first_heartbeat_s() -> float:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(TIMEOUT_S)
        port = sock.getsockname()[1]
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [sys.executable, "-m", "sitl", "--log-dir", tmp]
            cmd += ["--out", f"udpout:127.0.0.1:{port}"]
            t0 = time.perf_counter()
            proc = subprocess.Popen(
                cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
            )
            try:
                parser = mavlink.MAVLink(None)
                while True:
                    data, _ = sock.recvfrom(65536)
                    msgs = parser.parse_buffer(data) or []
                    if any(m.get_type() == "HEARTBEAT" for m in msgs):
                        return time.perf_counter() - t0
            finally:
                proc.terminate()
                proc.wait(TIMEOUT_S)


def _sim_takeoff_s() -> float:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "companion", "sim", "--fast", "--out-dir", tmp]
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
        assert proc.stderr is not None
        try:
            for line in proc.stderr:
                if line.rstrip().endswith("] takeoff"):
                    return time.perf_counter() - t0
            raise RuntimeError(f"companion sim never took off (exit {proc.wait()})")
        finally:
            proc.send_signal(signal.SIGINT)
            proc.communicate(timeout=TIMEOUT_S)


def run(repeats: int = REPEATS) -> dict[str, Any]:
    """Medians (and ranges) of ``repeats`` runs of each, seconds."""
    out: dict[str, Any] = {}
    for name, fn in (
        ("sitl_first_heartbeat_s", _sitl_first_heartbeat_s),
        ("sim_takeoff_s", _sim_takeoff_s),
    ):
        runs = [fn() for _ in range(repeats)]
        out[name] = {
            "median": round(statistics.median(runs), 3),
            "min": round(min(runs), 3),
            "max": round(max(runs), 3),
        }
    return out


def main() -> None:
    r = run()
    for name, goal in GOALS_S.items():
        f = r[name]
        print(
            f"{name}: median {f['median']:.2f} s ({f['min']:.2f}-{f['max']:.2f}), goal {goal:g} s"
        )
    print(json.dumps(r, indent=2))


if __name__ == "__main__":
    main()
