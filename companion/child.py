"""What every process the companion starts does first: die with it, and leave Ctrl-C to it."""

import ctypes
import ctypes.util
import functools
import os
import signal
import subprocess
from collections.abc import Callable

PR_SET_PDEATHSIG = 1


def die_with_parent(parent: int, sig: int = signal.SIGTERM) -> None:
    """Have the kernel send ``sig`` to this process when its parent (pid ``parent``, taken by
    the parent before it started this one) dies, even by SIGKILL, and ignore SIGINT: the
    companion handles Ctrl-C for the whole process group (it brings the vehicle home first),
    so the terminal's SIGINT must not kill a child under it.

    A parent that died between the fork and the prctl would never send it: this process then
    ends at once (a campaign killed as a worker started a SITL had left the SITL waiting for
    its companion's first answer for good)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, sig)
    except (OSError, AttributeError):  # not Linux: the parent's own clean-up still stops it
        pass
    if os.getppid() != parent:
        os._exit(128 + sig)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def die_with_this_process() -> Callable[[], None]:
    """A ``preexec_fn`` for a child of this process: :func:`die_with_parent` with its pid."""
    return functools.partial(die_with_parent, os.getpid())


def stop(proc: subprocess.Popen[bytes] | subprocess.Popen[str], grace_s: float = 10.0) -> None:
    """Stop a child: SIGTERM, and SIGKILL if it is not gone within ``grace_s``; reaped."""
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
