"""``companion report FLIGHT.tlog``: the report and plots of a flight, rebuilt from its log.

A tlog holds everything the companion saw and said: the vehicle's telemetry and ARVA readings
(fed, in their order, through the same :class:`~companion.vehicle.TelemetryDecoder` as in
flight), and the companion's own messages — the MAV_CMD_USER_1 that marked each transmitter
(when it was located) and the STATUSTEXT that announced how the mission ended. Each victim is
located again with the same estimator from the readings up to its mark, so the rebuilt
estimates are the flight's own. The search configuration gives the area for the plot and the
coverage; a truth file, when there is one, the evaluation.
"""

import itertools
import logging
import math
import pathlib
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import Geodetic, geodetic_from_ned, ned_from_geodetic
from companion.config import SearchConfig
from companion.coverage import plan_pattern
from companion.errors import CompanionError
from companion.flown import LISTEN_S, flown_coverage
from companion.localise import locate
from companion.outcome import Fault, Outcome
from companion.report import (
    MissionReport,
    PlotData,
    VictimReport,
    load_truth,
    with_nav_errors,
    with_truth,
)
from companion.resume import COMPLETE
from companion.tlog import TlogError, read_tlog
from companion.vehicle import VEHICLE_COMPONENTS, ArvaReading, TelemetryDecoder

log = logging.getLogger(__name__)

END = re.compile(r"MISSION (\w+) (\d+)/(\d+)")
SEARCH = re.compile(r"SEARCH ([0-9a-f]{12})( RESUMED)?$")
"""The search's name, which the companion announces once its plan is made (a take-over's
with RESUMED): every log of one search says the same."""
RESUME_LOG = re.compile(r"flight-resume-(\d+)\.tlog")
"""The log of a search's N-th take-over, beside its ``flight.tlog``."""
OUTCOMES = {o.value for o in Outcome}
FAULT = re.compile(r"(\w+): ")


class RebuildError(CompanionError):
    """The log holds no flight of this companion (no home, no telemetry)."""


@dataclass
class _Flight:
    """What the log says happened, gathered in one pass."""

    decoder: TelemetryDecoder = field(default_factory=TelemetryDecoder)
    readings: dict[int, list[ArvaReading]] = field(default_factory=dict)
    marks: list[tuple[float, int]] = field(default_factory=list)
    gnss: dict[int, tuple[float, float]] = field(default_factory=dict)
    track: list[tuple[float, float, float, float]] = field(default_factory=list)
    listening: list[bool] = field(default_factory=list)
    last_reading_s: float | None = None
    fault: str | None = None
    armed_s: float | None = None
    disarmed_s: float | None = None
    first_setpoint: tuple[float, float] | None = None
    outcome: str | None = None
    ends: list[tuple[str, int, int]] = field(default_factory=list)
    """Each end the flight announced: outcome, victims found, victims expected."""
    first_s: float | None = None
    """The vehicle's clock at the first message that carried it (None: never)."""
    search_id: str | None = None
    """The search the log names (None: a log from before searches were named, or one that
    ended before its plan was made)."""
    origin: Geodetic | None = None
    """The frame's origin as the companion took it for its site: the first one known (the
    companion takes its site as soon as the vehicle is healthy; a later HOME_POSITION, or the
    home that arming moves, gives an origin a few millimetres off)."""


