"""Response metrics of the scripted commands, computed the same way from either vehicle's log.

A log is the driver's list of records (:mod:`tests.conformance.drive`): every message the
autopilot sent, and the scripts' marks (:mod:`tests.conformance.scripted`). Only simulated
time is used: a message's own ``time_boot_ms`` where it has one (LOCAL_POSITION_NED), else
the client's clock when it arrived (``_t``, the largest ``time_boot_ms`` seen so far).

The step-response quantities (:func:`step_response`), for a signal going from ``y0`` to
``y1`` after a command at ``t0``:

- **delay**: from the command to 10 % of the step;
- **rise time**: from 10 % to 90 % of the step (the first crossings; linear interpolation
  between samples);
- **settling time**: from the command until the signal enters, for the rest of the window,
  the band ``|y − y1| ≤ band`` (5 % of the step unless a script says otherwise); None if it
  is outside the band at the window's end;
- **overshoot**: how far the signal goes beyond ``y1``, in the signal's unit (and in % of
  the step).

Each script's figures are :class:`Metric` rows; ``acceptance`` marks the rise times, settling
times, overshoots and tracking errors that issue 8's acceptance compares (within 15 %, or
0.3 s / 0.3 m / 0.3 m/s, whichever is larger: :func:`within`); the rest (delays, peaks, final
states) are compared and shown the same way, for information.
"""

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tests.conformance import scripted

TOLERANCE_FRACTION = 0.15
TOLERANCE_FLOOR = {"s": 0.3, "m": 0.3, "m/s": 0.3}
"""The absolute floor of the tolerance, by unit (speeds: 0.3 m/s, by analogy)."""
SETTLE_FRACTION = 0.05
WPNAV_SPEED_M_S = 10.0
"""Both vehicles' default WPNAV_SPEED (1000 cm/s)."""


@dataclass(frozen=True)
class StepResponse:
    delay_s: float | None
    rise_s: float | None
    settling_s: float | None
    overshoot: float
    overshoot_pct: float
    peak: float
    final: float


def _crossing(t: np.ndarray, s: np.ndarray, level: float, start: int = 0) -> float | None:
    """The first time at or after index ``start`` where ``s`` reaches ``level`` (rising)."""
    idx = np.nonzero(s[start:] >= level)[0]
    if idx.size == 0:
        return None
    i = int(idx[0]) + start
    if i == 0 or s[i - 1] >= level:
        return float(t[i])
    f = (level - s[i - 1]) / (s[i] - s[i - 1])
    return float(t[i - 1] + f * (t[i] - t[i - 1]))


def step_response(
    t: Sequence[float] | np.ndarray,
    y: Sequence[float] | np.ndarray,
    t0: float,
    y0: float,
    y1: float,
    band: float | None = None,
    final_s: float = 1.0,
) -> StepResponse:
    """The step-response quantities (module doc) of samples ``y`` at times ``t`` (the window:
    from the command on), for a step from ``y0`` to ``y1`` commanded at ``t0``.

    ``band`` defaults to 5 % of the step; ``final`` is the mean over the last ``final_s``.
    """
    ta = np.asarray(t, dtype=float)
    ya = np.asarray(y, dtype=float)
    keep = ta >= t0
    ta, ya = ta[keep], ya[keep]
    if ta.size < 2:
        raise ValueError("step_response: fewer than two samples after the command")
    step = y1 - y0
    if step == 0.0:
        raise ValueError("step_response: a step of zero")
    s = (ya - y0) / step
    band = abs(step) * SETTLE_FRACTION if band is None else band
    t10 = _crossing(ta, s, 0.1)
    t90 = None
    if t10 is not None:
        t90 = _crossing(ta, s, 0.9, int(np.searchsorted(ta, t10)))
    err = np.abs(ya - y1)
    outside = np.nonzero(err > band)[0]
    if outside.size == 0:
        settling: float | None = 0.0
    elif outside[-1] == ta.size - 1:
        settling = None
    else:
        k = int(outside[-1])
        f = (err[k] - band) / (err[k] - err[k + 1])
        settling = float(ta[k] + f * (ta[k + 1] - ta[k]) - t0)
    i_peak = int(np.argmax(s))
    over = max(0.0, float(s[i_peak]) - 1.0)
    tail = ya[ta >= ta[-1] - final_s]
    return StepResponse(
        delay_s=None if t10 is None else t10 - t0,
        rise_s=None if t10 is None or t90 is None else t90 - t10,
        settling_s=settling,
        overshoot=over * abs(step),
        overshoot_pct=100.0 * over,
        peak=float(ya[i_peak]),
        final=float(np.mean(tail)),
    )


