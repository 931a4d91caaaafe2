"""The navigation error as the simulator knows it: what the vehicle's own position is off by.

A real flight cannot know this; a simulated one can, so that a victim's estimate can be judged
both against the truth and against the frame the vehicle itself flew in (its estimated
position). One CSV line a simulated second, flushed as written, beside ``truth.json``:

    time_s,north_m,east_m,down_m

``time_s`` is the vehicle's clock (the one its messages are stamped with); the rest is the
estimated position minus the true one, NED metres.

A log that cannot be written (a full disk, a removed folder) is said once and given up; the
simulation goes on, as a real vehicle's flies on when its SD card fills.
"""

import contextlib
import logging
import pathlib
from typing import TextIO

log = logging.getLogger(__name__)

HEADER = "time_s,north_m,east_m,down_m"
FILE_NAME = "nav_error.csv"


class NavErrorLog:
    """Appends one line per call to :meth:`write`; :meth:`close` is idempotent."""

    def __init__(self, path: pathlib.Path) -> None:
        self.path = path
        self._file: TextIO | None = None
        try:
            self._file = path.open("w", encoding="utf-8")
            self._file.write(HEADER + "\n")
        except OSError as exc:
            self._give_up(exc)

    def _give_up(self, exc: OSError) -> None:
        log.error("%s cannot be written: %s; the simulation goes on without it", self.path, exc)
        self.close()

    def write(self, time_s: float, error_ned_m: tuple[float, float, float]) -> None:
        if self._file is None:
            return
        n, e, d = error_ned_m
        try:
            self._file.write(f"{time_s:.2f},{n:.4f},{e:.4f},{d:.4f}\n")
            self._file.flush()
        except OSError as exc:
            self._give_up(exc)

    def close(self) -> None:
        f, self._file = self._file, None
        if f is not None:
            # What was left unflushed is lost: said by write, where it failed.
            with contextlib.suppress(OSError):
                f.close()