def _read(path: pathlib.Path) -> _Flight:
    f = _Flight()
    tm = f.decoder.telemetry
    seq: dict[tuple[int, int], int] = {}
    missing = lost = 0
    for item in read_tlog(path):
        msg = item.msg
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        gap = (msg.get_seq() - seq[key] - 1) % 256 if key in seq else 0
        seq[key] = msg.get_seq()
        if msg.get_srcComponent() not in VEHICLE_COMPONENTS:
            # The companion's tlog holds what it sent and what it took from the vehicle's
            # autopilot and receiver: anything else is its own (whatever --sysid/--compid).
            # All of it is logged as sent, so a gap in its sequence numbers is a record lost.
            missing += gap
            _ours(f, msg)
            continue
        lost += gap
        if not f.decoder.feed(msg):
            continue
        if f.first_s is None and tm.clock_known:
            f.first_s = tm.time_s
        for r in f.decoder.readings:
            f.last_reading_s = tm.time_s
            if r.has_signal:
                f.readings.setdefault(r.channel, []).append(r)
        f.decoder.readings.clear()
        if f.origin is None and tm.origin is not None:
            f.origin = tm.origin
        mtype = msg.get_type()
        if mtype == "HEARTBEAT" and msg.get_srcComponent() == 1:
            if tm.armed and f.armed_s is None:
                f.armed_s = tm.time_s
            elif not tm.armed and f.armed_s is not None and f.disarmed_s is None:
                f.disarmed_s = tm.time_s
        elif mtype == "LOCAL_POSITION_NED" and f.armed_s is not None and f.disarmed_s is None:
            f.track.append((tm.time_s, msg.x, msg.y, msg.z))
            last = f.last_reading_s
            f.listening.append(last is not None and tm.time_s - last <= LISTEN_S)
    if missing:
        log.warning(
            "%s: at least %d of the companion's own messages are missing by their sequence "
            "numbers: records cut out of the log?",
            path,
            missing,
        )
    if lost:
        # Not always damage: a lossy link loses the vehicle's messages before they are logged.
        log.warning(
            "%s: at least %d of the vehicle's messages are missing by their sequence numbers "
            "(a lossy link, or records cut out of the log)",
            path,
            lost,
        )
    return f


def _readable(paths: Sequence[pathlib.Path]) -> list[tuple[pathlib.Path, _Flight]]:
    """The logs of a search that can be read, each read; one that cannot (a companion killed
    before it wrote anything) is left out and said."""
    out = []
    for path in paths:
        try:
            out.append((path, _read(path)))
        except TlogError as exc:
            log.warning("%s; left out of the search's logs", exc)
    return out


CLOCK_SLACK_S = 1.0
"""A take-over's log may begin this much before the earlier one ended (both heard the vehicle
at once for a moment); more, and the vehicle's clock ran backwards: not one vehicle's flight."""
SITE_SLACK_M = 5.0
"""The earlier and the later log's origins this far apart: not one site."""


def _complete_end(f: _Flight) -> str | None:
    """The outcome the log's search ended with, if it left nothing to take over."""
    return next((o for o, _, _ in f.ends if o in COMPLETE), None)


def _not_continued(
    earlier: tuple[pathlib.Path, _Flight], later: tuple[pathlib.Path, _Flight]
) -> str | None:
    """Why the ``later`` log cannot be a take-over of the search in the ``earlier`` (None: it
    can). A take-over continues a search that did not end complete, of the same vehicle (whose
    clock runs on) at the same site."""
    (p0, f0), (p1, f1) = earlier, later
    if f0.search_id is not None and f1.search_id is not None and f0.search_id != f1.search_id:
        return (
            f"{p1.name} cannot continue {p0.name}: it is search {f1.search_id}'s log, that one "
            f"search {f0.search_id}'s"
        )
    ended = _complete_end(f0)
    if ended is not None:
        return f"{p1.name} cannot continue {p0.name}: that search had ended {ended}"
    last = f0.decoder.telemetry.time_s
    if f1.first_s is not None and f0.first_s is not None and f1.first_s < last - CLOCK_SLACK_S:
        return (
            f"{p1.name} cannot continue {p0.name}: its vehicle's clock starts at "
            f"{f1.first_s:.1f} s, before {p0.name} ended ({last:.1f} s): another vehicle, or "
            "one restarted"
        )
    if f0.origin is not None and f1.origin is not None:
        north, east, _ = ned_from_geodetic(f0.origin, f1.origin)
        apart = math.hypot(north, east)
        if apart > SITE_SLACK_M:
            return f"{p1.name} cannot continue {p0.name}: its home is {apart:.0f} m from that one"
    return None


