"""Run one mission over a link, then write its outputs: the loop around the state machine.

The loop waits for MAVLink traffic and ticks the mission whenever the vehicle's clock passes
the next control period. In lockstep the simulator marks the end of each of its frames with a
TIMESYNC request; the mission then runs the ticks due and answers, and only then does the
simulator advance, so the run depends on nothing but its seed.
"""

import gc
import logging
import math
import pathlib
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import AvalancheError, Geodetic
from companion import realtime
from companion.config import SearchConfig
from companion.mission import Mission
from companion.mission.model import LINK_LOST_S, Site
from companion.outcome import Fault, Outcome
from companion.report import (
    MissionReport,
    PlotData,
    VictimReport,
    load_truth,
    with_nav_errors,
    with_truth,
    write_json,
    write_outputs,
)
from companion.resume import MissionState
from companion.vehicle import RTL, VehicleLink

log = logging.getLogger(__name__)

LINK_TIMEOUT_S = LINK_LOST_S
"""Wall seconds without any message before the mission counts the link as lost: in a paced
or real flight the vehicle's clock stops with its messages, so the wall clock measures the
outage (the mission's own LINK_LOST_S bound is in vehicle time); a 10 s outage is ridden out."""
CONNECT_TIMEOUT_S = 60.0
DRAIN_S = 0.2
SWITCH_INTERVAL_S = 0.0005
"""How often Python hands the GIL between threads in a paced flight (the default is 5 ms)."""
STREAM_RETRY_S = 1.0
"""Wall seconds between requests for the streams while the vehicle's clock is unknown."""
LATE_PERIODS = 1.5
"""A tick run this many control periods after its time is late."""
LATE_REPORT_S = 10.0
"""How often (vehicle seconds) late ticks are announced, if there were any."""


class Lateness:
    """The companion's own lateness: how far behind the vehicle's clock each tick runs.

    A tick that runs more than :data:`LATE_PERIODS` control periods after its time is late
    (the vehicle flew on along the last setpoint meanwhile). Every :data:`LATE_REPORT_S` of
    vehicle time with late ticks, the ground is told by STATUSTEXT (and the log), so that a
    companion that cannot keep the rate on this machine says so.
    """

    def __init__(self, link: VehicleLink, period_s: float) -> None:
        self.link = link
        self.period_s = period_s
        self.ticks = 0
        self.late = 0
        self.worst_s = 0.0
        self.total_late = 0
        self._since_s: float | None = None

    def tick(self, tick_s: float, now_s: float) -> None:
        self._since_s = tick_s if self._since_s is None else self._since_s
        behind = now_s - tick_s
        self.ticks += 1
        if behind > LATE_PERIODS * self.period_s:
            self.late += 1
            self.total_late += 1
            self.worst_s = max(self.worst_s, behind)
        if tick_s - self._since_s >= LATE_REPORT_S:
            if self.late:
                text = f"companion late: {self.late}/{self.ticks} ticks, worst {self.worst_s:.2f} s"
                log.warning("%s", text)
                self.link.statustext(text, mavlink.MAV_SEVERITY_WARNING)
            self.ticks = self.late = 0
            self.worst_s = 0.0
            self._since_s = tick_s


@dataclass(frozen=True)
class Resumed:
    """A search to continue: its saved state and the track flown before."""

    state: MissionState
    track: list[tuple[float, float, float, float]]
    listening: list[bool]
    origin: Geodetic | None = None
    """The frame's origin the earlier flight took: the report's site if this one never hears
    the vehicle."""


