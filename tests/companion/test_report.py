"""The mission's outputs, as the rescue team and their map tools read them.

A mission is flown once (a scripted vehicle over two buried transmitters) and reported with
and without the simulator's truth file; the files are then read back the way their users'
tools would: JSON, GeoJSON, KML and GPX (XML), a QGroundControl plan, a PNG, the table.
"""

import dataclasses
import itertools
import json
import logging
import math
import pathlib
import xml.etree.ElementTree as ET
from typing import Any

import pytest

from avalanche import Geodetic, Parallelogram, TerrainPlane
from companion.exports import MapData, geojson, kml
from companion.mission import Outcome, Phase
from companion.report import (
    MissionReport,
    PlotData,
    TruthError,
    VictimReport,
    load_truth,
    table,
    write_atomic,
    write_json,
    write_outputs,
)
from companion.runner import build_report, finish
from sitl.world import World, write_truth
from tests.companion.scripted import HOME, WIDE_AREA, Flight, buried, fly_over, search_config

TOP_KEYS = {
    "seed": (int, type(None)),
    "outcome": str,
    "expected_victims": int,
    "found": int,
    "mission_time_s": float,
    "path_length_m": float,
    "coverage_fraction": float,
    "fault": (str, type(None)),
    "holes": list,
    "uncertainty": str,
    "victims": list,
}
VICTIM_KEYS = {
    "id": int,
    "estimate_ned_m": list,
    "lat_deg": float,
    "lon_deg": float,
    "alt_m": float,
    "uncertainty_m": float,
    "sigma_ned_m": list,
    "time_found_s": float,
    "truth_ned_m": (list, type(None)),
    "error_m": (dict, type(None)),
    "error_own_m": (dict, type(None)),
}
KML_NS = {"k": "http://www.opengis.net/kml/2.2"}


@pytest.fixture(scope="module")
def flight() -> Flight:
    """Two victims expected and found (channels 3 and 5)."""
    transmitters = [
        buried((60.0, 40.0), 0.5, (0.0, 0.0, 1.0), channel=3),
        buried((45.0, -30.0), 1.0, (0.6, 0.8, 0.0), channel=5),
    ]
    return fly_over(search_config(WIDE_AREA, expected=2), transmitters)