def flown_track(
    paths: list[pathlib.Path], search_id: str = ""
) -> tuple[list[tuple[float, float, float, float]], list[bool], Geodetic | None, str | None]:
    """The reported track (t, n, e, d) while armed, and the receiver's liveness along it, of
    the flight logs ``paths`` in order (a search taken over by another companion), and the
    frame's origin the first of them took, and the search's name they give. A log that
    cannot be read, that names another
    search than ``search_id`` (the saved state's), that cannot continue the ones before it
    (another search's, another vehicle's), or whose search had ended complete, is left out
    and said: its track counts for nothing, so its area is searched again rather than
    claimed."""
    logs: list[tuple[pathlib.Path, _Flight]] = []
    for path, f in _readable(paths):
        if search_id and f.search_id is not None and f.search_id != search_id:
            why: str | None = f"{path.name} is search {f.search_id}'s log, not {search_id}'s"
        elif logs:
            why = _not_continued(logs[-1], (path, f))
        else:
            done = _complete_end(f)
            why = None if done is None else f"{path.name}'s search had ended {done}"
        if why is not None:
            log.warning("%s: the track flown in it is not counted", why)
            continue
        logs.append((path, f))
    track: list[tuple[float, float, float, float]] = []
    listening: list[bool] = []
    for _, f in logs:
        track += f.track
        listening += f.listening
    origin = next((f.origin for _, f in logs if f.origin is not None), None)
    named = next((f.search_id for _, f in logs if f.search_id is not None), None)
    return track, listening, origin, named


def _ours(f: _Flight, msg: mavlink.MAVLink_message) -> None:
    """A message the companion sent: a mark, the end announcement, the first setpoint."""
    tm = f.decoder.telemetry
    mtype = msg.get_type()
    if mtype == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_USER_1:
        channel = int(msg.param1)
        # Retries of the same mark: the first is when the victim was located.
        if all(c != channel for _, c in f.marks) and msg.param2 != 1:
            f.marks.append((tm.time_s, channel))
            f.gnss[channel] = (tm.gps_h_acc_m, tm.gps_v_acc_m)
    elif mtype == "STATUSTEXT":
        text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
        named_search = SEARCH.match(text)
        if named_search and f.search_id is None:
            f.search_id = named_search.group(1)
        m = END.match(text)
        if m and m.group(1) in OUTCOMES:
            f.outcome = m.group(1)
            f.ends.append((m.group(1), int(m.group(2)), int(m.group(3))))
        named = FAULT.match(text)
        if named and named.group(1) in {x.value for x in Fault}:
            f.fault = f.fault or named.group(1)
    elif mtype == "SET_POSITION_TARGET_LOCAL_NED" and f.first_setpoint is None:
        pos = tm.pos_ned_m
        if pos is not None:
            f.first_setpoint = (pos[0], pos[1])


def take_over_number(path: pathlib.Path) -> int | None:
    """N of a take-over's ``flight-resume-N.tlog`` (None: not a take-over's log)."""
    m = RESUME_LOG.fullmatch(path.name)
    return None if m is None else int(m.group(1))


def search_logs(folder: pathlib.Path) -> list[pathlib.Path]:
    """The logs of the search in ``folder``, in the order they were flown: ``flight.tlog``,
    then each take-over's ``flight-resume-N.tlog`` by N (2 before 10)."""
    resumes = sorted(
        (n, p)
        for p in folder.glob("flight-resume-*.tlog")
        if (n := take_over_number(p)) is not None
    )
    first = folder / "flight.tlog"
    return ([first] if first.is_file() else []) + [p for _, p in resumes]


def logs_up_to(path: pathlib.Path) -> list[pathlib.Path]:
    """``path`` and, for a take-over's log, the search's earlier logs beside it, in order: the
    search as it stood at the end of ``path``."""
    if take_over_number(path) is None:
        return [path]
    logs = search_logs(path.parent)
    logs = logs[: logs.index(path) + 1] if path in logs else [path]
    numbers = [n for p in logs if (n := take_over_number(p)) is not None]
    gone = [f"flight-resume-{n}.tlog" for n in range(1, max(numbers) + 1) if n not in numbers]
    if not (path.parent / "flight.tlog").is_file():
        gone.insert(0, "flight.tlog")
    if gone:
        # Its flights' tracks and victims are not in the rebuild: what it says is less.
        verb = "is" if len(gone) == 1 else "are"
        log.warning("%s: the search's %s %s not beside it", path, " and ".join(gone), verb)
    return logs


