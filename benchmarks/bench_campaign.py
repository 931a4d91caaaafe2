"""Campaign workers: throughput, and memory that must not grow with the number of runs.

Run ``python -m benchmarks.bench_campaign``. Flies a campaign of small-world missions on one
worker process (so every run reuses it) and reports the worker's resident memory after
each run (resident, after a garbage collection), the growth from the second run to the last
(the first warms caches: imports, matplotlib's fonts), and runs per wall minute.
"""

from __future__ import annotations

import json
import pathlib
import tempfile
from typing import Any

from companion.campaign import run_campaign
from companion.config import load_search_config

DATA = pathlib.Path(__file__).resolve().parents[1] / "tests" / "e2e" / "data"
RUNS = 8


def run(runs: int = RUNS) -> dict[str, Any]:
    config = load_search_config(DATA / "small_search.yaml")
    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(tmp)
        summary = run_campaign(
            config, runs=runs, seed=1, out_dir=out, world_path=DATA / "small_world.yaml", workers=1
        )
        runtime = json.loads((out / "runtime.json").read_text())
    (rss,) = runtime["worker_rss_mb"].values()
    return {
        "runs": runs,
        "recall": summary["recall"],
        "wall_s": runtime["wall_s"],
        "runs_per_minute": round(60.0 * runs / runtime["wall_s"], 1),
        "worker_rss_mb_after_each_run": rss,
        "growth_after_second_run_mb": round(rss[-1] - rss[1], 1),
    }


def main() -> None:
    print(json.dumps(run(), indent=2))


if __name__ == "__main__":
    main()