@pytest.fixture(scope="module")
def truth_file(flight: Flight, tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    """The simulator's truth.json for the flight, listed in the opposite order of finding."""
    found = [v.channel for v in flight.mission.victims]
    world = World(
        home=HOME,
        area=Parallelogram.from_corners(WIDE_AREA),
        terrain=TerrainPlane.flat(HOME.alt_m),
        transmitters=tuple(sorted(flight.transmitters, key=lambda t: -found.index(t.channel))),
    )
    path = tmp_path_factory.mktemp("sitl") / "truth.json"
    write_truth(world, path)
    return path


def written(flight: Flight, out: pathlib.Path, truth: pathlib.Path | None) -> dict[str, Any]:
    finish(flight.mission, out, seed=7, truth_path=truth)
    data: dict[str, Any] = json.loads((out / "report.json").read_text())
    return data


def check_types(data: dict[str, Any], spec: dict[str, Any]) -> None:
    assert set(data) == set(spec)
    for key, kind in spec.items():
        assert isinstance(data[key], kind), (key, data[key])
        assert not isinstance(data[key], bool), key


@pytest.mark.parametrize("with_truth", [False, True], ids=["real-flight", "simulation"])
def test_report_json_has_exactly_the_documented_shape(
    flight: Flight, truth_file: pathlib.Path, tmp_path: pathlib.Path, with_truth: bool
) -> None:
    data = written(flight, tmp_path, truth_file if with_truth else None)
    check_types(data, TOP_KEYS)
    assert data["seed"] == 7
    assert data["outcome"] == Outcome.ALL_FOUND.value
    assert data["outcome"] in {o.value for o in Outcome}
    assert (data["expected_victims"], data["found"]) == (2, len(data["victims"])) == (2, 2)
    assert 0.0 <= data["coverage_fraction"] <= 1.0
    m = flight.mission
    assert m.mission_start_s is not None and m.mission_end_s is not None
    assert data["mission_time_s"] == pytest.approx(m.mission_end_s - m.mission_start_s, abs=0.01)
    track = m.record.track
    flown = sum(math.dist(a[1:], b[1:]) for a, b in itertools.pairwise(track))
    assert data["path_length_m"] == pytest.approx(flown, abs=0.1)
    for v, found in zip(data["victims"], m.victims, strict=True):
        check_types(v, VICTIM_KEYS)
        assert v["id"] == found.id
        assert len(v["estimate_ned_m"]) == 3
        assert all(isinstance(c, float) for c in v["estimate_ned_m"])
        assert v["time_found_s"] == pytest.approx(found.time_found_s - m.mission_start_s, abs=0.01)
        assert 0.0 < v["time_found_s"] <= data["mission_time_s"]
        if not with_truth:
            assert v["truth_ned_m"] is None and v["error_m"] is None


def test_errors_are_computed_against_the_truth_of_the_same_channel(
    flight: Flight, truth_file: pathlib.Path, tmp_path: pathlib.Path
) -> None:
    data = written(flight, tmp_path, truth_file)
    by_channel = {t.channel: t.pos_ned_m for t in flight.transmitters}
    listed = [t["channel"] for t in json.loads(truth_file.read_text())["transmitters"]]
    assert listed == [v.channel for v in flight.mission.victims][::-1]
    for v, found in zip(data["victims"], flight.mission.victims, strict=True):
        truth = by_channel[found.channel]
        assert v["truth_ned_m"] == pytest.approx(truth, abs=1e-3)
        d = [a - b for a, b in zip(v["estimate_ned_m"], truth, strict=True)]
        err = v["error_m"]
        assert set(err) == {"l1", "horizontal", "euclidean"}
        assert err["l1"] == pytest.approx(sum(abs(x) for x in d), abs=2e-3)
        assert err["horizontal"] == pytest.approx(math.hypot(d[0], d[1]), abs=2e-3)
        assert err["euclidean"] == pytest.approx(math.sqrt(sum(x * x for x in d)), abs=2e-3)
        assert err["horizontal"] <= err["euclidean"] <= err["l1"]
        assert err["l1"] < 0.653  # the seed's mean, on this easy ground


def test_a_truth_for_other_channels_leaves_those_victims_unevaluated(
    flight: Flight, tmp_path: pathlib.Path
) -> None:
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps({"transmitters": [{"channel": 3, "pos_ned_m": [60, 40, 0.5]}]}))
    data = written(flight, tmp_path, truth)
    by_id = {v.id: v.channel for v in flight.mission.victims}
    for v in data["victims"]:
        if by_id[v["id"]] == 3:
            assert v["truth_ned_m"] == [60.0, 40.0, 0.5] and v["error_m"] is not None
        else:
            assert v["truth_ned_m"] is None and v["error_m"] is None


def test_the_truth_is_compared_in_the_frame_of_the_vehicles_home(truth_file: pathlib.Path) -> None:
    """A vehicle's home need not be the world's to the centimetre (ArduCopter's SITL sits 0.10 m
    above its --home altitude): the truth then comes from its latitude, longitude and altitude
    in the estimates' frame, not from its NED about the world's home."""
    world_frame = load_truth(truth_file)
    same = load_truth(truth_file, HOME)
    shifted = load_truth(truth_file, Geodetic(HOME.lat_deg, HOME.lon_deg, HOME.alt_m + 0.1))
    assert world_frame.keys() == same.keys() == shifted.keys()
    for channel, (n, e, d) in world_frame.items():
        assert same[channel] == pytest.approx((n, e, d), abs=1e-6)
        assert shifted[channel] == pytest.approx((n, e, d + 0.1), abs=1e-6)