class StateWriter:
    """Saves the mission's state after every change, atomically; a failure never stops the
    flight (it is logged once).

    Threaded (paced and real flights), the file is written beside the control loop, the
    newest state first: creating, writing and renaming a file took 7-10 ms of a control tick
    on this machine's file system, more than two control periods at 10x. :meth:`close` writes
    what is still pending and waits for it. Unthreaded (lockstep), it is written at once.
    """

    def __init__(self, path: pathlib.Path, threaded: bool) -> None:
        self.path = path
        self._failed = False
        self._pending: object | None = None
        self._closing = False
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._run, name="companion-state", daemon=True)
            self._thread.start()

    def __call__(self, state: MissionState) -> None:
        data = state.to_json()  # a snapshot, taken in the loop
        if self._thread is None:
            self._write(data)
            return
        with self._cond:
            self._pending = data
            self._cond.notify()

    def _write(self, data: object) -> None:
        try:
            write_json(self.path, data)
        except OSError as exc:
            if not self._failed:
                log.error(
                    "cannot save the mission state to %s: %s; the flight goes on", self.path, exc
                )
            self._failed = True

    def _run(self) -> None:
        realtime.normal()  # file writes wait their turn; the control loop does not
        while True:
            with self._cond:
                while self._pending is None and not self._closing:
                    self._cond.wait()
                data, self._pending = self._pending, None
                if data is None:
                    return  # closing, nothing left
            self._write(data)

    def close(self) -> None:
        """Write what is pending; afterwards every change is written at once."""
        if self._thread is None:
            return
        with self._cond:
            self._closing = True
            self._cond.notify()
        self._thread.join()
        self._thread = None


@dataclass(frozen=True)
class RunResult:
    report: MissionReport
    exit_code: int
    mission: Mission
    write_error: str | None = None
    """An output that could not be written (the report is still in ``report``)."""


class ProgressSink(Protocol):
    """Something that shows the mission's progress (the CLI's bar); the runner only calls it."""

    shows_coverage: bool
    """It displays the coverage flown so far: the mission measures it for it (now and then, in
    the background), and for no one else."""

    def update(self, mission: Mission, now_s: float) -> None: ...

    def close(self) -> None: ...


class _Silent:
    shows_coverage = False

    def update(self, mission: Mission, now_s: float) -> None:
        return

    def close(self) -> None:
        return


class _Ticker:
    """Runs the mission's control ticks as the vehicle's clock passes them.

    A fault in the mission logic must not crash the companion in the air: it is logged, the
    vehicle is handed to its own RTL, and the report is still written.
    """

    def __init__(
        self, mission: Mission, link: VehicleLink, period_s: float, bar: ProgressSink
    ) -> None:
        self.mission = mission
        self.period_s = period_s
        self.bar = bar
        self.lateness = Lateness(link, period_s)
        self.next_tick: float | None = None

    def until(self, t: float) -> None:
        """Run every tick due by vehicle time ``t``."""
        period = self.period_s
        if self.next_tick is None:
            self.next_tick = math.ceil(t / period - 1e-9) * period
        if t - self.next_tick > 10 * period:
            # Far behind (a stalled process): resume at the present rather than replaying.
            # The ticks skipped count as one late tick, as late as the first of them.
            self.lateness.tick(self.next_tick, t)
            self.next_tick = math.floor(t / period) * period
        while self.next_tick <= t + 1e-9 and not self.mission.done:
            self.lateness.tick(self.next_tick, t)
            self._tick(self.next_tick)
            self.next_tick = round((self.next_tick + period) / period) * period
        self.bar.update(self.mission, t)

    def _tick(self, tick_s: float) -> None:
        try:
            self.mission.tick(tick_s)
        except Exception as exc:
            # A config that only the vehicle's home shows wrong (lat/lon corners too far) is
            # one line; anything else is a bug, logged with its traceback.
            if isinstance(exc, AvalancheError):
                log.error("mission fault: %s", exc)
            else:
                log.exception("mission fault")
            self.mission.fail(
                Outcome.ERROR, tick_s, f"mission fault: {exc!r}", Fault.MISSION_FAULT, RTL
            )


