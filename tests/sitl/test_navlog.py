"""The simulator's navigation-error log on a disk that fills, and the companion reading it."""

import logging
import pathlib

import pytest

from companion.report import TruthError, load_nav_errors
from sitl.navlog import HEADER, NavErrorLog

FULL = pathlib.Path("/dev/full")


@pytest.mark.skipif(not FULL.exists(), reason="no /dev/full (a device whose writes find it full)")
def test_a_full_disk_stops_the_navigation_log_not_the_simulation(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """A SITL whose --log-dir filled up had died of the OSError mid-flight: the vehicle
    vanished and the mission ended ERROR, LINK_LOST."""
    nav = NavErrorLog(FULL)
    with caplog.at_level(logging.ERROR, logger="sitl.navlog"):
        for t in range(3):
            nav.write(float(t), (0.1, -0.2, 0.3))
        nav.close()
        nav.close()
    said = [r.getMessage() for r in caplog.records]
    assert len(said) == 1 and "cannot be written" in said[0] and "goes on" in said[0]


def test_a_log_cut_mid_line_is_read_to_its_last_whole_line(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "nav_error.csv"
    nav = NavErrorLog(path)
    for t in range(3):
        nav.write(float(t), (0.1 * t, -0.2, 0.3))
    nav.close()
    text = path.read_text()
    path.write_text(text[:-7])  # the last write cut short, as a full disk leaves it
    assert load_nav_errors(path) == [
        (0.0, (0.0, -0.2, 0.3)),
        (1.0, (0.1, -0.2, 0.3)),
    ]
    # A whole line that is not the log's is still another file, not a cut one.
    path.write_text(f"{HEADER}\n0.00,0.1,0.2,0.3\nnot,a,nav,line\n")
    with pytest.raises(TruthError, match=":3: not time_s"):
        load_nav_errors(path)
