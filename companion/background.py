"""Work beside the control loop: fits and coverage never delay a setpoint.

A dipole fit costs tens of milliseconds and the coverage of a whole track a few hundred: run
inside a control tick, they stall the setpoint stream, and the autopilot flies on along the
last target (against ArduCopter at ×5, 9 m ahead of the command). :class:`Background` runs each
job beside the loop and hands its result over at a tick no earlier than ``latency_s`` after it
was asked for:

- ``deterministic`` (lockstep runs, tests): exactly at that tick, waiting for the worker if it
  is not done yet (the simulator waits for the companion anyway), so that one seed still gives
  one result;
- otherwise (a paced or real flight): at the first tick from then on at which it is done,
  never waiting: the control loop keeps its rate whatever the worker costs.

Where the job runs follows from that: in a deterministic run, on a worker thread (the loop
waits for the simulator anyway, and a thread costs nothing to start); otherwise in a worker
*process*. A thread would share the interpreter's lock with the control loop: a fit of 50 ms
in pure-Python-heavy scipy code keeps the loop from the lock for whole control periods, which
no switch interval cures (a paced flight measured gaps of 20 periods that way). The process
is started at once, dies with the companion, and is replaced by a thread if it is lost (a
job that cannot be run beside the loop must still run). Jobs must therefore be picklable:
module-level functions, or ``functools.partial`` of them, with picklable arguments.

One job per name at a time: asking again before its result is taken replaces the one still
waiting, so the result is always the newest the worker could give.
"""

import concurrent.futures
import importlib
import logging
import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

from companion import realtime
from companion.child import die_with_parent

log = logging.getLogger(__name__)

LATENCY_S = 0.12
"""When a result is taken up at the earliest: three control periods at 25 Hz."""


WORKER_NICE = 10
"""The worker process's niceness: on two cores it competes with the simulator and the control
loop, and at nice 0 the loop's wake-ups waited behind it for a scheduler slice (a paced flight
at 10x: 84 gaps over 1.5 control periods, 16-34 at nice 10). A fit then takes longer on a
loaded machine; the mission holds the vehicle meanwhile, never flies on without it."""


def _worker_start(companion: int) -> None:
    """In the worker process: die with the companion, leave Ctrl-C to it, yield the CPU."""
    die_with_parent(companion)
    os.nice(WORKER_NICE)


def _warm_up() -> None:
    """Import the jobs' modules while the vehicle is still on the ground."""
    for module in ("companion.localise", "companion.flown"):
        importlib.import_module(module)


def _thread_pool() -> concurrent.futures.Executor:
    return concurrent.futures.ThreadPoolExecutor(
        max_workers=1, thread_name_prefix="companion-fit", initializer=realtime.normal
    )


@dataclass
class _Job:
    due_s: float
    future: "concurrent.futures.Future[Any]"
    fn: Callable[[], Any]


class Background:
    """Jobs by name on one worker: a thread when deterministic, else a process (module doc)."""

    def __init__(self, deterministic: bool = True, latency_s: float = LATENCY_S) -> None:
        self.deterministic = deterministic
        self.latency_s = latency_s
        self._pool: concurrent.futures.Executor
        if not deterministic:
            self._pool = concurrent.futures.ProcessPoolExecutor(
                max_workers=1,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_worker_start,
                initargs=(os.getpid(),),
            )
            self._pool.submit(_warm_up)
        else:
            self._pool = _thread_pool()
        self._jobs: dict[str, _Job] = {}
        self._waiting: dict[str, tuple[float, Callable[[], Any]]] = {}

    def submit(self, name: str, now_s: float, fn: Callable[[], Any]) -> None:
        """Run ``fn()`` beside the loop; ``take(name, …)`` gives its result from
        ``now + latency`` on."""
        if name in self._jobs:
            # Run when the current one is taken (not when it is done: that depends on the
            # wall clock, and a deterministic run must not).
            self._waiting[name] = (now_s, fn)
            return
        self._jobs[name] = _Job(now_s + self.latency_s - 1e-9, self._run(fn), fn)

    def _run(self, fn: Callable[[], Any]) -> "concurrent.futures.Future[Any]":
        try:
            return self._pool.submit(fn)
        except BrokenProcessPool:
            self._lost_worker()
            return self._pool.submit(fn)

    def _lost_worker(self) -> None:
        if not isinstance(self._pool, concurrent.futures.ProcessPoolExecutor):
            return  # already replaced, by an earlier job of the same lost worker
        log.warning("background worker process lost: jobs now run on a thread")
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = _thread_pool()

    def busy(self, name: str) -> bool:
        """A job of that name is asked for and its result not yet taken."""
        return name in self._jobs or name in self._waiting

    def take(self, name: str, now_s: float, wait: bool = True) -> tuple[bool, Any]:
        """``(True, result)`` once the job is due and done; ``(False, None)`` before.

        ``wait=False``: never wait, even in a deterministic run (for results that only go on
        the display, never into a decision or the report).
        An exception in the job is raised here, in the control loop, where the mission's own
        fault handling takes it.
        """
        job = self._jobs.get(name)
        if job is None or now_s < job.due_s:
            return False, None
        if (not self.deterministic or not wait) and not job.future.done():
            return False, None
        try:
            result = job.future.result()
        except BrokenProcessPool:
            # The worker died under the job (killed, out of memory): run it again, on a thread.
            self._lost_worker()
            job.future = self._run(job.fn)
            return False, None
        del self._jobs[name]
        waiting = self._waiting.pop(name, None)
        if waiting is not None:
            self.submit(name, max(now_s, waiting[0]), waiting[1])
        return True, result

    def cancel(self, name: str) -> None:
        """Forget a job (its result will never be taken)."""
        self._waiting.pop(name, None)
        job = self._jobs.pop(name, None)
        if job is not None:
            job.future.cancel()

    def close(self) -> None:
        """Drop what is queued and stop the worker now: a job still running (at nice 10, on a
        busy machine, perhaps still importing SciPy) is not waited for. Python joins a
        process pool's worker at exit, so a worker left running would hold a Ctrl-C'd
        companion for as long as it takes (24 s measured with the cores busy)."""
        # The executor has no public way to stop its workers before Python 3.14's
        # terminate_workers; its process table (which shutdown forgets) is the one it reads.
        workers = list((getattr(self._pool, "_processes", None) or {}).values())
        self._pool.shutdown(wait=False, cancel_futures=True)
        for worker in workers:
            if worker.is_alive():
                worker.terminate()