@pytest.mark.parametrize(
    "content",
    [
        "not json at all",
        '{"transmitters": [{"channel": 1}]}',
        '{"transmitters": [{"channel": "one", "pos_ned_m": [1, 2, 3]}]}',
        '{"transmitters": [{"channel": 1, "pos_ned_m": [1, 2]}]}',
        "[]",
        None,
    ],
    ids=["not-json", "no-position", "bad-channel", "short-position", "not-a-mapping", "missing"],
)
def test_a_bad_truth_file_is_a_one_line_message_and_the_report_is_still_written(
    flight: Flight,
    tmp_path: pathlib.Path,
    caplog: pytest.LogCaptureFixture,
    content: str | None,
) -> None:
    truth = tmp_path / "truth.json"
    if content is not None:
        truth.write_text(content)
    with pytest.raises(TruthError) as err:
        load_truth(truth)
    message = str(err.value)
    assert message.startswith(str(truth)) and "\n" not in message
    with caplog.at_level(logging.WARNING, logger="companion.runner"):
        report, _ = build_report(flight.mission, seed=1, truth_path=truth)
    (record,) = [r for r in caplog.records if r.name == "companion.runner"]
    assert message in record.getMessage()
    assert record.exc_info is None  # a message, not a traceback
    assert all(v.truth_ned_m is None for v in report.victims)
    out = tmp_path / "run"
    out.mkdir()
    data = written(flight, out, truth)
    assert data["found"] == 2 and all(v["error_m"] is None for v in data["victims"])


# --- files for people and map tools ------------------------------------------------------------


@pytest.fixture(scope="module")
def outputs(
    flight: Flight, truth_file: pathlib.Path, tmp_path_factory: pytest.TempPathFactory
) -> pathlib.Path:
    out = tmp_path_factory.mktemp("run")
    finish(flight.mission, out, seed=1, truth_path=truth_file)
    return out


def test_the_geojson_is_a_feature_collection_of_lon_lat_alt_points(
    flight: Flight, outputs: pathlib.Path
) -> None:
    data = json.loads((outputs / "victims.geojson").read_text())
    assert data["type"] == "FeatureCollection"
    points = [f for f in data["features"] if f["geometry"]["type"] == "Point"]
    polygons = [f for f in data["features"] if f["geometry"]["type"] == "Polygon"]
    (area,) = [f for f in polygons if f["properties"]["name"] == "Search area"]
    holes = [f for f in polygons if f["properties"]["name"].startswith("Hole")]
    assert len(holes) == len(json.loads((outputs / "report.json").read_text())["holes"])
    assert len(points) == len(flight.mission.victims)
    for f, v in zip(points, flight.mission.victims, strict=True):
        assert f["type"] == "Feature"
        lon, lat, alt = f["geometry"]["coordinates"]  # RFC 7946: longitude first
        # 7 decimals (about 1 cm), heights to the centimetre.
        assert (lon, lat) == pytest.approx((v.geodetic.lon_deg, v.geodetic.lat_deg), abs=1e-7)
        assert alt == pytest.approx(v.geodetic.alt_m, abs=0.005)
        assert 10.9 < lon < 11.1 and 47.4 < lat < 47.5  # near home, not swapped
        assert f["properties"]["id"] == v.id and f["properties"]["channel"] == v.channel
    (ring,) = area["geometry"]["coordinates"]
    assert len(ring) == 5 and ring[0] == ring[-1]  # a closed linear ring
    assert all(10.9 < lon < 11.1 and 47.4 < lat < 47.5 for lon, lat in ring)


