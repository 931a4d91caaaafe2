"""The victims where rescuers look: map files, a ground station's plan, handheld GPS waypoints.

- ``victims.geojson`` (RFC 7946: longitude first) — the victims, the search area, the holes.
- ``victims.kml`` (Google Earth) — the victims *clamped to the ground* (their estimate lies up to
  a few metres under the snow surface, where Google Earth would hide them; the depth is in the
  description), home, the flown track and the holes.
- ``victims.plan`` (QGroundControl) — the victims as rally points, the search area as an
  inclusion fence, home as the planned home; no mission items, so nothing to fly by mistake.
- ``victims.gpx`` (GPX 1.1, for handheld GPS units and phone apps) — one waypoint per victim.

Coordinates are written to 7 decimals (about 1 cm), heights to 2.
"""

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any
from xml.sax.saxutils import escape

from avalanche import Geodetic, geodetic_from_ned
from companion.flown import Hole

if TYPE_CHECKING:  # report.py writes these files: it imports this module
    from companion.report import MissionReport

DECIMALS = 7
TRACK_SPACING_M = 2.0
"""The flown track in the KML: one point every this many metres."""


@dataclass(frozen=True)
class MapData:
    """Besides the victims, what the map files show: all geodetic."""

    origin: Geodetic
    """The local frame's origin (the vehicle's home for the bundled SITL)."""
    area_corners: Sequence[Geodetic] = ()
    track: Sequence[Geodetic] = field(default=())

    @classmethod
    def of(
        cls,
        origin: Geodetic,
        area_ne_m: Sequence[tuple[float, float]] | None,
        track_ne_m: Sequence[tuple[float, float]] = (),
    ) -> "MapData":
        corners = [geodetic_from_ned(origin, n, e, 0.0) for n, e in area_ne_m or ()]
        kept: list[tuple[float, float]] = []
        for p in track_ne_m:
            if not kept or math.dist(kept[-1], p) >= TRACK_SPACING_M:
                kept.append(p)
        track = [geodetic_from_ned(origin, n, e, 0.0) for n, e in kept]
        return cls(origin, corners, track)

    def hole_ring(self, hole: Hole) -> list[Geodetic]:
        ring = [geodetic_from_ned(self.origin, n, e, 0.0) for n, e in hole.polygon_ne_m]
        return [*ring, ring[0]]


def _ll(g: Geodetic) -> list[float]:
    return [round(g.lon_deg, DECIMALS), round(g.lat_deg, DECIMALS)]


def geojson(report: "MissionReport", data: MapData | None) -> dict[str, Any]:
    features: list[dict[str, Any]] = []
    for v in report.victims:
        g = v.geodetic
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": [*_ll(g), round(g.alt_m, 2)]},
                "properties": {
                    "name": f"Victim {v.id}",
                    "id": v.id,
                    "channel": v.channel,
                    "uncertainty_m": round(v.uncertainty_m, 3),
                    "time_found_s": round(v.time_found_s, 2),
                    "depth_below_home_m": round(v.estimate_ned_m[2], 2),
                },
            }
        )
    if data is not None and data.area_corners:
        ring = [_ll(c) for c in [*data.area_corners, data.area_corners[0]]]
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "Polygon", "coordinates": [ring]},
                "properties": {"name": "Search area"},
            }
        )
    for i, hole in enumerate(report.holes if data is not None else (), start=1):
        assert data is not None
        features.append(
            {
                "type": "Feature",
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[_ll(g) for g in data.hole_ring(hole)]],
                },
                "properties": {"name": f"Hole {i}", "area_m2": round(hole.area_m2, 1)},
            }
        )
    return {"type": "FeatureCollection", "features": features}


def _kml_coords(points: Sequence[Geodetic]) -> str:
    return " ".join(f"{g.lon_deg:.{DECIMALS}f},{g.lat_deg:.{DECIMALS}f},0" for g in points)


def _placemark(name: str, body: str, description: str = "", style: str = "") -> str:
    desc = f"    <description>{escape(description)}</description>\n" if description else ""
    style_url = f"    <styleUrl>#{style}</styleUrl>\n" if style else ""
    head = f"  <Placemark>\n    <name>{escape(name)}</name>\n"
    return f"{head}{desc}{style_url}    {body}\n  </Placemark>"


_KML_STYLES = """  <Style id="victim">
    <IconStyle><color>ff0000ff</color><scale>1.3</scale></IconStyle></Style>
  <Style id="home"><IconStyle><color>ff00ff00</color></IconStyle></Style>
  <Style id="track"><LineStyle><color>ffb05c1f</color><width>2</width></LineStyle></Style>
  <Style id="area"><LineStyle><color>ffb0784a</color><width>2</width></LineStyle>
    <PolyStyle><color>20fbf4ee</color></PolyStyle></Style>
  <Style id="hole"><LineStyle><color>ff2b39c0</color></LineStyle>
    <PolyStyle><color>803c4ce7</color></PolyStyle></Style>"""