class _Loop:
    """The wait for traffic and the checks around each wake-up: the vehicle gone, the user's
    stop, no vehicle heard, the link lost; greeting the vehicle and asking for its streams."""

    def __init__(
        self,
        mission: Mission,
        link: VehicleLink,
        ticker: _Ticker,
        *,
        lockstep: bool,
        abort_check: Callable[[], str | None],
        stop_check: Callable[[], int],
        link_timeout_s: float,
        connect_timeout_s: float,
    ) -> None:
        self.mission = mission
        self.link = link
        self.ticker = ticker
        self.lockstep = lockstep
        self.abort_check = abort_check
        self.stop_check = stop_check
        self.link_timeout_s = link_timeout_s
        self.connect_timeout_s = connect_timeout_s
        self.started = self.last_rx = time.monotonic()
        self.asked_streams = -math.inf
        self.said_hello = -math.inf
        if lockstep:
            link.on_timesync = self.on_frame

    def on_frame(self, ts_ns: int) -> None:
        """Lockstep: the simulator's frame ended at ``ts_ns``; tick, then let it go on."""
        link = self.link
        t = ts_ns / 1e9
        link.telemetry.time_s = max(link.telemetry.time_s, t)
        link.telemetry.clock_known = True
        if link.telemetry.heartbeat_seen or t > 0:
            self.ticker.until(t)
        link.timesync_reply(ts_ns)
        link.flush()

    def run(self) -> None:
        failed = False
        while not self.mission.done:
            try:
                heard = self.link.poll(0.1)
            except Exception as exc:  # reading the vehicle failed: it still goes home
                if self._read_fault(exc, again=failed):
                    break
                failed, heard = True, 0
            else:
                failed = False
            now = time.monotonic()
            if heard:
                self.last_rx = now
            if self._ended(now):
                break
            if not self.lockstep:
                self._paced(now)

    def _read_fault(self, exc: Exception, again: bool) -> bool:
        """A fault reading the vehicle's messages (a bug: the decoder drops what it cannot
        take): the vehicle is sent home (RTL) and watched; a second fault in a row ends the
        mission (True), the vehicle on its way home."""
        log.exception("reading the vehicle's messages failed")
        mission, t = self.mission, self.link.telemetry.time_s
        why = f"link fault: {exc!r}"
        mission.fail(Outcome.ERROR, t, why, Fault.MISSION_FAULT, RTL)
        if not again:
            return False
        mission.end_now(Outcome.ERROR, t, why, Fault.MISSION_FAULT)
        return True

    def _ended(self, now: float) -> bool:
        """End the mission (True) on the vehicle gone, a second stop, or no link."""
        mission, link = self.mission, self.link
        t = link.telemetry.time_s
        reason = self.abort_check()
        if reason is not None:
            mission.end_now(Outcome.ERROR, t, reason, Fault.LINK_LOST)
            return True
        stops = self.stop_check()
        if stops >= 2:
            mission.interrupt(t)
            mission.end_now(Outcome.INTERRUPTED, t, "stopped again: not waiting", Fault.USER_STOP)
            return True
        if stops == 1:
            mission.interrupt(t)
            link.flush()
            if not link.telemetry.heartbeat_seen:
                # No vehicle heard: none to bring home, nothing to wait for.
                mission.end_now(
                    Outcome.INTERRUPTED, t, "stopped before the vehicle was heard", Fault.USER_STOP
                )
                return True
        if not link.telemetry.heartbeat_seen and now - self.started > self.connect_timeout_s:
            mission.end_now(Outcome.ERROR, 0.0, self._not_heard(), Fault.LINK_LOST)
            return True
        silent = now - self.last_rx
        if link.telemetry.heartbeat_seen and silent > self.link_timeout_s:
            why = f"no message for {silent:.0f} s"
            # RTL asked for all the same: the uplink may still work where the downlink
            # does not.
            mission.fail(Outcome.ABORTED_LINK, t, why, Fault.LINK_LOST, RTL)
            mission.end_now(Outcome.ABORTED_LINK, t, why, Fault.LINK_LOST)
            return True
        return False

    def _not_heard(self) -> str:
        link = self.link
        why = f"no heartbeat from the vehicle on {link.endpoint}{link.signing_hint()}"
        others = sorted(link.decoder.other_systems)
        if others:
            heard = ", ".join(map(str, others))
            why += f" (system {link.target_system} expected; heard system {heard})"
        return why

    def _paced(self, now: float) -> None:
        """A paced or real flight: greet, tick on the vehicle's clock, or ask for it."""
        link = self.link
        if not link.telemetry.heartbeat_seen and now - self.said_hello >= 1.0:
            # Not heard yet: say who we are, as a ground station does, once a second. A
            # vehicle on a udpin endpoint (``--connect udpout:``) speaks only once spoken to.
            self.said_hello = now
            link.heartbeat()
            link.flush()
        if link.telemetry.clock_known:
            self.ticker.until(link.telemetry.time_s)
        elif link.telemetry.heartbeat_seen and now - self.asked_streams >= STREAM_RETRY_S:
            # Heard, but nothing has carried the vehicle's clock yet (ArduCopter streams
            # nothing timed until asked): no tick can be timed, so none runs; the requests
            # for the streams are repeated on the wall clock until they are answered.
            self.asked_streams = now
            self.mission.ask_for_streams()
            link.flush()


