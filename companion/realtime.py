"""The control loop's scheduling: a low real-time priority where the system allows it.

ArduPilot's Linux HAL runs its main loop at SCHED_FIFO; a companion that must answer every
control period is in the same position. Paced on two cores beside the simulator and the
fit worker, the loop's wake-ups were sometimes served 5-10 ms late by the normal scheduler
(a gap of two control periods at 10x); a real-time thread is woken at once. It blocks in
``select`` between ticks, so it takes nothing from the rest of the machine while idle.

Only the control loop's thread is raised: the helper threads lower themselves back
(:func:`normal`), and processes it starts (the fit worker) revert at fork
(SCHED_RESET_ON_FORK). Without the privilege (no CAP_SYS_NICE, no RLIMIT_RTPRIO), nothing
changes and the flight goes on at normal priority.
"""

import logging
import os

log = logging.getLogger(__name__)

PRIORITY = 10
"""SCHED_FIFO priority (1-99): above every normal process, below the kernel's own threads."""


def raise_loop() -> bool:
    """Put the calling thread at SCHED_FIFO ``PRIORITY``; whether the system allowed it."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(PRIORITY))
    except (AttributeError, OSError) as exc:
        log.info("control loop at normal priority (%s)", exc)
        return False
    log.info("control loop at real-time priority %d (SCHED_FIFO)", PRIORITY)
    return True


def normal() -> None:
    """Put the calling thread back at the normal policy (a helper of a raised loop)."""
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
