"""The mission's outputs: report.json, the terminal table, GeoJSON/KML for map tools, the plot.

Every file is written atomically (a temporary file in the same folder, then a rename), so a
crash or a full disk never leaves a half-written report beside a good log. The evaluation
against ground truth (``truth_ned_m``, ``error_m``) happens here, after landing, from the truth
file the simulator published; a real flight has none and those fields are null.
"""

import dataclasses
import json
import logging
import math
import os
import pathlib
import tempfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from avalanche import Geodetic, Parallelogram, ned_from_geodetic
from companion import exports
from companion.errors import CompanionError
from companion.flown import Hole

log = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]


UNCERTAINTY = (
    "uncertainty_m: the horizontal radius about the estimate that holds the victim with 95 % "
    "probability; sigma_ned_m: the 1-sigma error per axis (north, east, down). Both include "
    "the vehicle's own position error (GNSS h_acc, navigation.height_sigma_m)."
)
"""What the report's uncertainties are, stated in report.json itself."""


@dataclass(frozen=True)
class VictimReport:
    id: int
    channel: int
    estimate_ned_m: Vec3
    geodetic: Geodetic
    uncertainty_m: float
    time_found_s: float
    baseline_ned_m: Vec3 | None = None
    truth_ned_m: Vec3 | None = None
    sigma_ned_m: Vec3 | None = None
    """1-σ per axis (north, east, down), metres; ``uncertainty_m`` is the 95 % horizontal
    radius (see :data:`UNCERTAINTY`)."""
    nav_error_ned_m: Vec3 | None = None
    """A simulation's knowledge of how far off the vehicle's own position was while it found
    this victim (estimated minus true, NED metres), or None."""

    def error_own(self) -> dict[str, float] | None:
        """The error against the frame the vehicle flew in: the truth moved by the vehicle's
        own position error (what localisation alone got wrong)."""
        if self.nav_error_ned_m is None:
            return None
        own = tuple(e - n for e, n in zip(self.estimate_ned_m, self.nav_error_ned_m, strict=True))
        return self.error((own[0], own[1], own[2]))

    def error(self, est: Vec3 | None = None) -> dict[str, float] | None:
        if self.truth_ned_m is None:
            return None
        e = est or self.estimate_ned_m
        d = [a - b for a, b in zip(e, self.truth_ned_m, strict=True)]
        return {
            "l1": round(sum(abs(x) for x in d), 4),
            "horizontal": round(math.hypot(d[0], d[1]), 4),
            "euclidean": round(math.sqrt(sum(x * x for x in d)), 4),
        }


@dataclass(frozen=True)
class MissionReport:
    seed: int | None
    outcome: str
    expected_victims: int
    mission_time_s: float
    path_length_m: float
    coverage_fraction: float
    victims: tuple[VictimReport, ...]
    fault: str | None = None
    """What went wrong (a :class:`~companion.outcome.Fault` name), None when nothing did."""
    holes: tuple[Hole, ...] = field(default=())
    """Parts of the area where a burial could have been missed (from the flown track)."""

    def to_json(self) -> dict[str, Any]:
        return {
            "seed": self.seed,
            "outcome": self.outcome,
            "expected_victims": self.expected_victims,
            "found": len(self.victims),
            "mission_time_s": round(self.mission_time_s, 2),
            "path_length_m": round(self.path_length_m, 1),
            "coverage_fraction": round(self.coverage_fraction, 4),
            "fault": self.fault,
            "holes": [h.to_json() for h in self.holes],
            "uncertainty": UNCERTAINTY,
            "victims": [
                {
                    "id": v.id,
                    "estimate_ned_m": [round(c, 3) for c in v.estimate_ned_m],
                    "lat_deg": round(v.geodetic.lat_deg, 8),
                    "lon_deg": round(v.geodetic.lon_deg, 8),
                    "alt_m": round(v.geodetic.alt_m, 2),
                    "uncertainty_m": round(v.uncertainty_m, 3),
                    "sigma_ned_m": None
                    if v.sigma_ned_m is None
                    else [round(c, 3) for c in v.sigma_ned_m],
                    "time_found_s": round(v.time_found_s, 2),
                    "truth_ned_m": None
                    if v.truth_ned_m is None
                    else [round(c, 3) for c in v.truth_ned_m],
                    "error_m": v.error(),
                    "error_own_m": v.error_own(),
                }
                for v in self.victims
            ],
        }


