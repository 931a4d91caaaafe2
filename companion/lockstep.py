"""``companion sim``: the bundled SITL as its own process, flown over UDP, then stopped.

With ``fast`` the two programs run in lockstep (the SITL waits for the companion at every
frame): as fast as the CPU allows, and the same seed gives the same report.json byte for
byte. With a speed-up they run paced against the wall clock, the SITL also sending to a ground
station on UDP 14550, for watching in QGroundControl or MAVProxy.
"""

from __future__ import annotations

import logging
import os
import pathlib
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from avalanche import signing
from companion import child
from companion.config import SearchConfig
from companion.tlog import TlogWriter
from companion.vehicle import COMPANION_COMPID, VehicleLink

if TYPE_CHECKING:
    from companion.runner import ProgressSink, RunResult

log = logging.getLogger(__name__)

REPO = pathlib.Path(__file__).resolve().parents[1]
GCS_ENDPOINT = "udpout:127.0.0.1:14550"
WARNINGS_EVERY_S = 1.0
"""How often (wall s) the SITL's log is read for warnings while it runs."""
LOCKSTEP_WALL_PATIENCE_S = 600.0
"""How long `companion sim --fast` and its SITL wait for each other (wall s): only a peer alive
but wedged is waited out; a dead one is seen at once."""


@dataclass(frozen=True)
class SimRequest:
    config: SearchConfig
    out_dir: pathlib.Path
    seed: int = 1
    world_path: pathlib.Path | None = None
    fast: bool = True
    speedup: float = 1.0
    gcs: str | None = GCS_ENDPOINT
    sign_key_path: pathlib.Path | None = None
    """MAVLink 2 signing between the two programs (the file holds the passphrase)."""
    sysid: int | None = None
    """The companion's system id (None: the vehicle's)."""
    compid: int = COMPANION_COMPID
    link_faults: tuple[str, ...] = ()
    """The SITL's link-fault options (``--link-loss P`` ...), passed on as they are."""
    sitl_python_args: tuple[str, ...] = ()
    """Python's own options before ``-m sitl`` (a profiler: ``-m cProfile -o FILE``)."""


def sitl_command(req: SimRequest, port: int, sitl_dir: pathlib.Path) -> list[str]:
    """``python -m sitl`` with the request's options, sending to the companion on ``port``."""
    # Every path absolute: the SITL runs in the repository (SitlProcess), not where the user
    # is, and a relative --world would be another file there (the repository's own world).
    cmd = [sys.executable, *req.sitl_python_args, "-m", "sitl", "--seed", str(req.seed)]
    cmd += ["--log-dir", str(sitl_dir.resolve())]
    cmd += ["--out", f"udpout:127.0.0.1:{port}"]
    if req.world_path is not None:
        cmd += ["--world", str(req.world_path.resolve())]
    if req.sign_key_path is not None:
        cmd += ["--sign-key", str(req.sign_key_path.resolve())]
    cmd += req.link_faults
    if req.fast:
        # Both programs die together (the SITL with its parent, the companion sees the child
        # exit): a wall-clock patience would only measure how busy the machine is, and make
        # one seed two results. A bound remains against a live but wedged peer.
        cmd += ["--lockstep", "--lockstep-patience", f"{LOCKSTEP_WALL_PATIENCE_S:g}"]
        rate = req.config.control_rate_hz
        if (50.0 / rate).is_integer():
            cmd += ["--lockstep-rate", f"{rate:g}"]
    else:
        cmd += ["--speedup", str(req.speedup)]
        if req.gcs:
            cmd += ["--out", req.gcs]
    return cmd


class SitlProcess:
    """The SITL as a child process: its output to ``sitl.log``, dying with its parent, asked
    why it is gone, and stopped (terminated, killed if it does not go within 10 s; its
    warnings then passed on)."""

    def __init__(self, cmd: list[str], sitl_dir: pathlib.Path) -> None:
        self.log_path = sitl_dir / "sitl.log"
        self._log = self.log_path.open("w")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        try:
            self.proc = subprocess.Popen(
                cmd,
                cwd=REPO,
                stdout=self._log,
                stderr=subprocess.STDOUT,
                env=env,
                preexec_fn=child.die_with_this_process(),  # noqa: PLW1509 - prctl, getppid, a signal
            )
        except BaseException:
            self._log.close()
            raise
        self._read_to = 0
        self._checked = time.monotonic()

    def died(self) -> str | None:
        """Why the SITL is gone, or None while it runs (and, once a wall second, what it
        warned of since: a stale build, said at its start, reaches the user before the
        flight rather than after it)."""
        code = self.proc.poll()
        if code is None:
            if time.monotonic() - self._checked >= WARNINGS_EVERY_S:
                self._checked = time.monotonic()
                self._pass_on_warnings()
            return None
        if code < 0:
            return f"the SITL was killed ({signal.Signals(-code).name})"
        self._log.flush()
        lines = self.log_path.read_text().strip().splitlines()
        # Its own last words if they say what went wrong (not its start-up line).
        if lines and "error" in lines[-1].lower():
            return lines[-1]
        return f"the SITL exited with code {code}"

    def stop(self) -> None:
        """Stop it, and pass on what it warned of that was not passed on yet."""
        child.stop(self.proc)
        self._log.close()
        self._pass_on_warnings(everything=True)

    def _pass_on_warnings(self, everything: bool = False) -> None:
        """The log's "sitl: warning:" lines since the last look (its log is read by few);
        whole lines only while the SITL may be writing, ``everything`` once it is gone."""
        with self.log_path.open("rb") as f:
            f.seek(self._read_to)
            new = f.read()
        end = len(new) if everything else new.rfind(b"\n") + 1
        self._read_to += end
        for line in new[:end].decode(errors="replace").splitlines():
            if line.startswith("sitl: warning:"):
                log.warning("%s", line)


def simulate(
    req: SimRequest,
    progress: ProgressSink | None = None,
    stop_check: Callable[[], int] = lambda: 0,
) -> RunResult:
    """Start the SITL, fly the mission against it, stop it, write the outputs."""
    out = req.out_dir
    out.mkdir(parents=True, exist_ok=True)
    sitl_dir = out / "sitl"
    sitl_dir.mkdir(exist_ok=True)
    # The tlog's clock: the run's start time plus the vehicle's time (never read by models).
    tlog = TlogWriter(out / "flight.tlog", start_unix_us=int(time.time() * 1e6))
    key = signing.load_key(req.sign_key_path) if req.sign_key_path is not None else None
    link = VehicleLink(
        "udpin:127.0.0.1:0", tlog=tlog, signing_key=key, sysid=req.sysid, compid=req.compid
    )
    port = link.conn.port.getsockname()[1]
    sitl = SitlProcess(sitl_command(req, port, sitl_dir), sitl_dir)
    try:
        # The flight's modules (the mission, TOPPRA, the fits) take over a second to import:
        # after the SITL is started, so that both programs start up at once.
        from companion.resume import STATE_FILE  # noqa: PLC0415
        from companion.runner import LINK_TIMEOUT_S, finish, run_mission  # noqa: PLC0415

        mission = run_mission(
            req.config,
            link,
            lockstep=req.fast,
            progress=progress,
            abort_check=sitl.died,
            link_timeout_s=LOCKSTEP_WALL_PATIENCE_S if req.fast else LINK_TIMEOUT_S,
            stop_check=stop_check,
            state_path=out / STATE_FILE,
        )
    finally:
        link.close()
        tlog.close()
        sitl.stop()
    truth = sitl_dir / "truth.json"
    return finish(mission, out, seed=req.seed, truth_path=truth if truth.exists() else None)