def _check_announced(
    path: pathlib.Path, f: _Flight, config: SearchConfig, found: int, taken_over: bool = False
) -> bool:
    """The log must be one flight of this companion, flown with ``config``: what the flight
    announced at its end ("MISSION ALL_FOUND 2/2") must be what the rebuild finds (with the
    search's earlier logs, for a take-over's: ``found`` counts theirs too). Whether the log
    holds all of it: False (said) where it ends before the end was announced, or holds fewer
    victims than were announced (a damaged log, one cut at its start, a take-over's without
    its earlier logs); what it holds is still rebuilt, as no success. A log whose search was
    ``taken_over`` by a later one need not have announced an end (its companion was killed)."""
    if len(f.ends) > 1:
        raise RebuildError(f"{path}: {len(f.ends)} flights in one log: one flight a log")
    if not f.ends and taken_over:
        return True
    if not f.ends:
        log.warning("%s ends before the flight said how it ended: cut short?", path)
        return False
    outcome, announced, expected = f.ends[0]
    if expected != config.expected_victims:
        raise RebuildError(
            f"{path}: flown for {expected} victim{'' if expected == 1 else 's'}, the search "
            "config says "
            f"{config.expected_victims}: give the config it was flown with (--search)"
        )
    if announced < found:
        raise RebuildError(
            f"{path}: the flight announced {outcome} with {announced} found, the log holds the "
            f"marks and readings of {found}: not the companion's own flight.tlog?"
        )
    if announced > found:
        log.warning(
            "%s: the flight announced %s with %d found, the log holds the marks and readings of "
            "%d: part of it is missing (a damaged log, one cut at its start, or a take-over's "
            "without the search's earlier logs beside it); rebuilt as ERROR",
            path,
            outcome,
            announced,
            found,
        )
        return False
    return True


def _joined(flights: list[_Flight]) -> tuple[_Flight, list[int]]:
    """One search flown in several logs (take-overs) as one flight, and how many victims
    each log had marked by its end (the earlier logs' included). The vehicle's clock runs on
    across a take-over, so the logs' times are one timeline."""
    if len(flights) == 1:
        return flights[0], [len(flights[0].marks)]
    first, last = flights[0], flights[-1]
    out = _Flight(
        decoder=last.decoder,
        origin=next((f.origin for f in flights if f.origin is not None), None),
        armed_s=first.armed_s,
        disarmed_s=last.disarmed_s,
        first_setpoint=first.first_setpoint,
        outcome=last.outcome,
        fault=last.fault,
        ends=last.ends,
    )
    marked = []
    for f in flights:
        for channel, readings in f.readings.items():
            out.readings.setdefault(channel, []).extend(readings)
        for t, channel in f.marks:
            if all(c != channel for _, c in out.marks):
                out.marks.append((t, channel))
                out.gnss[channel] = f.gnss[channel]
        out.track += f.track
        out.listening += f.listening
        marked.append(len(out.marks))
    return out, marked


def _victims(
    f: _Flight, config: SearchConfig, home: Geodetic, start_s: float
) -> list[VictimReport]:
    """Each marked victim localised again from the readings of its channel up to its mark."""
    victims = []
    for i, (t_mark, channel) in enumerate(f.marks, start=1):
        heard = [r for r in f.readings.get(channel, []) if r.time_s <= t_mark]
        if not heard:
            continue
        h_acc, _ = f.gnss[channel]
        estimate, baseline = locate(heard, h_acc, config.height_sigma_m)
        victims.append(
            VictimReport(
                id=i,
                channel=channel,
                estimate_ned_m=estimate.pos_ned_m,
                geodetic=geodetic_from_ned(home, *estimate.pos_ned_m),
                uncertainty_m=estimate.uncertainty_m,
                sigma_ned_m=estimate.sigma_ned_m,
                time_found_s=t_mark - start_s,
                baseline_ned_m=baseline.pos_ned_m,
            )
        )
    return victims


