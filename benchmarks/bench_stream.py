"""Does the setpoint stream keep its rate in a paced flight? Gaps as the vehicle saw them.

    python -m benchmarks.bench_stream [--speedup 10] [--seed 3]

Flies ``companion sim --speedup K`` (the SITL paced against the wall clock, as a user watches
it) on the small world and reads the tlog: each setpoint the companion sent is stamped with
the vehicle's clock when it went out, so a stall of the companion — a fit, a plan, the
coverage inside a tick — shows as a gap between two consecutive setpoints longer than one
control period, however evenly the setpoints' own time fields are spaced. Prints the largest
gap in control periods and how many exceed 1.5 periods. Run it on an otherwise idle machine:
a paced run shares the CPU with everything else.
"""

import argparse
import json
import pathlib
import socket
import subprocess
import sys
import tempfile

import numpy as np

from companion.config import load_search_config
from companion.tlog import read_tlog

REPO = pathlib.Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "e2e" / "data"


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run(speedup: float = 10.0, seed: int = 3) -> dict[str, float]:
    search = DATA / "small_search.yaml"
    period = load_search_config(search).setpoint_period_s
    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(tmp) / "run"
        gcs = f"udpout:127.0.0.1:{_free_udp_port()}"
        subprocess.run(
            [
                *(sys.executable, "-m", "companion", "sim", "--speedup", str(speedup)),
                *("--gcs", gcs, "--seed", str(seed), "--out-dir", str(out)),
                *("--search", str(search), "--world", str(DATA / "small_world.yaml")),
            ],
            cwd=REPO,
            check=True,
            capture_output=True,
            timeout=900,
        )
        # Whole microseconds, as the tlog stores them: in float seconds since the epoch a gap of
        # exactly 1.5 periods (60 ms: one telemetry frame late at 25 Hz) reads as 1.5000000x.
        sent = np.array(
            [
                round(item.timestamp_s * 1e6)
                for item in read_tlog(out / "flight.tlog")
                if item.msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
                and item.msg.get_srcComponent() == 191
            ],
            dtype=np.int64,
        )
        outcome = json.loads((out / "report.json").read_text())["outcome"]
    period_us = round(period * 1e6)
    gaps_us = np.diff(sent)
    gaps = gaps_us / period_us
    return {
        "speedup": speedup,
        "outcome": outcome,
        "setpoints": int(sent.size),
        "max_gap_periods": round(float(gaps.max()), 2),
        "gaps_over_1_5_periods": int(np.sum(2 * gaps_us > 3 * period_us)),
        "p99_gap_periods": round(float(np.percentile(gaps, 99)), 2),
    }


def main() -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_stream")
    p.add_argument("--speedup", type=float, default=10.0)
    p.add_argument("--seed", type=int, default=3)
    args = p.parse_args()
    print(json.dumps(run(args.speedup, args.seed), indent=2))


if __name__ == "__main__":
    main()
