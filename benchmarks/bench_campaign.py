"""Campaign workers: throughput, and memory that must not grow with the number of runs.

Run ``python -m benchmarks.bench_campaign``. Flies a campaign of small-world missions on one
worker process (so every run reuses it) and reports the worker's resident memory after
each run (resident, after a garbage collection), the growth from the second run to the last
(the first warms caches: imports, matplotlib's fonts), and runs per wall minute.

``--runs N --workers W``: N runs on W workers; each worker's memory after each of its runs,
and its growth from its second run to its last (issue 10's "flat over 1,000 runs").

``python -m benchmarks.bench_campaign --scaling``: the same 20 runs on one worker and then
on two, and the ratio of their throughputs (issue 10's goal: at least 1.85 on two cores).
Each run is two processes (the companion and its SITL) that take turns in lockstep, so one
run keeps about one core busy.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile
from typing import Any

from companion.campaign import run_campaign
from companion.config import load_search_config

DATA = pathlib.Path(__file__).resolve().parents[1] / "tests" / "e2e" / "data"
RUNS = 8


SCALING_RUNS = 20


def _campaign(runs: int, workers: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """The summary and runtime.json of a small-world campaign."""
    config = load_search_config(DATA / "small_search.yaml")
    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(tmp)
        summary = run_campaign(
            config,
            runs=runs,
            seed=1,
            out_dir=out,
            world_path=DATA / "small_world.yaml",
            workers=workers,
        )
        return summary, json.loads((out / "runtime.json").read_text())


def run(runs: int = RUNS, workers: int = 1) -> dict[str, Any]:
    summary, runtime = _campaign(runs, workers=workers)
    per_worker = list(runtime["worker_rss_mb"].values())
    out: dict[str, Any] = {
        "runs": runs,
        "workers": workers,
        "recall": summary["recall"],
        "wall_s": runtime["wall_s"],
        "runs_per_minute": round(60.0 * runs / runtime["wall_s"], 1),
        "growth_after_second_run_mb": [
            round(rss[-1] - rss[1], 1) if len(rss) > 1 else None for rss in per_worker
        ],
        "worker_rss_mb_max": [max(rss) for rss in per_worker],
    }
    if workers == 1:
        (out["worker_rss_mb_after_each_run"],) = per_worker
    else:
        out["worker_rss_mb_after_each_run"] = per_worker
    return out


def scaling(runs: int = SCALING_RUNS) -> dict[str, Any]:
    """Throughput of one worker and of two on the same campaign, and their ratio."""
    out: dict[str, Any] = {"runs": runs}
    for workers in (1, 2):
        summary, runtime = _campaign(runs, workers)
        out[f"workers_{workers}"] = {
            "wall_s": runtime["wall_s"],
            "runs_per_minute": round(60.0 * runs / runtime["wall_s"], 2),
            "recall": summary["recall"],
            "worker_rss_mb_after_each_run": list(runtime["worker_rss_mb"].values()),
        }
    out["two_over_one"] = round(out["workers_1"]["wall_s"] / out["workers_2"]["wall_s"], 3)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scaling", action="store_true", help="one worker against two")
    parser.add_argument("--runs", type=int, default=RUNS, help=f"missions (default {RUNS})")
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    args = parser.parse_args()
    if args.runs < 1 or args.workers < 1:
        parser.error("--runs and --workers must be at least 1")
    print(json.dumps(scaling() if args.scaling else run(args.runs, args.workers), indent=2))


if __name__ == "__main__":
    main()
