"""Monte Carlo campaigns: many seeded missions, summarised.

Each run is a whole ``companion sim --fast`` mission (the SITL and the companion in lockstep,
so a seed gives one result) with its own folder of outputs. Runs go to a local process pool
by default, or to a Dask cluster when a scheduler address is given; either way the summary
depends only on the seeds: recall, localisation error percentiles, mission time percentiles,
outcomes.

Ctrl-C (SIGINT to the campaign, or to its process group from a terminal) starts no more runs,
ends the ones under way, and writes the summary of the runs done, marked ``interrupted``; a
second Ctrl-C while the workers end their runs kills them (and with them their SITLs).
"""

import contextlib
import gc
import json
import logging
import multiprocessing
import os
import pathlib
import resource
import signal
import threading
import time
from collections.abc import Callable, Generator, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from itertools import islice
from typing import Any

import numpy as np

from companion.child import die_with_parent
from companion.config import SearchConfig
from companion.errors import CompanionError
from companion.lockstep import SimRequest, simulate
from companion.report import write_json, write_text_atomic

log = logging.getLogger(__name__)

PERCENTILES = (50, 90, 95, 100)
MAX_RUNS = 100_000
"""The most runs one campaign flies (about a day of two workers on the tiny world)."""
QUEUED_PER_WORKER = 2
"""Runs handed to the local pool ahead of each worker: the rest wait in the campaign, not as
futures (a million of them would hold gigabytes before the first run starts)."""
WORKER_GRACE_S = 30.0
"""After an interrupt, how long the workers are given to end their runs before they are
killed."""


class CampaignError(CompanionError):
    """The campaign could not run (no cluster at the address, every run failed, ...)."""


@dataclass(frozen=True)
class RunSpec:
    """One mission of a campaign (picklable: it travels to a worker process or machine)."""

    seed: int
    config: SearchConfig
    out_dir: pathlib.Path
    world_path: pathlib.Path | None
    link_faults: tuple[str, ...] = ()
    """The SITL's link-fault options (``--link-loss P`` ...)."""


_stopping = False
"""Set in a pool worker by a Ctrl-C: the runs already queued to it are not flown."""


def _note_stop(signum: int, frame: object) -> None:
    global _stopping  # noqa: PLW0603 - the one piece of a worker's state a signal may set
    _stopping = True


def _worker_start(campaign: int) -> None:
    """A pool worker only notes a Ctrl-C (raised between runs, it would end the worker with a
    traceback and break the pool); :func:`run_one` stops at it. A campaign killed outright
    takes its workers with it (and they their SITLs)."""
    die_with_parent(campaign)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the campaign's own, forked with it
    signal.signal(signal.SIGINT, _note_stop)


def run_one(spec: RunSpec) -> dict[str, Any]:
    """Fly one seeded mission in lockstep; its report.json as a dict (plus the worker's RSS).

    In a pool worker, a Ctrl-C ends the mission under way at its next control tick (the
    report says INTERRUPTED; the SITL is stopped), and the runs queued after it raise
    KeyboardInterrupt. The signal only sets a flag: raised from the handler, it could land
    anywhere (in the fork that starts a SITL, as "Exception ignored" and a traceback)."""
    if threading.current_thread() is not threading.main_thread():  # a Dask worker's thread
        return _run_one(spec, lambda: 0)
    if _stopping:
        raise KeyboardInterrupt
    previous = signal.signal(signal.SIGINT, _note_stop)
    try:
        return _run_one(spec, lambda: 2 if _stopping else 0)  # 2: stop, no waiting
    finally:
        signal.signal(signal.SIGINT, previous)


def _run_one(spec: RunSpec, stop_check: Callable[[], int]) -> dict[str, Any]:
    t0 = time.perf_counter()
    try:
        result = simulate(
            SimRequest(
                config=spec.config,
                out_dir=spec.out_dir,
                seed=spec.seed,
                world_path=spec.world_path,
                link_faults=spec.link_faults,
            ),
            stop_check=stop_check,
        )
        report = result.report.to_json()
    except Exception as exc:  # one failed run must not end a campaign of hundreds
        log.exception("seed %d failed", spec.seed)
        report = {"seed": spec.seed, "outcome": "ERROR", "error": repr(exc), "victims": []}
    report["wall_s"] = round(time.perf_counter() - t0, 2)
    gc.collect()
    report["worker_rss_mb"] = round(_resident_mb(), 1)
    report["worker_pid"] = os.getpid()
    return report