def _flux_marks(f: _Flight, config: SearchConfig) -> list[tuple[float, float, float, float]]:
    """The flux axis where it was followed, one mark per 4 m of each channel's readings."""
    flux = []
    for readings in f.readings.values():
        last: tuple[float, float] | None = None
        for r in readings:
            here = (r.pos_ned_m[0], r.pos_ned_m[1])
            if r.distance_m <= config.sensor.track_range_m and (
                last is None or math.dist(last, here) >= 4.0
            ):
                flux.append((here[0], here[1], r.flux_ned[0], r.flux_ned[1]))
                last = here
    return flux


def rebuild(
    paths: pathlib.Path | Sequence[pathlib.Path],
    config: SearchConfig,
    truth_path: pathlib.Path | None = None,
) -> tuple[MissionReport, PlotData, Geodetic]:
    """The flight's report, plot data and home, from its tlog (or, for a search taken over,
    from its logs in flight order)."""
    asked = [paths] if isinstance(paths, pathlib.Path) else list(paths)
    # The log asked for must be read; the earlier ones of its search where they can be.
    readable = [*_readable(asked[:-1]), (asked[-1], _read(asked[-1]))]
    for earlier, later in itertools.pairwise(readable):
        why = _not_continued(earlier, later)
        if why is not None:
            raise RebuildError(f"{asked[-1]}: {why}")
    logs = [p for p, _ in readable]
    flights = [f for _, f in readable]
    f, marked = _joined(flights)
    tm = f.decoder.telemetry
    home = f.origin or tm.origin
    path = logs[-1]
    if home is None:
        raise RebuildError(f"{path}: no HOME_POSITION in the log: not a flight of this companion")
    area, terrain = config.area.resolve(home)
    start = f.armed_s or 0.0
    victims = _victims(f, config, home, start)
    if truth_path is not None:
        victims = list(with_truth(victims, load_truth(truth_path, home)))
        # The error against the vehicle's own position too, as the flight's report has it.
        found_at = [v.time_found_s + start for v in victims]
        victims = list(with_nav_errors(victims, truth_path, found_at))
    pts = np.array([p[1:] for p in f.track]) if f.track else np.zeros((0, 3))
    length = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1))) if len(pts) > 1 else 0.0
    flown = flown_coverage(
        area,
        terrain,
        home.alt_m,
        np.asarray(f.track, dtype=float).reshape(-1, 4),
        np.asarray(f.listening, dtype=bool),
        config.detection,
    )
    located = {v.channel for v in victims}
    whole = True
    for i, (p, fi, n_marked) in enumerate(zip(logs, flights, marked, strict=True)):
        found = sum(1 for _, c in f.marks[:n_marked] if c in located)
        whole = _check_announced(p, fi, config, found, taken_over=i < len(logs) - 1) and whole
    end = f.disarmed_s if f.disarmed_s is not None else (f.track[-1][0] if f.track else start)
    # A log that ends before the flight said how it ended was cut short, and one that holds
    # fewer victims than it announced lost some: no success claimed.
    outcome = f.outcome if f.outcome is not None and whole else Outcome.ERROR.value
    report = MissionReport(
        seed=None,
        outcome=outcome,
        expected_victims=config.expected_victims,
        mission_time_s=max(0.0, end - start),
        path_length_m=length,
        coverage_fraction=flown.fraction,
        victims=tuple(victims),
        fault=f.fault,
        holes=flown.holes,
    )
    planned: list[tuple[float, float]] = []
    if f.first_setpoint is not None:
        pattern = plan_pattern(area, terrain, home.alt_m, f.first_setpoint, config)
        planned = [(float(w[0]), float(w[1])) for w in pattern.waypoints_ned_m]
    plot = PlotData(area, planned, [(p[1], p[2]) for p in f.track], _flux_marks(f, config))
    return report, plot, home
