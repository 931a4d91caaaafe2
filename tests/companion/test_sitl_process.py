"""``companion sim``'s SITL child: what it warns of reaches the user once, and while it runs."""

import logging
import os
import subprocess
import sys
import time

from companion import lockstep

SITL_SAYS = (
    "import sys, time; print('sitl: warning: the build is stale', flush=True); "
    "print('an ordinary line', flush=True); time.sleep(3); "
    "print('sitl: warning: another thing', flush=True); print('sitl: warning: cut', end='')"
)


def test_the_sitls_warnings_are_passed_on_as_it_runs_and_each_once(tmp_path, caplog) -> None:
    with caplog.at_level(logging.WARNING, logger="companion.lockstep"):
        sitl = lockstep.SitlProcess([sys.executable, "-c", SITL_SAYS], tmp_path)
        deadline = time.monotonic() + 20.0
        while not caplog.records and time.monotonic() < deadline:
            assert sitl.died() is None  # the run loop asks this at every poll
            time.sleep(0.05)
        early = [r.getMessage() for r in caplog.records]
        sitl.proc.wait(timeout=30)
        sitl.stop()
    said = [r.getMessage() for r in caplog.records]
    assert early == ["sitl: warning: the build is stale"], "said while the SITL runs"
    assert said == [
        "sitl: warning: the build is stale",
        "sitl: warning: another thing",
        "sitl: warning: cut",  # a last line without its newline, once the SITL is gone
    ]


ORPHAN = (
    "import sys; from companion.child import die_with_parent; "
    "die_with_parent(int(sys.argv[1])); print('alive', flush=True)"
)


def test_a_child_whose_parent_is_already_gone_ends_instead_of_running_on() -> None:
    """The kernel's death signal is only for a parent that dies after it is asked for: a child
    started as its parent died (a campaign SIGKILLed as a worker started its next SITL) had
    run on, a SITL waiting for a companion that would never answer."""
    for parent, code, out in ((os.getpid(), 0, "alive\n"), (1, 128 + 15, "")):
        proc = subprocess.run(
            [sys.executable, "-c", ORPHAN, str(parent)],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        assert (proc.returncode, proc.stdout) == (code, out), proc.stderr