def _resident_mb() -> float:
    """This process's resident memory now (Linux), else its peak so far."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _percentiles(values: Sequence[float]) -> dict[str, float] | None:
    if not values:
        return None
    arr = np.asarray(values, dtype=float)
    return {f"p{p}": round(float(np.percentile(arr, p)), 4) for p in PERCENTILES} | {
        "mean": round(float(arr.mean()), 4)
    }


def summarise(reports: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Campaign statistics from the runs' reports (in seed order, so independent of timing)."""
    reports = sorted(reports, key=lambda r: r["seed"])
    expected = sum(int(r.get("expected_victims", 0)) for r in reports)
    found = sum(int(r.get("found", 0)) for r in reports)
    errors: dict[str, list[float]] = {"l1": [], "horizontal": [], "euclidean": []}
    for r in reports:
        for v in r["victims"]:
            err = v.get("error_m")
            if err:
                for k, values in errors.items():
                    values.append(float(err[k]))
    outcomes: dict[str, int] = {}
    for r in reports:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    times = [float(r["mission_time_s"]) for r in reports if "mission_time_s" in r]
    return {
        "runs": len(reports),
        "seeds": [r["seed"] for r in reports],
        "outcomes": dict(sorted(outcomes.items())),
        "victims_expected": expected,
        "victims_found": found,
        "recall": round(found / expected, 4) if expected else None,
        "error_m": {k: _percentiles(v) for k, v in errors.items()},
        "mission_time_s": _percentiles(times),
    }


def table(summary: dict[str, Any]) -> str:
    recall = summary["recall"]
    lines = [
        f"{summary['runs']} runs: {summary['victims_found']}/{summary['victims_expected']} victims "
        f"found (recall {'—' if recall is None else f'{100 * recall:.1f} %'}), "
        f"outcomes {summary['outcomes']}",
    ]
    for key, label in (("l1", "L1"), ("horizontal", "horizontal"), ("euclidean", "3-D")):
        p = summary["error_m"][key]
        if p:
            lines.append(
                f"  error {label:<10} mean {p['mean']:.3f} m  p50 {p['p50']:.3f}  "
                f"p90 {p['p90']:.3f}  p95 {p['p95']:.3f}  max {p['p100']:.3f}"
            )
    t = summary["mission_time_s"]
    if t:
        lines.append(
            f"  mission time     mean {t['mean']:.0f} s  p50 {t['p50']:.0f}  p90 {t['p90']:.0f}  "
            f"max {t['p100']:.0f}"
        )
    return "\n".join(lines)


def _local(specs: Iterable[RunSpec], workers: int) -> Generator[dict[str, Any], None, None]:
    pool = ProcessPoolExecutor(
        max_workers=workers, initializer=_worker_start, initargs=(os.getpid(),)
    )
    done = False
    todo: Iterator[RunSpec] = iter(specs)
    try:
        pending: set[Future[dict[str, Any]]] = {
            pool.submit(run_one, s) for s in islice(todo, QUEUED_PER_WORKER * workers)
        }
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            pending |= {pool.submit(run_one, s) for s in islice(todo, len(finished))}
            for f in finished:
                yield f.result()
        done = True
    finally:
        # Interrupted: no run more. The workers are told too (a terminal's Ctrl-C reached
        # them already; a SIGINT to this process alone did not), and Python waits for them to
        # end their runs at exit, while the summary of the others is written.
        pool.shutdown(wait=done, cancel_futures=True)
        if not done:
            for worker in multiprocessing.active_children():
                with contextlib.suppress(OSError):
                    os.kill(worker.pid or 0, signal.SIGINT)