def rms(values: Sequence[float] | np.ndarray) -> float:
    a = np.asarray(values, dtype=float)
    return float(np.sqrt(np.mean(a * a))) if a.size else math.nan


# --- the log ---------------------------------------------------------------------------------


TELEMETRY = "LOCAL_POSITION_NED"
TRUTH = "SIM2"
"""The records of ArduCopter SITL's true motion (its simulator's SIM2 dataflash messages, added
to the log by the driver): what the vehicle did, where LOCAL_POSITION_NED is what its EKF
believed it did."""


class FlightLog:
    """A driver's records, indexed: marks by name, the motion as arrays.

    ``source``: which records give the motion: :data:`TELEMETRY` (LOCAL_POSITION_NED, what
    a companion sees) or :data:`TRUTH` (ArduCopter SITL's own true motion).
    """

    def __init__(self, records: Sequence[dict[str, Any]], source: str = TELEMETRY) -> None:
        self.records = records
        self.marks: dict[str, list[dict[str, Any]]] = {}
        for r in records:
            if "mark" in r:
                self.marks.setdefault(r["mark"], []).append(r)
        lpn = [r for r in records if r.get("mavpackettype") == source]
        seen: set[int] = set()
        rows = []
        for r in lpn:
            tb = int(r["time_boot_ms"])
            if tb in seen:
                continue
            seen.add(tb)
            rows.append((tb / 1000.0, r["x"], r["y"], r["z"], r["vx"], r["vy"], r["vz"]))
        rows.sort()
        a = np.array(rows, dtype=float).reshape(-1, 7)
        self.t, self.x, self.y, self.z, self.vx, self.vy, self.vz = a.T

    def mark(self, name: str, i: int = 0) -> dict[str, Any] | None:
        found = self.marks.get(name, [])
        return found[i] if i < len(found) else None

    def window(self, t0: float, t1: float) -> np.ndarray:
        """Indices of the LOCAL_POSITION_NED samples in [t0, t1]."""
        return np.nonzero((self.t >= t0) & (self.t <= t1))[0]

    def messages(self, mtype: str, t0: float, t1: float) -> list[dict[str, Any]]:
        return [r for r in self.records if r.get("mavpackettype") == mtype and t0 <= r["_t"] <= t1]

    def hspeed(self, idx: np.ndarray) -> np.ndarray:
        return np.hypot(self.vx[idx], self.vy[idx])


@dataclass(frozen=True)
class Metric:
    script: str
    name: str
    value: float | None
    unit: str
    acceptance: bool = False


class _Rows:
    """Collects one script's metrics."""

    def __init__(self, script: str) -> None:
        self.script = script
        self.rows: list[Metric] = []

    def add(self, name: str, value: float | None, unit: str, acceptance: bool = False) -> None:
        v = None if value is None or not math.isfinite(value) else float(value)
        self.rows.append(Metric(self.script, name, v, unit, acceptance))

    def step(self, prefix: str, r: StepResponse, unit: str, rise: str = "rise time") -> None:
        self.add(f"{prefix}delay (to 10 %)", r.delay_s, "s")
        self.add(f"{prefix}{rise} (10-90 %)", r.rise_s, "s", True)
        self.add(f"{prefix}settling time (5 %)", r.settling_s, "s", True)
        self.add(f"{prefix}overshoot", r.overshoot, unit, True)


def _settle_band(t: np.ndarray, err: np.ndarray, t0: float, band: float) -> float | None:
    """Time from t0 until ``err`` stays within ``band`` (None: not by the window's end)."""
    outside = np.nonzero(err > band)[0]
    if outside.size == 0:
        return 0.0
    k = int(outside[-1])
    return None if k == err.size - 1 else float(t[k + 1] - t0)


