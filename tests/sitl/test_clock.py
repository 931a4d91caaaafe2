"""Pacing a simulation against the wall clock: on schedule, and never a catch-up burst.

The wall clock is given, not read: the pacer is a pure function of the two clocks.
"""

import pytest

from sitl.clock import Pacer


def test_on_schedule_it_waits_for_the_wall_clock() -> None:
    pacer = Pacer(speedup=10.0, wall0_s=100.0, sim0_s=0.0)
    # 1 s of simulation at 10x is due 0.1 s of wall time after the start.
    assert pacer.delay_s(100.04, 1.0) == pytest.approx(0.06)
    assert pacer.delay_s(100.10, 1.0) == 0.0
    assert pacer.slowed == 0


def test_a_little_behind_it_keeps_the_schedule() -> None:
    pacer = Pacer(speedup=10.0, wall0_s=100.0, sim0_s=0.0, max_lag_s=0.05)
    assert pacer.delay_s(100.13, 1.0) == 0.0  # 30 ms late: runs on at once to catch up
    assert pacer.delay_s(100.131, 1.04) == 0.0  # still due at 100.104
    assert pacer.slowed == 0


def test_far_behind_it_gives_the_debt_up_instead_of_bursting() -> None:
    """Stalled for 2 s of wall time: catching up would run 20 s of simulation flat out while
    its peers are the ones short of CPU. It re-anchors and goes on at 10x from the present."""
    pacer = Pacer(speedup=10.0, wall0_s=100.0, sim0_s=0.0, max_lag_s=0.05)
    assert pacer.delay_s(102.1, 1.0) == 0.0
    assert pacer.slowed == 1
    # From here the schedule runs from (102.1 s wall, 1.0 s sim): the next 0.1 s of simulation
    # waits its 10 ms of wall time, as if the stall had never been.
    assert pacer.delay_s(102.1, 1.1) == pytest.approx(0.01)
    assert pacer.delay_s(102.11, 1.1) == pytest.approx(0.0, abs=1e-12)


def test_the_simulators_pacer_owes_at_most_one_frame() -> None:
    """At 10x a 20 ms frame is 2 ms of wall time: a wake-up 1 ms late is caught up (one frame
    early), one 3 ms late is given up, so that no frames go out back to back."""
    pacer = Pacer.for_frames(10.0, 0.02, wall_s=100.0, sim_s=0.0)
    assert pacer.delay_s(100.003, 0.02) == 0.0  # due 100.002: 1 ms late, runs on at once
    assert pacer.slowed == 0
    assert pacer.delay_s(100.007, 0.04) == 0.0  # due 100.004: 3 ms late
    assert pacer.slowed == 1
    assert pacer.delay_s(100.007, 0.06) == pytest.approx(0.002)  # the next frame, on time
