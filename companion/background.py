"""Work beside the control loop: fits and coverage never delay a setpoint.

A dipole fit costs tens of milliseconds and the coverage of a whole track a few hundred: run
inside a control tick, they stall the setpoint stream, and the autopilot flies on along the
last target (against ArduCopter at ×5, 9 m ahead of the command). :class:`Background` runs each
job on a worker thread and hands its result over at a tick no earlier than ``latency_s``
after it was asked for:

- ``deterministic`` (lockstep runs, tests): exactly at that tick, waiting for the worker if it
  is not done yet (the simulator waits for the companion anyway), so that one seed still gives
  one result;
- otherwise (a paced or real flight): at the first tick from then on at which it is done,
  never waiting: the control loop keeps its rate whatever the worker costs.

One job per name at a time: asking again before its result is taken replaces the one still
waiting, so the result is always the newest the worker could give.
"""

import concurrent.futures
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

log = logging.getLogger(__name__)

LATENCY_S = 0.12
"""When a result is taken up at the earliest: three control periods at 25 Hz."""


@dataclass
class _Job:
    due_s: float
    future: "concurrent.futures.Future[Any]"


class Background:
    """Jobs by name on one worker thread; see the module doc."""

    def __init__(self, deterministic: bool = True, latency_s: float = LATENCY_S) -> None:
        self.deterministic = deterministic
        self.latency_s = latency_s
        self._pool = concurrent.futures.ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="companion-fit"
        )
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
        self._jobs[name] = _Job(now_s + self.latency_s - 1e-9, self._pool.submit(fn))

    def busy(self, name: str) -> bool:
        """A job of that name is asked for and its result not yet taken."""
        return name in self._jobs or name in self._waiting

    def take(self, name: str, now_s: float) -> tuple[bool, Any]:
        """``(True, result)`` once the job is due and done; ``(False, None)`` before.

        An exception in the job is raised here, in the control loop, where the mission's own
        fault handling takes it.
        """
        job = self._jobs.get(name)
        if job is None or now_s < job.due_s:
            return False, None
        if not self.deterministic and not job.future.done():
            return False, None
        del self._jobs[name]
        result = job.future.result()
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
        self._pool.shutdown(wait=False, cancel_futures=True)
