"""Running ArduPilot's own ArduCopter SITL beside the product, safely.

The real ArduCopter SITL (``../shared/ardupilot/arducopter``, or where ``ARDUCOPTER_SITL``
points) opens listening sockets on every interface. It therefore only ever runs inside a
private network namespace that has nothing but loopback (``unshare -n``), together with every
process that talks to it. A test calls :func:`skip_reason` and skips with that reason where the
binary or the namespace is not available (a fresh machine, a CI runner without root), so that
``make test`` passes there.

Two halves:

- in the test process: :func:`skip_reason` and :func:`run_in_netns`, which runs a Python module
  (a driver) inside a fresh namespace with loopback up and returns what it printed;
- inside the namespace, in the driver: :class:`ArduCopter`, a context manager that starts the
  binary in a scratch folder with the given serial ports and stops it by its process id.
"""

import contextlib
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from types import TracebackType

REPO = pathlib.Path(__file__).resolve().parents[2]
DEFAULT_BINARY = REPO.parent / "shared" / "ardupilot" / "arducopter"
HOME = (47.4210, 10.9850, 2600.0, 0.0)
"""The default avalanche's home (configs/world.yaml): lat, lon, alt AMSL, heading."""
STOP_GRACE_S = 45.0
"""Wall seconds a driver interrupted by the user may take to stop what it started."""


def binary() -> pathlib.Path:
    """Where the ArduCopter SITL binary is expected."""
    return pathlib.Path(os.environ.get("ARDUCOPTER_SITL", str(DEFAULT_BINARY)))


def defaults_file() -> pathlib.Path:
    """ArduPilot's own ``copter.parm`` beside the binary."""
    return binary().with_name("copter.parm")


def skip_reason() -> str | None:
    """Why ArduCopter cannot be run here, or None when it can."""
    exe = binary()
    if not exe.is_file() or not os.access(exe, os.X_OK):
        return f"ArduCopter SITL not found at {exe} (set ARDUCOPTER_SITL)"
    if not defaults_file().is_file():
        return f"ArduCopter defaults {defaults_file()} not found"
    if shutil.which("unshare") is None or _ip() is None:
        return "unshare or ip not available: cannot make a loopback-only network namespace"
    probe = subprocess.run(
        ["unshare", "-n", _ip() or "ip", "link", "set", "lo", "up"],
        capture_output=True,
        text=True,
        check=False,
    )
    if probe.returncode != 0:
        why = probe.stderr.strip() or "unshare -n failed"
        return f"cannot make a private network namespace: {why}"
    return None


def _ip() -> str | None:
    return shutil.which("ip") or next(
        (p for p in ("/usr/sbin/ip", "/sbin/ip") if os.access(p, os.X_OK)), None
    )


def run_in_netns(
    module: str, args: Sequence[str] = (), timeout_s: float = 600.0
) -> subprocess.CompletedProcess[str]:
    """Run ``python -m module args`` inside a new loopback-only network namespace.

    Everything the driver starts lives and dies in that namespace; on a timeout the whole
    process group is killed, so no ArduCopter survives a hung test.
    """
    return finish(popen_in_netns(module, args), timeout_s)


def popen_in_netns(module: str, args: Sequence[str] = ()) -> subprocess.Popen[str]:
    """Start ``python -m module args`` inside a new loopback-only network namespace, in a
    session of its own (collect it with :func:`finish`)."""
    script = f'{_ip()} link set lo up && exec "$0" -m "$@"'
    return popen(["unshare", "-n", "sh", "-c", script, sys.executable, module, *args])


def popen(argv: Sequence[str]) -> subprocess.Popen[str]:
    """Start ``argv`` in the repository, in a session of its own, its output piped."""
    return subprocess.Popen(
        list(argv),
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def finish(proc: subprocess.Popen[str], timeout_s: float) -> subprocess.CompletedProcess[str]:
    """Wait for a process of :func:`popen`; what it printed. After ``timeout_s`` of wall time,
    or if the wait itself is interrupted (Ctrl-C, a failing caller), its whole process group
    is killed (by the group's id: the session it was started in)."""
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        kill(proc)
        out, err = proc.communicate()
        cmd = " ".join(str(a) for a in proc.args)  # type: ignore[union-attr]
        err += f"\nkilled after {timeout_s:.0f} s of wall time: {cmd}"
    except BaseException:
        # Ctrl-C (or a failing caller): the process is in a session of its own, so nothing
        # else tells it. It is asked to stop what it started, then its whole group is killed.
        stop(proc)
        raise
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def stop(proc: subprocess.Popen[str], grace_s: float = STOP_GRACE_S) -> None:
    """SIGTERM a process started by :func:`popen` and give it ``grace_s`` of wall time to stop
    what it started (a driver stops its vehicle, receiver and companion), then SIGKILL its
    whole process group, whatever is left of it."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.communicate(timeout=grace_s)
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    kill(proc)


def kill(proc: subprocess.Popen[str]) -> None:
    """SIGKILL the process group of a process started by :func:`popen`, if it still runs."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


class ArduCopter:
    """ArduCopter's SITL, started in a scratch folder; only inside a private namespace.

    ``serial`` are the ``--serialN`` devices in order, e.g.
    ``["udpclient:127.0.0.1:14540", "udpclient:127.0.0.1:14541"]``: serial0 for the companion
    or a test's ground station, serial1 for the attached receiver. ArduPilot routes MAVLink
    between its ports.
    """

    def __init__(
        self,
        serial: Sequence[str],
        speedup: float = 5.0,
        home: tuple[float, float, float, float] = HOME,
        extra: Sequence[str] = (),
        keep_logs: pathlib.Path | None = None,
    ) -> None:
        """``keep_logs``: where its dataflash logs (``logs/*.BIN``) are copied when it stops."""
        if _has_non_loopback():
            raise RuntimeError("ArduCopter SITL must run in a loopback-only network namespace")
        self._dir = tempfile.TemporaryDirectory(prefix="arducopter-")
        argv = [
            str(binary()),
            "--model",
            "+",
            "--speedup",
            f"{speedup:g}",
            "--defaults",
            str(defaults_file()),
            "-I0",
            "--wipe",
            "--home",
            ",".join(f"{v:g}" for v in home),
        ]
        for i, device in enumerate(serial):
            argv += [f"--serial{i}", device]
        argv += list(extra)
        self.keep_logs = keep_logs
        self.log_path = pathlib.Path(self._dir.name) / "arducopter.log"
        self._log = self.log_path.open("w")
        self.proc = subprocess.Popen(
            argv, cwd=self._dir.name, stdout=self._log, stderr=subprocess.STDOUT
        )

    def stop(self) -> None:
        """Stop the binary by its process id (SIGTERM, then SIGKILL) and remove its folder."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        logs = pathlib.Path(self._dir.name) / "logs"
        if self.keep_logs is not None and logs.is_dir():
            shutil.copytree(logs, self.keep_logs, dirs_exist_ok=True)
        self._dir.cleanup()

    def __enter__(self) -> "ArduCopter":
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


def loopback_only() -> bool:
    """True inside a network namespace that has nothing but loopback."""
    return not _has_non_loopback()


def _has_non_loopback() -> bool:
    """True when this process's network namespace has an interface other than loopback."""
    return any(name != "lo" for _, name in socket.if_nameindex())