# --- the scripts' analyses ---------------------------------------------------------------------


def _takeoff(log: FlightLog, m: _Rows) -> None:
    start, end = log.mark("takeoff.start"), log.mark("takeoff.end")
    assert start is not None and end is not None
    idx = log.window(start["t"], end["t"])
    alt = start["z0"] - log.z[idx]
    r = step_response(log.t[idx], alt, start["t"], 0.0, start["alt"])
    m.step("", r, "m")
    m.add("peak climb rate", float(np.max(-log.vz[idx])), "m/s")
    m.add("final altitude", r.final, "m")


def _position_step(log: FlightLog, m: _Rows) -> None:
    start, end = log.mark("position_step.start"), log.mark("position_step.end")
    assert start is not None and end is not None
    idx = log.window(start["t"], end["t"])
    t = log.t[idx]
    d = log.x[idx] - start["x0"]
    r = step_response(t, d, start["t"], 0.0, start["step"])
    m.step("", r, "m")
    m.add("settling time (0.2 m)", _settle_band(t, np.abs(d - start["step"]), start["t"], 0.2), "s")
    m.add("peak speed", float(np.max(log.hspeed(idx))), "m/s")
    m.add("final error", r.final - start["step"], "m")
    m.add("max cross-track", float(np.max(np.abs(log.y[idx] - start["y0"]))), "m")
    m.add("max height change", float(np.max(np.abs(log.z[idx] - start["z0"]))), "m")


def _velocity_step(log: FlightLog, m: _Rows) -> None:
    start, stop, end = (log.mark(f"velocity_step.{e}") for e in ("start", "stop", "end"))
    assert start is not None and stop is not None and end is not None
    idx = log.window(start["t"], stop["t"])
    r = step_response(log.t[idx], log.vx[idx], start["t"], 0.0, start["v"])
    m.step("", r, "m/s")
    m.add("speed at the stop", r.final, "m/s")
    idx = log.window(stop["t"], end["t"])
    r2 = step_response(log.t[idx], log.vx[idx], stop["t"], r.final, 0.0, band=0.05 * start["v"])
    m.step("stop: ", r2, "m/s", rise="fall time")
    m.add("stop: distance to rest", float(log.x[idx][-1] - stop["x0"]), "m")