def run_mission(
    config: SearchConfig,
    link: VehicleLink,
    *,
    lockstep: bool = False,
    progress: ProgressSink | None = None,
    abort_check: Callable[[], str | None] = lambda: None,
    stop_check: Callable[[], int] = lambda: 0,
    link_timeout_s: float = LINK_TIMEOUT_S,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
    state_path: pathlib.Path | None = None,
    resume: Resumed | None = None,
) -> Mission:
    """Fly the mission to its end (landed, aborted or link lost); returns the mission.

    ``abort_check``: why the vehicle is gone (a simulator that exited), or None.
    ``stop_check``: how many times the user asked to stop (SIGINT, SIGTERM): at the first,
    the mission is interrupted (the vehicle returns and the mission waits for it to disarm);
    at the second, the waiting ends too. ``state_path``: where the mission's state is saved
    after every change (atomically; a failure to write it never stops the flight).
    ``resume``: a search to continue (its state and its track so far).
    """
    if not lockstep:
        # The worker process's result thread (and the thread that stands in for a lost worker)
        # share the GIL with the loop: at Python's default 5 ms switch interval a busy one keeps
        # the loop waiting for whole control periods.
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        realtime.raise_loop()
    # Everything imported and configured so far lives as long as the program: kept out of
    # the collector's full passes, which otherwise scan it all and stop the loop for tens of
    # milliseconds (129 ms measured in a paced flight: three control periods at 10x).
    gc.freeze()
    saver = StateWriter(state_path, threaded=not lockstep) if state_path is not None else None
    mission = Mission(
        config,
        link,
        deterministic=lockstep,
        resume=resume.state if resume is not None else None,
        on_change=saver,
    )
    bar = progress or _Silent()
    mission.measure_progress = bar.shows_coverage
    if resume is not None:
        mission.record.track = list(resume.track)
        mission.record.listening = list(resume.listening)
        mission.record.origin_before = resume.origin
    loop = _Loop(
        mission,
        link,
        _Ticker(mission, link, config.setpoint_period_s, bar),
        lockstep=lockstep,
        abort_check=abort_check,
        stop_check=stop_check,
        link_timeout_s=link_timeout_s,
        connect_timeout_s=connect_timeout_s,
    )
    try:
        loop.run()
        if bar.shows_coverage:
            _last_draw(mission, bar)
    finally:
        realtime.normal()  # the report and the plots are no control loop
        bar.close()
        mission.background.close()
        if saver is not None:
            saver.close()
        # Frozen objects are never collected, not even at exit, where extension types (Ruckig's)
        # then report themselves leaked: the flight is over, let the collector have them back.
        gc.unfreeze()
    # Let the last answers (a lockstep reply, the landing) reach the log.
    try:
        link.poll(DRAIN_S)
    except Exception:  # the fault the loop ended on (logged there), met once more
        log.debug("the last answers could not be read", exc_info=True)
    return mission


def _last_draw(mission: Mission, bar: ProgressSink) -> None:
    """The display's last line shows the coverage the report gives, not its last measurement
    (up to :data:`PROGRESS_PERIOD_S` of flight older: 36 % covered on the bar, 37 % in the
    report)."""
    mission.final_coverage = mission.flown_fraction(_report_site(mission))
    bar.update(mission, mission.now_s)