def kml(report: "MissionReport", data: MapData | None) -> str:
    marks = []
    for v in report.victims:
        g = v.geodetic
        about = (
            f"channel {v.channel}, ±{v.uncertainty_m:.2f} m (95 %), "
            f"found at {v.time_found_s:.0f} s; "
            f"estimated {g.alt_m:.2f} m AMSL (under the snow)"
        )
        point = (
            "<Point><altitudeMode>clampToGround</altitudeMode>"
            f"<coordinates>{_kml_coords([g])}</coordinates></Point>"
        )
        marks.append(_placemark(f"Victim {v.id}", point, about, "victim"))
    if data is not None:
        point = (
            "<Point><altitudeMode>clampToGround</altitudeMode>"
            f"<coordinates>{_kml_coords([data.origin])}</coordinates></Point>"
        )
        marks.append(_placemark("Home", point, style="home"))
        if data.area_corners:
            ring = _kml_coords([*data.area_corners, data.area_corners[0]])
            marks.append(_placemark("Search area", _kml_polygon(ring), style="area"))
        if len(data.track) > 1:
            line = (
                "<LineString><tessellate>1</tessellate><altitudeMode>clampToGround</altitudeMode>"
                f"<coordinates>{_kml_coords(data.track)}</coordinates></LineString>"
            )
            marks.append(_placemark("Flown track", line, style="track"))
        for i, hole in enumerate(report.holes, start=1):
            ring = _kml_coords(data.hole_ring(hole))
            about = f"not covered: {hole.area_m2:.0f} m²"
            marks.append(_placemark(f"Hole {i}", _kml_polygon(ring), about, "hole"))
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<kml xmlns="http://www.opengis.net/kml/2.2">\n<Document>\n'
        f"  <name>Avalanche search: {escape(report.outcome)}</name>\n"
        + _KML_STYLES
        + "\n"
        + "\n".join(marks)
        + "\n</Document>\n</kml>\n"
    )


def _kml_polygon(ring: str) -> str:
    return (
        "<Polygon><tessellate>1</tessellate><altitudeMode>clampToGround</altitudeMode>"
        f"<outerBoundaryIs><LinearRing><coordinates>{ring}</coordinates></LinearRing>"
        "</outerBoundaryIs></Polygon>"
    )


def qgc_plan(report: "MissionReport", data: MapData) -> str:
    """A QGroundControl plan: the victims as rally points, the area as an inclusion fence."""
    home = data.origin
    polygons = []
    if data.area_corners:
        polygons.append(
            {
                "inclusion": True,
                "polygon": [
                    [round(c.lat_deg, DECIMALS), round(c.lon_deg, DECIMALS)]
                    for c in data.area_corners
                ],
                "version": 1,
            }
        )
    plan = {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": polygons, "version": 2},
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": 5,
            "firmwareType": 3,  # MAV_AUTOPILOT_ARDUPILOTMEGA
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": 5,
            "items": [],
            "plannedHomePosition": [
                round(home.lat_deg, DECIMALS),
                round(home.lon_deg, DECIMALS),
                round(home.alt_m, 2),
            ],
            "vehicleType": 2,  # MAV_TYPE_QUADROTOR
            "version": 2,
        },
        "rallyPoints": {
            "points": [
                [
                    round(v.geodetic.lat_deg, DECIMALS),
                    round(v.geodetic.lon_deg, DECIMALS),
                    round(v.geodetic.alt_m, 2),
                ]
                for v in report.victims
            ],
            "version": 2,
        },
        "version": 1,
    }
    return json.dumps(plan, indent=2) + "\n"


def gpx(report: "MissionReport") -> str:
    """GPX 1.1 waypoints, one per victim, for handheld GPS units."""
    points = []
    for v in report.victims:
        g = v.geodetic
        about = f"channel {v.channel}, ±{v.uncertainty_m:.2f} m (95 %), dig here"
        points.append(
            f'  <wpt lat="{g.lat_deg:.{DECIMALS}f}" lon="{g.lon_deg:.{DECIMALS}f}">\n'
            f"    <ele>{g.alt_m:.2f}</ele>\n    <name>Victim {v.id}</name>\n"
            f"    <desc>{escape(about)}</desc>\n    <sym>Flag, Red</sym>\n  </wpt>"
        )
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<gpx version="1.1" creator="avalanche-search companion" '
        'xmlns="http://www.topografix.com/GPX/1/1">\n' + "\n".join(points) + "\n</gpx>\n"
    )