def _end_workers(grace_s: float = WORKER_GRACE_S) -> None:
    """After an interrupt: wait for the local pool's workers to end their runs (each stops at
    its next control tick, its SITL with it); a second Ctrl-C, or the grace running out,
    kills them. Without this, Python's exit would wait for them with no way to stop it."""
    again = False

    def _again(signum: int, frame: object) -> None:
        nonlocal again
        again = True

    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, _again) if main else None
    try:
        deadline = time.monotonic() + grace_s
        while multiprocessing.active_children() and not again and time.monotonic() < deadline:
            time.sleep(0.05)
        for child in multiprocessing.active_children():
            child.kill()  # its SITL dies with it (die_with_parent)
            child.join(5.0)
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)


def _dask(specs: Sequence[RunSpec], scheduler: str) -> Generator[dict[str, Any], None, None]:
    try:
        # Optional (the "cluster" extra): only a campaign on a cluster needs it.
        from distributed import Client  # noqa: PLC0415
        from distributed import as_completed as dask_completed  # noqa: PLC0415
    except ImportError:
        raise CampaignError(
            "--scheduler needs dask.distributed: pip install '.[cluster]'"
        ) from None
    try:
        client = Client(scheduler, timeout=5)
    except (OSError, TimeoutError) as exc:
        raise CampaignError(f"--scheduler: no Dask scheduler at {scheduler} ({exc})") from None
    futures = []
    try:
        futures = client.map(run_one, specs, pure=False)
        for f in dask_completed(futures):
            yield f.result()
    finally:
        client.cancel(futures)
        client.close()


def run_campaign(
    config: SearchConfig,
    *,
    runs: int,
    seed: int,
    out_dir: pathlib.Path,
    world_path: pathlib.Path | None = None,
    link_faults: tuple[str, ...] = (),
    workers: int | None = None,
    scheduler: str | None = None,
    on_result: Callable[[dict[str, Any], int, int], None] = lambda r, done, total: None,
) -> dict[str, Any]:
    """Fly ``runs`` missions with seeds ``seed .. seed+runs-1``; write and return the summary."""
    if not 1 <= runs <= MAX_RUNS:
        raise CampaignError(f"--runs: {runs} outside 1..{MAX_RUNS}")
    out_dir.mkdir(parents=True, exist_ok=True)
    root = out_dir.resolve()
    specs = (
        RunSpec(seed + i, config, root / f"seed-{seed + i:05d}", world_path, link_faults)
        for i in range(runs)
    )
    started = time.perf_counter()
    if scheduler is not None:
        results = _dask(list(specs), scheduler)
    else:
        results = _local(specs, workers or max(1, os.cpu_count() or 1))
    reports: list[dict[str, Any]] = []
    interrupted = False
    try:
        for r in results:
            reports.append(r)
            on_result(r, len(reports), runs)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        results.close()
    if reports and all(r["outcome"] == "ERROR" for r in reports):
        raise CampaignError(f"every run failed (e.g. {reports[0].get('error', 'see the runs')})")
    summary = summarise(reports)
    if interrupted:
        summary |= {"interrupted": True, "runs_asked": runs}
    wall = time.perf_counter() - started
    by_seed = sorted(reports, key=lambda x: x["seed"])
    pids = sorted({r["worker_pid"] for r in reports})
    # How the campaign ran (timing, each worker's resident memory after each of its runs): kept
    # apart from the summary, which depends on the seeds alone.
    runtime = {
        "wall_s": round(wall, 1),
        "workers": len(pids),
        "worker_rss_mb": {
            str(pid): [r["worker_rss_mb"] for r in by_seed if r["worker_pid"] == pid]
            for pid in pids
        },
        "run_wall_s": {str(r["seed"]): r["wall_s"] for r in by_seed},
    }
    write_json(out_dir / "campaign.json", summary)
    write_json(out_dir / "runtime.json", runtime)
    lines = [
        json.dumps({k: v for k, v in r.items() if not k.startswith(("worker", "wall"))})
        for r in by_seed
    ]
    write_text_atomic(out_dir / "runs.jsonl", "".join(line + "\n" for line in lines))
    if interrupted and scheduler is None:
        _end_workers()
    return summary
