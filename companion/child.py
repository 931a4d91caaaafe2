"""What every process the companion starts does first: die with it, and leave Ctrl-C to it."""

import ctypes
import ctypes.util
import signal
import subprocess

PR_SET_PDEATHSIG = 1


def die_with_parent(sig: int = signal.SIGTERM) -> None:
    """Have the kernel send ``sig`` to this process when its parent dies, even by SIGKILL,
    and ignore SIGINT: the companion handles Ctrl-C for the whole process group (it brings
    the vehicle home first), so the terminal's SIGINT must not kill a child under it."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, sig)
    except (OSError, AttributeError):  # not Linux: the parent's own clean-up still stops it
        pass
    signal.signal(signal.SIGINT, signal.SIG_IGN)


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