def test_the_kml_parses_with_the_victims_on_the_ground_home_track_and_area(
    flight: Flight, outputs: pathlib.Path
) -> None:
    root = ET.fromstring((outputs / "victims.kml").read_bytes())
    assert root.tag == "{http://www.opengis.net/kml/2.2}kml"
    marks = root.findall("k:Document/k:Placemark", KML_NS)
    names = [m.findtext("k:name", namespaces=KML_NS) for m in marks]
    victims = flight.mission.victims
    assert names[: len(victims) + 3] == [f"Victim {v.id}" for v in victims] + [
        "Home",
        "Search area",
        "Flown track",
    ]
    assert all(n is not None and n.startswith("Hole") for n in names[len(victims) + 3 :])
    for mark, v in zip(marks, victims, strict=False):
        point = mark.find("k:Point", KML_NS)
        assert point is not None
        # Clamped to the ground: under the snow, Google Earth would hide it.
        assert point.findtext("k:altitudeMode", namespaces=KML_NS) == "clampToGround"
        coords = point.findtext("k:coordinates", namespaces=KML_NS)
        assert coords is not None
        lon, lat, _ = coords.split(",")
        assert len(lon.split(".")[1]) == len(lat.split(".")[1]) == 7
        assert (float(lon), float(lat)) == pytest.approx(
            (v.geodetic.lon_deg, v.geodetic.lat_deg), abs=1e-7
        )
        assert f"channel {v.channel}" in (mark.findtext("k:description", namespaces=KML_NS) or "")
    track = marks[len(victims) + 2].findtext("k:LineString/k:coordinates", namespaces=KML_NS)
    assert track is not None and len(track.split()) > 20


def test_the_qgroundcontrol_plan_has_the_victims_as_rally_points_and_the_area_as_fence(
    flight: Flight, outputs: pathlib.Path
) -> None:
    plan = json.loads((outputs / "victims.plan").read_text())
    assert (plan["fileType"], plan["version"], plan["groundStation"]) == (
        "Plan",
        1,
        "QGroundControl",
    )
    assert plan["mission"]["items"] == []  # nothing to fly by mistake
    points = plan["rallyPoints"]["points"]
    assert plan["rallyPoints"]["version"] == 2 and len(points) == len(flight.mission.victims)
    for (lat, lon, alt), v in zip(points, flight.mission.victims, strict=True):
        assert (lat, lon) == pytest.approx((v.geodetic.lat_deg, v.geodetic.lon_deg), abs=1e-7)
        assert alt == pytest.approx(v.geodetic.alt_m, abs=0.01)
    (fence,) = plan["geoFence"]["polygons"]
    assert fence["inclusion"] is True and len(fence["polygon"]) == 4
    assert all(47.4 < lat < 47.5 and 10.9 < lon < 11.1 for lat, lon in fence["polygon"])


def test_the_gpx_has_one_waypoint_per_victim(flight: Flight, outputs: pathlib.Path) -> None:
    ns = {"g": "http://www.topografix.com/GPX/1/1"}
    root = ET.fromstring((outputs / "victims.gpx").read_bytes())
    assert root.tag == "{http://www.topografix.com/GPX/1/1}gpx" and root.get("version") == "1.1"
    wpts = root.findall("g:wpt", ns)
    assert [w.findtext("g:name", namespaces=ns) for w in wpts] == [
        f"Victim {v.id}" for v in flight.mission.victims
    ]
    for w, v in zip(wpts, flight.mission.victims, strict=True):
        lat, lon = float(w.get("lat", "nan")), float(w.get("lon", "nan"))
        assert (lat, lon) == pytest.approx((v.geodetic.lat_deg, v.geodetic.lon_deg), abs=1e-7)


