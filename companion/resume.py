"""The mission's state on disk, so that another companion can take over the same search.

After every change (a phase, a victim) the mission's :class:`MissionState` is written
atomically to ``mission_state.json`` in the run folder. ``companion fly --resume RUN_DIR``
reads it back, with the flight so far from ``RUN_DIR/flight.tlog`` (the reported track, for
the coverage), and continues against the vehicle still in the air: no take-off, no landing in
place, every victim once. The vehicle's clock runs on across the take-over, so times stay
comparable.
"""

import hashlib
import json
import math
import pathlib
import re
from dataclasses import asdict, dataclass, field
from typing import Any

from avalanche import Geodetic
from companion.errors import CompanionError
from companion.localise import VictimEstimate
from companion.victim import FoundVictim

STATE_FILE = "mission_state.json"
VERSION = 1
COMPLETE = ("ALL_FOUND", "AREA_COVERED")
"""Outcomes after which nothing is left to resume."""


class ResumeError(CompanionError):
    """The run folder holds no mission state that can be resumed."""


@dataclass(frozen=True)
class MissionState:
    """What a take-over needs: where the pattern was planned from, how far it was flown, the
    victims found and when the mission started (vehicle time)."""

    phase: str
    start_ne_m: tuple[float, float] | None
    leave_tau_s: float
    pattern_done: bool
    mission_start_s: float | None
    victims: tuple[FoundVictim, ...] = field(default=())
    config_digest: str = ""
    """:func:`config_digest` of the search config flown ("": a state from before it was kept)."""
    search_id: str = ""
    """The search's identity, announced in every log of it ("": a state from before it was
    kept), so that a take-over's log is only ever joined to its own search's."""
    vehicle_boot_unix_s: float | None = None
    """When the vehicle flown booted (Unix seconds, from its SYSTEM_TIME; None: not known): a
    take-over of a vehicle booted since would mix two clocks."""

    def to_json(self) -> dict[str, Any]:
        return {"version": VERSION, **asdict(self)}

    @classmethod
    def from_json(cls, data: Any, source: str) -> "MissionState":
        try:
            if data.get("version") != VERSION:
                raise ValueError(f"version {data.get('version')!r}, expected {VERSION}")
            victims = tuple(
                FoundVictim(
                    id=int(v["id"]),
                    channel=int(v["channel"]),
                    estimate=_estimate(v["estimate"]),
                    baseline=_estimate(v["baseline"]),
                    time_found_s=float(v["time_found_s"]),
                    geodetic=Geodetic(**v["geodetic"]),
                    marked=bool(v["marked"]),
                )
                for v in data["victims"]
            )
            start = data["start_ne_m"]
            return cls(
                phase=str(data["phase"]),
                start_ne_m=None if start is None else (float(start[0]), float(start[1])),
                leave_tau_s=float(data["leave_tau_s"]),
                pattern_done=bool(data["pattern_done"]),
                mission_start_s=None
                if data["mission_start_s"] is None
                else float(data["mission_start_s"]),
                victims=victims,
                config_digest=str(data.get("config_digest", "")),
                search_id=_search_id(data.get("search_id", "")),
                vehicle_boot_unix_s=_finite_or_none(data.get("vehicle_boot_unix_s")),
            )
        except (AttributeError, KeyError, TypeError, ValueError, IndexError) as exc:
            raise ResumeError(
                f"{source}: not a mission state this companion wrote ({exc})"
            ) from None


def _search_id(value: object) -> str:
    text = str(value)
    if text and re.fullmatch(r"[0-9a-f]{12}", text) is None:
        raise ValueError(f"search_id {text[:40]!r} is not a search's name")
    return text


def _finite_or_none(value: object) -> float | None:
    if value is None:
        return None
    out = float(value)  # type: ignore[arg-type]
    if not math.isfinite(out):
        raise ValueError(f"vehicle_boot_unix_s {out} is not a time")
    return out


def config_digest(config: object) -> str:
    """A fingerprint of a search config (its dataclasses' repr): a take-over must fly the same
    search, or its pattern, spacing and victim count are another mission's."""
    return hashlib.sha256(repr(config).encode()).hexdigest()[:16]


def resume_refusal(run_dir: pathlib.Path, state: MissionState, config: object) -> str | None:
    """Why ``run_dir`` cannot be resumed with ``config`` (one line), or None."""
    if state.config_digest and state.config_digest != config_digest(config):
        return (
            f"--resume: {run_dir} was flown with another search config: give it the same --search"
        )
    try:
        outcome = json.loads((run_dir / "report.json").read_text()).get("outcome")
    except (OSError, ValueError, AttributeError):
        return None
    if outcome in COMPLETE:
        return f"--resume: the search in {run_dir} is complete ({outcome}): nothing to resume"
    return None


def _estimate(d: dict[str, Any]) -> VictimEstimate:
    moment = d["moment_ned"]
    sigma = d.get("sigma_ned_m") or (math.nan, math.nan, math.nan)
    return VictimEstimate(
        pos_ned_m=(float(d["pos_ned_m"][0]), float(d["pos_ned_m"][1]), float(d["pos_ned_m"][2])),
        uncertainty_m=float(d["uncertainty_m"]),
        moment_ned=None
        if moment is None
        else (float(moment[0]), float(moment[1]), float(moment[2])),
        method=str(d["method"]),
        n_readings=int(d["n_readings"]),
        sigma_ned_m=(float(sigma[0]), float(sigma[1]), float(sigma[2])),
        moment_scale=float(d.get("moment_scale", 1.0)),
    )


def load_state(run_dir: pathlib.Path) -> MissionState:
    """The state saved in ``run_dir``; ResumeError naming the file if there is none."""
    path = run_dir / STATE_FILE
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ResumeError(f"--resume: {path}: no such file (not a run folder of fly)") from None
    except OSError as exc:
        raise ResumeError(f"--resume: {path}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ResumeError(f"--resume: {path}: not text (not a mission state)") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ResumeError(f"--resume: {path}: not JSON ({exc.msg})") from None
    return MissionState.from_json(data, f"--resume: {path}")
