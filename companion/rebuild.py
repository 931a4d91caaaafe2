"""``companion report FLIGHT.tlog``: the report and plots of a flight, rebuilt from its log.

A tlog holds everything the companion saw and said: the vehicle's telemetry and ARVA readings
(fed, in their order, through the same :class:`~companion.vehicle.TelemetryDecoder` as in
flight), and the companion's own messages — the MAV_CMD_USER_1 that marked each transmitter
(when it was located) and the STATUSTEXT that announced how the mission ended. Each victim is
located again with the same estimator from the readings up to its mark, so the rebuilt
estimates are the flight's own. The search configuration gives the area for the plot and the
coverage; a truth file, when there is one, the evaluation.
"""

import logging
import math
import pathlib
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import Geodetic, geodetic_from_ned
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
    with_truth,
)
from companion.tlog import TlogError, read_tlog
from companion.vehicle import VEHICLE_COMPONENTS, ArvaReading, TelemetryDecoder

log = logging.getLogger(__name__)

END = re.compile(r"MISSION (\w+) (\d+)/(\d+)")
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
    origin: Geodetic | None = None
    """The frame's origin as the companion took it for its site: the first one known (the
    companion takes its site as soon as the vehicle is healthy; a later HOME_POSITION, or the
    home that arming moves, gives an origin a few millimetres off)."""


def _read(path: pathlib.Path) -> _Flight:
    f = _Flight()
    tm = f.decoder.telemetry
    for item in read_tlog(path):
        msg = item.msg
        if msg.get_srcComponent() not in VEHICLE_COMPONENTS:
            # The companion's tlog holds what it sent and what it took from the vehicle's
            # autopilot and receiver: anything else is its own (whatever --sysid/--compid).
            _ours(f, msg)
            continue
        if not f.decoder.feed(msg):
            continue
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
    return f


def flown_track(
    paths: list[pathlib.Path],
) -> tuple[list[tuple[float, float, float, float]], list[bool], Geodetic | None]:
    """The reported track (t, n, e, d) while armed, and the receiver's liveness along it, of
    the flight logs ``paths`` in order (a search taken over by another companion), and the
    frame's origin the first of them took."""
    track: list[tuple[float, float, float, float]] = []
    listening: list[bool] = []
    origin: Geodetic | None = None
    for path in paths:
        try:
            f = _read(path)
        except TlogError as exc:
            # A companion killed before it wrote anything: no track from it, so the coverage
            # counts none of what it flew (its holes are searched again, not claimed).
            log.warning("%s; the track flown in it is not counted", exc)
            continue
        track += f.track
        listening += f.listening
        origin = origin or f.origin
    return track, listening, origin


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


def search_logs(folder: pathlib.Path) -> list[pathlib.Path]:
    """The logs of the search in ``folder``, in the order they were flown: ``flight.tlog``,
    then each take-over's ``flight-resume-N.tlog`` by N (2 before 10)."""
    resumes = sorted(
        (int(m.group(1)), p)
        for p in folder.glob("flight-resume-*.tlog")
        if (m := RESUME_LOG.fullmatch(p.name)) is not None
    )
    first = folder / "flight.tlog"
    return ([first] if first.is_file() else []) + [p for _, p in resumes]


def logs_up_to(path: pathlib.Path) -> list[pathlib.Path]:
    """``path`` and, for a take-over's log, the search's earlier logs beside it, in order: the
    search as it stood at the end of ``path``."""
    if RESUME_LOG.fullmatch(path.name) is None:
        return [path]
    logs = search_logs(path.parent)
    return logs[: logs.index(path) + 1] if path in logs else [path]


def _check_announced(path: pathlib.Path, f: _Flight, config: SearchConfig, found: int) -> None:
    """The log must be one flight of this companion, flown with ``config``: what the flight
    announced at its end ("MISSION ALL_FOUND 2/2") must be what the rebuild finds (with the
    search's earlier logs, for a take-over's: ``found`` counts theirs too)."""
    if len(f.ends) > 1:
        raise RebuildError(f"{path}: {len(f.ends)} flights in one log: one flight a log")
    if not f.ends:
        log.warning("%s ends before the flight said how it ended: cut short?", path)
        return
    outcome, announced, expected = f.ends[0]
    if expected != config.expected_victims:
        raise RebuildError(
            f"{path}: flown for {expected} victims, the search config says "
            f"{config.expected_victims}: give the config it was flown with (--search)"
        )
    if announced != found:
        missing = (
            "a take-over of a search whose earlier logs are not beside it, or a log whose start "
            "is missing?"
            if announced > found
            else "not the companion's own flight.tlog?"
        )
        raise RebuildError(
            f"{path}: the flight announced {outcome} with {announced} found, the log holds the "
            f"marks and readings of {found}: {missing}"
        )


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
    logs = [paths] if isinstance(paths, pathlib.Path) else list(paths)
    flights = [_read(p) for p in logs]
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
    for p, fi, n_marked in zip(logs, flights, marked, strict=True):
        found = sum(1 for _, c in f.marks[:n_marked] if c in located)
        _check_announced(p, fi, config, found)
    end = f.disarmed_s if f.disarmed_s is not None else (f.track[-1][0] if f.track else start)
    # A log that ends before the flight said how it ended was cut short: no success claimed.
    outcome = f.outcome or Outcome.ERROR.value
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