def line_reference(start: dict[str, Any], t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """North and east of the PVA line's target at times ``t``."""
    h = math.radians(start["heading_deg"])
    d = np.array([scripted.line_profile(tau)[0] for tau in t - start["t0"]])
    return start["x0"] + math.cos(h) * d, start["y0"] + math.sin(h) * d


def _pva_line(log: FlightLog, m: _Rows) -> None:
    start, end = log.mark("pva_line.start"), log.mark("pva_line.end")
    assert start is not None and end is not None
    t_stop = start["t0"] + scripted.LINE_MOVE_S
    idx = log.window(start["t0"], t_stop)
    rn, re = line_reference(start, log.t[idx])
    en, ee = log.x[idx] - rn, log.y[idx] - re
    h = math.radians(start["heading_deg"])
    along = en * math.cos(h) + ee * math.sin(h)
    cross = -en * math.sin(h) + ee * math.cos(h)
    m.add("tracking error RMS", rms(np.hypot(en, ee)), "m", True)
    m.add("tracking error max", float(np.max(np.hypot(en, ee))), "m")
    m.add("along-track error mean (+ ahead)", float(np.mean(along)), "m")
    m.add("cross-track error RMS", rms(cross), "m")
    idx = log.window(start["t0"], end["t"])
    length = scripted.line_profile(scripted.LINE_MOVE_S + 1.0)[0]
    s = (log.x[idx] - start["x0"]) * math.cos(h) + (log.y[idx] - start["y0"]) * math.sin(h)
    m.add("overshoot at the end", max(0.0, float(np.max(s)) - length), "m", True)
    idx_hold = log.window(t_stop, end["t"])
    err_end = np.hypot(
        log.x[idx_hold] - (start["x0"] + math.cos(h) * length),
        log.y[idx_hold] - (start["y0"] + math.sin(h) * length),
    )
    m.add(
        "settling time at the end (0.2 m)", _settle_band(log.t[idx_hold], err_end, t_stop, 0.2), "s"
    )
    m.add("final error", float(err_end[-1]), "m")
    m.add("max height change", float(np.max(np.abs(log.z[idx] - start["z0"]))), "m")


def _far_setpoint(log: FlightLog, m: _Rows) -> None:
    start, brake, end = (log.mark(f"far_setpoint.{e}") for e in ("start", "brake", "end"))
    assert start is not None and brake is not None and end is not None
    idx = log.window(start["t"], brake["t"])
    hs = log.hspeed(idx)
    r = step_response(log.t[idx], hs, start["t"], 0.0, WPNAV_SPEED_M_S)
    m.step("speed: ", r, "m/s")
    m.add("peak speed", float(np.max(hs)), "m/s")
    cruise = hs[log.t[idx] >= brake["t"] - 10.0]
    m.add("cruise speed (last 10 s)", float(np.mean(cruise)), "m/s")
    m.add("distance flown", float(log.x[idx][-1] - start["x0"]), "m")
    idx = log.window(brake["t"], brake["t"] + scripted.BRAKE_WINDOW_S)
    # The northward speed, signed: a vehicle that stops and springs back south overshoots.
    vn = log.vx[idx]
    r2 = step_response(log.t[idx], vn, brake["t"], float(vn[0]), 0.0, band=0.05 * WPNAV_SPEED_M_S)
    m.add("BRAKE: delay (to 10 %)", r2.delay_s, "s")
    m.add("BRAKE: fall time (10-90 %)", r2.rise_s, "s", True)
    m.add("BRAKE: settling time (5 %)", r2.settling_s, "s", True)
    m.add("BRAKE: overshoot (backwards)", r2.overshoot, "m/s", True)
    m.add("BRAKE: stopping distance", float(log.x[idx][-1] - log.x[idx][0]), "m")


def _mask_3523(log: FlightLog, m: _Rows) -> None:
    start, stop = log.mark("mask_3523.start"), log.mark("mask_3523.stop")
    assert start is not None and stop is not None
    idx = log.window(start["t"], stop["t"])
    r = step_response(log.t[idx], log.vx[idx], start["t"], 0.0, start["v"])
    m.step("", r, "m/s")
    m.add("speed at the end", r.final, "m/s")
    m.add("max height change (z ignored)", float(np.max(np.abs(log.z[idx] - start["z0"]))), "m")
    m.add("max east drift (x, y ignored)", float(np.max(np.abs(log.y[idx] - start["y0"]))), "m")


def _guided_timeout(log: FlightLog, m: _Rows) -> None:
    start, last, end = (log.mark(f"guided_timeout.{e}") for e in ("start", "last_sent", "end"))
    assert start is not None and last is not None and end is not None
    t_last = last["last"]
    idx = log.window(t_last - 1.0, t_last)
    v0 = float(np.mean(log.hspeed(idx)))
    idx = log.window(t_last, end["t"])
    r = step_response(log.t[idx], log.hspeed(idx), t_last, v0, 0.0, band=0.05 * start["v"])
    m.add("speed at the last message", v0, "m/s")
    m.add("brake onset after the last message (to 10 % drop)", r.delay_s, "s")
    m.add("fall time (10-90 %)", r.rise_s, "s", True)
    m.add("settling time from the last message (5 %)", r.settling_s, "s", True)
    m.add("overshoot (backwards)", _backwards(log, idx), "m/s", True)
    m.add("distance after the last message", float(log.x[idx][-1] - log.x[idx][0]), "m")


def _backwards(log: FlightLog, idx: np.ndarray) -> float:
    """The largest speed southwards (against a northward motion being stopped)."""
    return max(0.0, float(np.max(-log.vx[idx])))


def _land(log: FlightLog, m: _Rows) -> None:
    start, disarmed, end = (log.mark(f"land.{e}") for e in ("start", "disarmed", "end"))
    assert start is not None and disarmed is not None and end is not None
    idx = log.window(start["t"], end["t"])
    alt = start["ground_z"] - log.z[idx]
    h0 = start["ground_z"] - start["z0"]
    r = step_response(log.t[idx], alt, start["t"], h0, 0.0)
    m.step("", r, "m", rise="fall time")
    t = log.t[idx]
    t90, t10 = _crossing(t, -alt, -0.9 * h0), _crossing(t, -alt, -0.1 * h0)
    if t90 is not None and t10 is not None and t10 > t90:
        m.add("mean descent rate (90-10 %)", 0.8 * h0 / (t10 - t90), "m/s")
    m.add("time to disarmed", disarmed["t"] - start["t"], "s")
    drift = np.hypot(log.x[idx] - start["x0"], log.y[idx] - start["y0"])
    m.add("horizontal drift", float(np.max(drift)), "m")


def _rtl(log: FlightLog, m: _Rows) -> None:
    start, disarmed = log.mark("rtl.start"), log.mark("rtl.disarmed")
    assert start is not None and disarmed is not None
    idx = log.window(start["t"], disarmed["t"])
    t = log.t[idx]
    dn, de = start["home_n"] - start["x0"], start["home_e"] - start["y0"]
    dist0 = math.hypot(dn, de)
    un, ue = dn / dist0, de / dist0
    along = (log.x[idx] - start["x0"]) * un + (log.y[idx] - start["y0"]) * ue
    # the return: until the descent begins (the altitude leaves RTL_ALT)
    alt = start["ground_z"] - log.z[idx]
    r = step_response(t, along, start["t"], 0.0, dist0)
    m.step("return: ", r, "m")
    h0 = start["ground_z"] - start["z0"]
    rtl_alt = 15.0
    top = int(np.argmax(alt))
    rc = step_response(t[: top + 1], alt[: top + 1], start["t"], h0, rtl_alt)
    m.add("climb: delay (to 10 %)", rc.delay_s, "s")
    m.add("climb: rise time (10-90 %)", rc.rise_s, "s", True)
    m.add("climb: overshoot", max(0.0, float(alt[top]) - rtl_alt), "m", True)
    m.add("peak speed", float(np.max(log.hspeed(idx))), "m/s")
    m.add("time to disarmed", disarmed["t"] - start["t"], "s")
    m.add(
        "final distance from home",
        math.hypot(log.x[idx][-1] - start["home_n"], log.y[idx][-1] - start["home_e"]),
        "m",
    )


def _auto_mission(log: FlightLog, m: _Rows) -> None:
    start, disarmed = log.mark("auto_mission.start"), log.mark("auto_mission.disarmed")
    assert start is not None and disarmed is not None
    idx = log.window(start["t"], disarmed["t"])
    t, x, y = log.t[idx], log.x[idx], log.y[idx]
    alt = start["ground_z"] - log.z[idx]
    h0 = start["ground_z"] - start["z0"]
    wps = [tuple(w) for w in start["waypoints"]]
    d1 = np.hypot(x - wps[0][0], y - wps[0][1])
    i1 = int(np.argmin(d1))
    rc = step_response(t[: i1 + 1], alt[: i1 + 1], start["t"], h0, start["alt"])
    m.add("climb: rise time (10-90 %)", rc.rise_s, "s", True)
    m.add("climb: overshoot", rc.overshoot, "m", True)
    legs = [((start["home_n"], start["home_e"]), wps[0]), (wps[0], wps[1])]
    for k, ((an, ae), (bn, be)) in enumerate(legs, start=1):
        d = np.hypot(x - bn, y - be)
        seg = slice(0, None) if k == 1 else slice(i1, None)
        ik = int(np.argmin(d[seg])) + (0 if k == 1 else i1)
        m.add(f"WP{k}: time to closest approach", float(t[ik] - start["t"]), "s")
        m.add(f"WP{k}: closest approach", float(d[ik]), "m")
        ln = math.hypot(bn - an, be - ae)
        un, ue = (bn - an) / ln, (be - ae) / ln
        s = (x[seg] - an) * un + (y[seg] - ae) * ue
        m.add(f"WP{k}: overshoot past the waypoint", max(0.0, float(np.max(s)) - ln), "m", True)
    reached = log.messages("MISSION_ITEM_REACHED", start["t"], disarmed["t"])
    for seq in (2, 3):
        tr = next((r["_t"] for r in reached if r["seq"] == seq), None)
        m.add(
            f"MISSION_ITEM_REACHED {seq} after AUTO",
            None if tr is None else tr - start["t"],
            "s",
        )
    m.add("peak speed", float(np.max(log.hspeed(idx))), "m/s")
    m.add("time to disarmed", disarmed["t"] - start["t"], "s")
    m.add(
        "final distance from home",
        math.hypot(x[-1] - start["home_n"], y[-1] - start["home_e"]),
        "m",
    )


ANALYSES: dict[str, Callable[[FlightLog, _Rows], None]] = {
    "takeoff": _takeoff,
    "position_step": _position_step,
    "velocity_step": _velocity_step,
    "pva_line": _pva_line,
    "mask_3523": _mask_3523,
    "guided_timeout": _guided_timeout,
    "far_setpoint": _far_setpoint,
    "land": _land,
    "rtl": _rtl,
    "auto_mission": _auto_mission,
}


def analyse(records: Sequence[dict[str, Any]], source: str = TELEMETRY) -> list[Metric]:
    """Every metric of every script the log completed (the first time it was flown), from the
    motion ``source`` gives (:class:`FlightLog`)."""
    log = FlightLog(records, source)
    out: list[Metric] = []
    for name, fn in ANALYSES.items():
        if log.mark(f"{name}.start") is None or log.mark(f"{name}.end") is None:
            continue
        rows = _Rows(name)
        fn(log, rows)
        out += rows.rows
    return out


# --- comparison ------------------------------------------------------------------------------


def within(reference: float | None, value: float | None, unit: str) -> bool:
    """Whether ``value`` is within the acceptance tolerance of ``reference``: 15 % of it, or
    the unit's floor (0.3 s, 0.3 m, 0.3 m/s), whichever is larger. Two Nones (neither
    settled, say) agree; one None does not."""
    if reference is None or value is None:
        return reference is None and value is None
    return abs(value - reference) <= max(
        TOLERANCE_FRACTION * abs(reference), TOLERANCE_FLOOR.get(unit, 0.0)
    )


@dataclass(frozen=True)
class Row:
    script: str
    name: str
    unit: str
    acceptance: bool
    reference_runs: tuple[float | None, ...]
    """ArduCopter's value in each run."""
    reference: float | None
    """Their mean (None if any run had none)."""
    value: float | None
    """The bundled SITL's."""
    ok: bool
    runs_agree: bool
    """ArduCopter's runs within the tolerance of their mean."""


def compare(reference_runs: Sequence[Sequence[Metric]], bundled: Sequence[Metric]) -> list[Row]:
    """One row per metric of the bundled run, against the mean of ArduCopter's runs."""
    refs = [{(m.script, m.name): m.value for m in run} for run in reference_runs]
    rows = []
    for m in bundled:
        key = (m.script, m.name)
        vals = tuple(r.get(key) for r in refs)
        known = [v for v in vals if v is not None]
        ref = None if len(known) < len(vals) else math.fsum(known) / len(known)
        agree = all(within(ref, v, m.unit) for v in vals)
        rows.append(
            Row(
                m.script,
                m.name,
                m.unit,
                m.acceptance,
                vals,
                ref,
                m.value,
                within(ref, m.value, m.unit),
                agree,
            )
        )
    return rows


def _fmt(v: float | None) -> str:
    return "—" if v is None else f"{v:.2f}"


def markdown_table(rows: Sequence[Row]) -> str:
    """The side-by-side table: command, metric, ArduCopter (each run), bundled, within?"""
    n = max((len(r.reference_runs) for r in rows), default=1)
    heads = [f"ArduCopter run {i + 1}" for i in range(n)]
    lines = [
        "| command | metric | unit | " + " | ".join(heads) + " | bundled SITL | within tolerance |",
        "|---|---|---|" + "---:|" * n + "---:|---|",
    ]
    for r in rows:
        mark = "yes" if r.ok else "**no**"
        if not r.acceptance:
            mark += " (info)"
        cells = " | ".join(_fmt(v) for v in r.reference_runs)
        name = f"**{r.name}**" if r.acceptance else r.name
        lines.append(f"| {r.script} | {name} | {r.unit} | {cells} | {_fmt(r.value)} | {mark} |")
    return "\n".join(lines)
