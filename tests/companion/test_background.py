"""Work beside the control loop: when a result is taken up, and where the work runs.

A deterministic run takes each result at a fixed tick; a paced or real flight runs the work in
a worker process (so that a fit never holds the control loop's interpreter lock), which dies
with the companion and, if it is lost, is replaced rather than leaving the mission without
its fits.
"""

import functools
import os
import signal
import subprocess
import sys
import time

import pytest

from companion.background import Background
from companion.localise import fit_dipole
from tests.companion.test_localise import REALISTIC, scene

WAIT_S = 60.0
"""How long a test waits for a worker process (started with spawn: a second when idle)."""


def _take(bg: Background, name: str, now_s: float) -> object:
    """The result, polling as a paced control loop would until the worker is done."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        ready, result = bg.take(name, now_s)
        if ready:
            return result
        time.sleep(0.01)
    raise AssertionError(f"no result for {name!r} within {WAIT_S} s")


def test_a_deterministic_result_is_taken_at_its_due_tick_never_before() -> None:
    bg = Background(deterministic=True, latency_s=0.12)
    try:
        bg.submit("x", 10.0, functools.partial(sum, [1, 2, 3]))
        assert bg.take("x", 10.08) == (False, None)
        assert bg.take("x", 10.12) == (True, 6)
        assert not bg.busy("x")
    finally:
        bg.close()


def test_a_second_request_runs_only_after_the_first_result_is_taken() -> None:
    bg = Background(deterministic=True, latency_s=0.12)
    try:
        bg.submit("x", 0.0, functools.partial(sum, [1]))
        bg.submit("x", 0.04, functools.partial(sum, [2]))
        assert bg.take("x", 0.12) == (True, 1)
        assert bg.take("x", 0.2) == (False, None)  # asked at 0.04, started at 0.12
        assert bg.take("x", 0.24) == (True, 2)
    finally:
        bg.close()


def test_a_paced_flight_fits_in_another_process_with_the_same_result() -> None:
    readings = scene(1, REALISTIC).readings
    here = fit_dipole(readings)
    bg = Background(deterministic=False)
    try:
        bg.submit("pid", 0.0, os.getpid)
        assert _take(bg, "pid", 1.0) != os.getpid()
        bg.submit("fit", 1.0, functools.partial(fit_dipole, readings))
        there = _take(bg, "fit", 2.0)
        assert there == here
    finally:
        bg.close()


def test_a_lost_worker_process_is_replaced_and_the_job_still_runs() -> None:
    bg = Background(deterministic=False)
    try:
        bg.submit("pid", 0.0, os.getpid)
        worker = _take(bg, "pid", 1.0)
        assert isinstance(worker, int)
        bg.submit("slow", 1.0, functools.partial(time.sleep, 2.0))
        os.kill(worker, signal.SIGKILL)
        _take(bg, "slow", 2.0)
        bg.submit("sum", 2.0, functools.partial(sum, [4, 5]))
        assert _take(bg, "sum", 3.0) == 9
    finally:
        bg.close()


def test_closing_stops_a_worker_busy_with_a_job_at_once() -> None:
    """A Ctrl-C'd companion exits when its loop is done, not when the worker's job is: Python
    joins a process pool's workers at exit (a busy machine held one for 24 s that way)."""
    bg = Background(deterministic=False)
    bg.submit("pid", 0.0, os.getpid)
    worker = _take(bg, "pid", 1.0)
    assert isinstance(worker, int)
    bg.submit("long", 1.0, functools.partial(time.sleep, 120.0))
    time.sleep(0.2)  # the job has reached the worker
    started = time.monotonic()
    bg.close()
    while _alive(worker) and time.monotonic() - started < 10.0:
        time.sleep(0.02)
    assert not _alive(worker), "the worker still runs its job after close()"


CHILD = """
import os, sys, time
from companion.background import Background

if __name__ == "__main__":
    bg = Background(deterministic=False)
    bg.submit("pid", 0.0, os.getpid)
    while not (r := bg.take("pid", 1.0))[0]:
        time.sleep(0.01)
    print(r[1], flush=True)
    time.sleep(600)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_the_worker_process_dies_with_a_killed_companion(tmp_path: "os.PathLike[str]") -> None:
    script = os.path.join(tmp_path, "companion_like.py")
    with open(script, "w") as f:
        f.write(CHILD)
    proc = subprocess.Popen([sys.executable, script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        worker = int(proc.stdout.readline())
        assert _alive(worker)
        proc.kill()
        proc.wait()
        deadline = time.monotonic() + WAIT_S
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(worker), "the worker outlived the companion"
    finally:
        proc.kill()
        proc.wait()