def build_report(
    mission: Mission, *, seed: int | None, truth_path: pathlib.Path | None
) -> tuple[MissionReport, PlotData | None]:
    """The evaluation step, after landing: report the victims, compare with truth if any."""
    track = mission.record.track
    pts = np.array([p[1:] for p in track]) if track else np.zeros((0, 3))
    length = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1))) if len(pts) > 1 else 0.0
    site = _report_site(mission)
    flown = mission.flown_coverage(site)
    coverage = flown.fraction if flown is not None else 0.0
    holes = flown.holes if flown is not None else ()
    start = mission.mission_start_s or 0.0
    # A resumed search that never heard the vehicle ends at its time 0: the search so far
    # ended where its track does.
    ended = None if mission.clock_is_another else mission.mission_end_s
    end = ended if ended is not None and ended >= start else (track[-1][0] if track else start)
    # Not before its last victim was found (a resumed search whose earlier logs are gone).
    end = max([end, *(v.time_found_s for v in mission.victims)])
    victims = tuple(
        VictimReport(
            id=v.id,
            channel=v.channel,
            estimate_ned_m=v.estimate.pos_ned_m,
            geodetic=v.geodetic,
            uncertainty_m=v.estimate.uncertainty_m,
            sigma_ned_m=v.estimate.sigma_ned_m,
            time_found_s=v.time_found_s - start,
            baseline_ned_m=v.baseline.pos_ned_m,
        )
        for v in mission.victims
    )
    if truth_path is not None:
        try:
            origin = site.origin if site else None
            victims = with_truth(victims, load_truth(truth_path, origin))
            found_at = [v.time_found_s for v in mission.victims]
            victims = with_nav_errors(victims, truth_path, found_at)
        except Exception as exc:
            log.warning("evaluation skipped: %s", exc)
    outcome = mission.outcome or Outcome.ERROR
    report = MissionReport(
        seed=seed,
        outcome=outcome.value,
        expected_victims=mission.config.expected_victims,
        mission_time_s=max(0.0, end - start),
        path_length_m=length,
        coverage_fraction=coverage,
        victims=victims,
        fault=mission.fault.value if mission.fault is not None else None,
        holes=holes,
    )
    plot_data = None
    if site is not None:
        planned = []
        if mission.plan is not None:
            planned = [(float(w[0]), float(w[1])) for w in mission.plan.pattern.waypoints_ned_m]
        plot_data = PlotData(
            area=site.area,
            planned_ne_m=planned,
            track_ne_m=[(p[1], p[2]) for p in track],
            flux=[(f[0], f[1], f[2], f[3]) for f in mission.record.flux],
        )
    return report, plot_data


def _report_site(mission: Mission) -> Site | None:
    """Where the report places the search: the mission's site, or for a resumed search that
    never heard the vehicle, the one its earlier flight had (so that what it flew is still
    covered, drawn and exported)."""
    if mission.site is not None:
        return mission.site
    origin = mission.record.origin_before
    if origin is None:
        return None
    area, terrain = mission.config.area.resolve(origin)
    return Site(origin, area, terrain)


def finish(
    mission: Mission,
    out_dir: pathlib.Path,
    *,
    seed: int | None,
    truth_path: pathlib.Path | None,
) -> RunResult:
    """The evaluation and the outputs, after landing; the exit code a CLI should return."""
    report, plot_data = build_report(mission, seed=seed, truth_path=truth_path)
    code = Outcome(report.outcome).exit_code
    try:
        site = _report_site(mission)
        write_outputs(out_dir, report, site.origin if site else None, plot_data)
    except OSError as exc:
        # The flight is over and the report is in memory: say which file, never a traceback.
        where = exc.filename or out_dir
        why = f"cannot write {where}: {exc.strerror or exc}"
        return RunResult(report, code or Outcome.ERROR.exit_code, mission, why)
    return RunResult(report, code, mission)