class TruthError(CompanionError):
    """The truth file is missing or malformed."""


def load_truth(path: pathlib.Path, origin: Geodetic | None = None) -> dict[int, Vec3]:
    """Channel → true position (NED) from the simulator's truth.json.

    With ``origin`` (the geodetic point of the frame the estimates are in: the vehicle's home)
    the positions are the transmitters' latitude, longitude and altitude in that frame. The
    file's ``pos_ned_m`` are about the *world's* home, which a vehicle need not share to the
    centimetre: ArduCopter's SITL puts its home 0.10 m above the ``--home`` altitude, and the
    comparison in the world's frame read that as 0.10 m of vertical error."""
    try:
        data = json.loads(path.read_text())
        out: dict[int, Vec3] = {}
        for t in data["transmitters"]:
            if origin is not None and all(k in t for k in ("lat_deg", "lon_deg", "alt_m")):
                at = Geodetic(float(t["lat_deg"]), float(t["lon_deg"]), float(t["alt_m"]))
                n, e, d = ned_from_geodetic(origin, at)
            else:
                n, e, d = (float(c) for c in t["pos_ned_m"])
            out[int(t["channel"])] = (n, e, d)
    except FileNotFoundError:
        raise TruthError(f"{path}: no such file") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise TruthError(f"{path}: not a truth file ({exc})") from None
    return out


def with_truth(victims: Sequence[VictimReport], truth: dict[int, Vec3]) -> tuple[VictimReport, ...]:
    """Attach the true position of each victim's transmitter (matched by channel)."""
    out = [dataclasses.replace(v, truth_ned_m=truth.get(v.channel)) for v in victims]
    return tuple(out)


NAV_ERROR_FILE = "nav_error.csv"
"""The simulator's log of the vehicle's own position error, beside truth.json."""
NAV_WINDOW_S = 20.0
"""A victim's estimate rests mostly on the last readings of its approach and fine search: the
vehicle's position error is averaged over this long before it was found."""