def test_the_plot_is_a_png(outputs: pathlib.Path) -> None:
    data = (outputs / "mission.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 10_000


def test_the_table_lists_every_victim(
    flight: Flight, truth_file: pathlib.Path, tmp_path: pathlib.Path
) -> None:
    result = finish(flight.mission, tmp_path, seed=1, truth_path=truth_file)
    text = table(result.report)
    lines = text.strip().splitlines()
    assert lines[0].startswith("Outcome ALL_FOUND: 2 of 2 victims found")
    assert "err L1" in lines[1]
    for v in flight.mission.victims:
        (row,) = [ln for ln in lines if ln.split()[:2] == [str(v.id), str(v.channel)]]
        assert f"{v.geodetic.lat_deg:.6f}" in row and f"{v.geodetic.lon_deg:.6f}" in row
    assert lines[-1].startswith("mean L1 error")


def victim(i: int, truth: tuple[float, float, float] | None = None) -> VictimReport:
    return VictimReport(
        i, i, (10.0 * i, 5.0, 1.0), Geodetic(47.42, 10.98, 2599.0), 0.3, 60.0 * i, None, truth
    )


def report(*victims: VictimReport) -> MissionReport:
    return MissionReport(1, "AREA_COVERED", 3, 300.0, 1500.0, 0.97, victims)


def test_the_table_of_a_real_flight_has_no_error_columns_and_lists_no_victim_twice() -> None:
    text = table(report(victim(1), victim(2)))
    assert "err" not in text
    assert text.splitlines()[0].startswith("Outcome AREA_COVERED: 2 of 3 victims found")
    assert len(text.splitlines()) == 5  # outcome, header, two victims, what r95 is
    assert "95 %" in text.splitlines()[-1]
    assert table(report()).splitlines() == [
        "Outcome AREA_COVERED: 0 of 3 victims found, 300 s, 1500 m flown, coverage 97 %"
    ]
    # expected 0: the whole area, for however many there are (not "1 of 0").
    whole = dataclasses.replace(report(victim(1)), expected_victims=0)
    assert table(whole).startswith("Outcome AREA_COVERED: 1 victim found, 300 s")


def test_map_files_without_an_area_hold_just_the_victims() -> None:
    r = report(victim(1, (10.0, 5.0, 1.5)))
    assert [f["geometry"]["type"] for f in geojson(r, None)["features"]] == ["Point"]
    assert len(geojson(r, MapData(HOME))["features"]) == 1
    root = ET.fromstring(kml(r, None))
    assert len(root.findall("k:Document/k:Placemark", KML_NS)) == 1


# --- atomic writes ---------------------------------------------------------------------------


def test_a_failing_writer_leaves_the_previous_file_and_no_temporary(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "report.json"
    write_json(path, {"outcome": "ALL_FOUND"})
    before = path.read_text()

    def disk_full(p: pathlib.Path) -> None:
        p.write_text('{"outcome": "ALL_FO')  # half of it, then the disk is full
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError, match="No space left"):
        write_atomic(path, disk_full)
    assert path.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]


def test_an_unserialisable_report_leaves_the_previous_one(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "report.json"
    write_json(path, {"found": 1})
    with pytest.raises(TypeError):
        write_json(path, {"found": object()})
    assert json.loads(path.read_text()) == {"found": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]


def test_outputs_replace_the_previous_run_and_leave_no_temporaries(tmp_path: pathlib.Path) -> None:
    area = Parallelogram.from_corners(WIDE_AREA)
    plot = PlotData(area, [(10.0, -60.0), (10.0, 60.0)], [(0.0, 0.0), (10.0, 0.0)], [])
    write_outputs(tmp_path, report(victim(1), victim(2)), HOME, plot)
    write_outputs(tmp_path, report(victim(1)), HOME, plot)
    assert json.loads((tmp_path / "report.json").read_text())["found"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "mission.png",
        "report.json",
        "victims.geojson",
        "victims.gpx",
        "victims.kml",
        "victims.plan",
    ]
    # Readable by other tools and users (a bare temporary file would be 0600).
    assert (tmp_path / "report.json").stat().st_mode & 0o777 == 0o644


def test_the_flight_phases_are_in_the_report_times(flight: Flight) -> None:
    """time_found_s counts from arming, as the mission clock a rescuer reads."""
    report_, _ = build_report(flight.mission, seed=None, truth_path=None)
    armed = flight.at(Phase.TAKEOFF)
    for v, found in zip(report_.victims, flight.mission.victims, strict=True):
        assert v.time_found_s == pytest.approx(found.time_found_s - armed)
