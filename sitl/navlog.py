"""The navigation error as the simulator knows it: what the vehicle's own position is off by.

A real flight cannot know this; a simulated one can, so that a victim's estimate can be judged
both against the truth and against the frame the vehicle itself flew in (its estimated
position). One CSV line a simulated second, flushed as written, beside ``truth.json``:

    time_s,north_m,east_m,down_m

``time_s`` is the vehicle's clock (the one its messages are stamped with); the rest is the
estimated position minus the true one, NED metres.
"""

import pathlib
from typing import TextIO

HEADER = "time_s,north_m,east_m,down_m"
FILE_NAME = "nav_error.csv"


class NavErrorLog:
    """Appends one line per call to :meth:`write`; :meth:`close` is idempotent."""

    def __init__(self, path: pathlib.Path) -> None:
        self.path = path
        self._file: TextIO | None = path.open("w", encoding="utf-8")
        self._file.write(HEADER + "\n")

    def write(self, time_s: float, error_ned_m: tuple[float, float, float]) -> None:
        if self._file is None:
            return
        n, e, d = error_ned_m
        self._file.write(f"{time_s:.2f},{n:.4f},{e:.4f},{d:.4f}\n")
        self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