def load_nav_errors(path: pathlib.Path) -> list[tuple[float, Vec3]] | None:
    """(vehicle time, estimated − true position) samples, or None when there is no such file.

    Raises:
        TruthError: the file is there but is not the simulator's navigation log.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as exc:
        raise TruthError(f"{path}: unreadable ({exc})") from None
    lines = text.splitlines()
    if not text.endswith("\n"):
        # Each line is flushed whole: one cut short is the last the simulator could write (its
        # disk full, or it was killed), not a wrong file.
        lines = lines[:-1]
    out: list[tuple[float, Vec3]] = []
    for number, line in enumerate(lines[1:], start=2):
        try:
            t, n, e, d = (float(x) for x in line.split(","))
        except ValueError:
            raise TruthError(f"{path}:{number}: not time_s,north_m,east_m,down_m") from None
        out.append((t, (n, e, d)))
    return out


def with_nav_errors(
    victims: Iterable[VictimReport], truth_path: pathlib.Path, found_at_s: Sequence[float]
) -> tuple[VictimReport, ...]:
    """The victims with the vehicle's own position error before each was found (vehicle
    times ``found_at_s``), from the simulator's navigation log beside ``truth_path``; as they
    are where there is none."""
    nav = load_nav_errors(truth_path.parent / NAV_ERROR_FILE)
    if nav is None:
        return tuple(victims)
    return tuple(
        dataclasses.replace(v, nav_error_ned_m=nav_error_before(nav, t))
        for v, t in zip(victims, found_at_s, strict=True)
    )


def nav_error_before(
    nav: Sequence[tuple[float, Vec3]], time_s: float, window_s: float = NAV_WINDOW_S
) -> Vec3 | None:
    """The mean position error over ``window_s`` before ``time_s`` (None: no sample there)."""
    near = [err for t, err in nav if time_s - window_s <= t <= time_s]
    if not near:
        return None
    k = 1.0 / len(near)
    return (
        k * sum(e[0] for e in near),
        k * sum(e[1] for e in near),
        k * sum(e[2] for e in near),
    )


def write_atomic(path: pathlib.Path, writer: Callable[[pathlib.Path], None]) -> None:
    """Write through a temporary file in the same folder, then rename it into place."""
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    tmp = pathlib.Path(tmp_name)
    try:
        writer(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        # Named by the file it was for, not its temporary one or none (a full disk).
        raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: pathlib.Path, text: str) -> None:
    def write(p: pathlib.Path) -> None:
        p.write_text(text)

    write_atomic(path, write)


def write_json(path: pathlib.Path, data: object) -> None:
    write_text_atomic(path, json.dumps(data, indent=2, sort_keys=False) + "\n")


def table(report: MissionReport) -> str:
    """The human summary printed at the end of a mission."""
    found = len(report.victims)
    # expected 0: the whole area is searched, for however many there are.
    of = f" of {report.expected_victims}" if report.expected_victims else ""
    lines = [
        f"Outcome {report.outcome}: {found}{of} {'victim' if found == 1 and not of else 'victims'}"
        " found, "
        f"{report.mission_time_s:.0f} s, {report.path_length_m:.0f} m flown, "
        f"coverage {100 * report.coverage_fraction:.0f} %"
        + (
            f", {len(report.holes)} holes ({sum(h.area_m2 for h in report.holes):.0f} m²)"
            if report.holes
            else ""
        ),
    ]
    if report.fault:
        lines.append(f"Fault {report.fault}")
    if report.victims:
        head = (
            f"{'#':>2} {'ch':>3} {'north m':>8} {'east m':>8} {'down m':>7} {'lat':>11} "
            f"{'lon':>11} {'r95 m':>5} {'found s':>7}"
        )
        has_truth = any(v.truth_ned_m is not None for v in report.victims)
        if has_truth:
            head += f" {'err L1':>7} {'err 3D':>7}"
        lines.append(head)
        for v in report.victims:
            n, e, d = v.estimate_ned_m
            row = (
                f"{v.id:>2} {v.channel:>3} {n:>8.2f} {e:>8.2f} {d:>7.2f} "
                f"{v.geodetic.lat_deg:>11.6f} {v.geodetic.lon_deg:>11.6f} "
                f"{v.uncertainty_m:>5.2f} {v.time_found_s:>7.1f}"
            )
            err = v.error()
            if has_truth:
                row += (
                    f" {err['l1']:>7.2f} {err['euclidean']:>7.2f}" if err else f" {'-':>7} {'-':>7}"
                )
            lines.append(row)
        errs = [v.error() for v in report.victims]
        l1 = [x["l1"] for x in errs if x]
        lines.append("r95: the horizontal radius that holds the victim with 95 % probability")
        own = [x["l1"] for x in (v.error_own() for v in report.victims) if x]
        if l1:
            against_own = (
                f"; {sum(own) / len(own):.3f} m against the vehicle's own position" if own else ""
            )
            lines.append(f"mean L1 error {sum(l1) / len(l1):.3f} m{against_own}")
    return "\n".join(lines)


@dataclass(frozen=True)
class PlotData:
    area: Parallelogram
    planned_ne_m: Sequence[tuple[float, float]]
    track_ne_m: Sequence[tuple[float, float]]
    flux: Sequence[tuple[float, float, float, float]]
    """(n, e, flux_n, flux_e) where a signal was tracked."""


def write_outputs(
    out_dir: pathlib.Path,
    report: MissionReport,
    home: Geodetic | None,
    plot_data: PlotData | None,
) -> None:
    """report.json, the map and ground-station files (:mod:`companion.exports`) and
    mission.png in ``out_dir``; ``home`` is the local frame's origin."""
    write_json(out_dir / "report.json", report.to_json())
    data = None
    if home is not None:
        area = plot_data.area.corners_ne_m if plot_data is not None else None
        track = plot_data.track_ne_m if plot_data is not None else ()
        data = exports.MapData.of(home, area, track)
    write_json(out_dir / "victims.geojson", exports.geojson(report, data))
    write_text_atomic(out_dir / "victims.kml", exports.kml(report, data))
    write_text_atomic(out_dir / "victims.gpx", exports.gpx(report))
    if data is not None:
        write_text_atomic(out_dir / "victims.plan", exports.qgc_plan(report, data))
    if plot_data is not None:
        try:
            # matplotlib takes a second to import: only here, once the flight is over.
            from companion.figure import plot  # noqa: PLC0415

            plot(out_dir / "mission.png", report, plot_data)
        except OSError:  # a full disk: named by write_atomic, as the other outputs are
            raise
        except Exception as exc:  # the plot is a convenience: never lose the report for it
            log.error("mission.png not drawn: %r", exc)
            log.debug("the plot's failure", exc_info=True)
