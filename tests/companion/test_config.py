"""The search configuration: defaults load, and every impossible value is refused by name."""

import copy
import math
from pathlib import Path
from typing import Any

import pytest
import yaml

from avalanche import ConfigError, Geodetic, geodetic_from_ned
from companion.config import (
    ApproachSpec,
    AreaSpec,
    Limits,
    PatternSpec,
    SearchConfig,
    SensorSpec,
    default_search_path,
    load_search_config,
    parse_search_config,
)

DEFAULT_CORNERS = [[20.0, -150.0], [20.0, 150.0], [170.0, 150.0], [170.0, -150.0]]
HOME = Geodetic(47.4210, 10.9850, 2600.0)


def minimal() -> dict[str, Any]:
    return {"area": {"corners_ne_m": copy.deepcopy(DEFAULT_CORNERS)}}


def with_value(dotted: str, value: object) -> dict[str, Any]:
    data = minimal()
    section, key = dotted.split(".")
    data.setdefault(section, {})[key] = value
    return data


def test_default_file_loads_the_documented_defaults() -> None:
    config = load_search_config()
    assert config == SearchConfig(area=AreaSpec(corners_ne_m=config.area.corners_ne_m))
    assert config.sensor == SensorSpec()
    assert config.pattern == PatternSpec()
    assert config.limits == Limits()
    assert config.approach == ApproachSpec()
    assert (config.expected_victims, config.control_rate_hz, config.takeoff_alt_m) == (
        4,
        25.0,
        10.0,
    )
    assert config.setpoint_period_s == pytest.approx(0.04)
    # No overlap given: the spacing that guarantees detection (companion.detection).
    assert config.sensor.overlap_m is None
    assert config.max_depth_m == 2.5
    assert config.line_spacing_m == pytest.approx(2.0 * (config.coverage_radius_m - 1.0))
    assert 35.0 < config.line_spacing_m < 45.0


def test_an_overlap_set_by_the_team_spaces_the_lines_as_the_seed_did() -> None:
    config = parse_search_config(with_value("sensor.overlap_m", 20.0))
    assert config.line_spacing_m == 80.0
    assert default_search_path().name == "search.yaml"


def test_default_file_writes_every_default_out() -> None:
    data = yaml.safe_load(default_search_path().read_text(encoding="utf-8"))
    for section, spec in (
        ("sensor", SensorSpec()),
        ("pattern", PatternSpec()),
        ("limits", Limits()),
        ("approach", ApproachSpec()),
    ):
        given = {k: v for k, v in vars(spec).items() if v is not None}
        assert data[section] == given, section
    assert data["victims"] == {"expected": 4, "max_depth_m": 2.5}
    assert data["control"] == {"rate_hz": 25.0}
    assert data["takeoff"] == {"altitude_m": 10.0}


def test_default_area_is_the_simulators_default_world_area() -> None:
    world_path = default_search_path().parent / "world.yaml"
    if not world_path.exists():
        pytest.skip("no configs/world.yaml in this tree")
    world = yaml.safe_load(world_path.read_text(encoding="utf-8"))
    config = load_search_config()
    assert [list(c) for c in config.area.corners_ne_m or ()] == world["area"]["corners_ne_m"]
    area, terrain = config.area.resolve(HOME)
    assert area.area_m2 == pytest.approx(300.0 * 150.0)
    assert terrain.slope_deg == 0.0 and terrain.alt_m(0.0, 0.0) == HOME.alt_m


def test_absent_sections_take_the_defaults() -> None:
    config = parse_search_config(minimal())
    assert config.limits == Limits() and config.expected_victims == 4


def test_sections_with_everything_commented_out_take_the_defaults() -> None:
    data = minimal() | {"sensor": None, "limits": None, "victims": None}
    assert parse_search_config(data).sensor == SensorSpec()


@pytest.mark.parametrize(
    ("dotted", "value", "field", "words"),
    [
        ("sensor.overlap_m", 100.0, "sensor.overlap_m", "must be less than 2·range_m (100)"),
        ("sensor.overlap_m", 150.0, "sensor.overlap_m", "less than 2·range_m"),
        ("sensor.overlap_m", -1.0, "sensor.overlap_m", ">= 0"),
        # 2·50 − 1 = 99 m > the 97.98 m swath at 10 m height: stripes would go unsearched.
        ("sensor.overlap_m", 1.0, "sensor.overlap_m", "ground swath"),
        ("sensor.range_m", 0.0, "sensor.range_m", "> 0"),
        ("sensor.range_m", -50.0, "sensor.range_m", "> 0"),
        ("sensor.track_range_m", 60.0, "sensor.track_range_m", "range_m"),
        ("sensor.approach_range_m", 55.0, "sensor.approach_range_m", "track_range_m"),
        ("sensor.found_range_m", 35.0, "sensor.found_range_m", "approach_range_m"),
        ("sensor.found_range_m", 0.0, "sensor.found_range_m", "> 0"),
        ("pattern.step_m", 0.0, "pattern.step_m", "outside 0.5..50 m"),
        ("pattern.step_m", -5.0, "pattern.step_m", "outside 0.5..50 m"),
        ("pattern.altitude_m", 0.0, "pattern.altitude_m", "> 0"),
        ("pattern.altitude_m", 50.0, "pattern.altitude_m", "below sensor.range_m"),
        ("pattern.altitude_m", 45.0, "pattern.altitude_m", "not sure to be heard"),
        ("approach.signal_hold_s", 2.0, "approach.signal_hold_s", "one missed pulse"),
        ("victims.max_depth_m", -1.0, "victims.max_depth_m", "[0, 10]"),
        ("victims.max_depth_m", 250.0, "victims.max_depth_m", "[0, 10]"),
        ("victims.max_depth", 2.0, "victims.max_depth", "unknown key"),
        ("pattern.turn_radius_m", 0.0, "pattern.turn_radius_m", "> 0"),
        ("pattern.fence_margin_m", -1.0, "pattern.fence_margin_m", "> 0"),
        ("approach.offset_to_plane_m", 0.0, "approach.offset_to_plane_m", "> 0"),
        ("approach.offset_to_plane_m", 12.0, "approach.offset_to_plane_m", "pattern.altitude_m"),
        ("approach.min_speed_m_s", 3.0, "approach.min_speed_m_s", "max_speed_m_s"),
        ("approach.max_speed_m_s", 8.0, "approach.max_speed_m_s", "limits.speed_m_s"),
        ("approach.fine_search_speed_m_s", 6.0, "approach.fine_search_speed_m_s", "speed_m_s"),
        ("approach.signal_hold_s", 0.0, "approach.signal_hold_s", "> 0"),
        ("approach.speed_gain_per_s", -0.2, "approach.speed_gain_per_s", "> 0"),
        ("victims.expected", -1, "victims.expected", "whole number"),
        ("victims.expected", 2.5, "victims.expected", "whole number"),
        ("victims.expected", True, "victims.expected", "whole number"),
        ("control.rate_hz", 0.0, "control.rate_hz", "[2, 100]"),
        ("control.rate_hz", -25.0, "control.rate_hz", "[2, 100]"),
        ("control.rate_hz", 0.001, "control.rate_hz", "[2, 100]"),  # one tick per 1,000 s
        ("control.rate_hz", 150.0, "control.rate_hz", "[2, 100]"),
        ("takeoff.altitude_m", 0.0, "takeoff.altitude_m", "> 0"),
        ("limits.speed_m_s", True, "limits.speed_m_s", "expected a number"),
        ("limits.speed_m_s", "fast", "limits.speed_m_s", "expected a number"),
        ("limits.speed_m_s", "1e-3", "limits.speed_m_s", "write 1.0e-3"),
        ("limits.speed_m_s", [5.0], "limits.speed_m_s", "expected a number"),
        ("limits.speed_m_s", math.nan, "limits.speed_m_s", "finite"),
        ("limits.accel_m_s2", math.inf, "limits.accel_m_s2", "finite"),
        ("sensor.range_m", None, "sensor.range_m", "expected a number"),
        ("sensor.rnage_m", 50.0, "sensor.rnage_m", "unknown key"),
        ("limits.max_speed", 5.0, "limits.max_speed", "unknown key"),
        ("victims.count", 4, "victims.count", "unknown key"),
        ("control.rate", 25, "control.rate", "unknown key"),
    ],
)
def test_impossible_values_are_refused_naming_the_field(
    dotted: str, value: object, field: str, words: str
) -> None:
    with pytest.raises(ConfigError) as err:
        parse_search_config(with_value(dotted, value))
    assert err.value.field == field
    assert words in err.value.reason
    assert str(err.value).startswith(f"{field}: ")


@pytest.mark.parametrize("name", [f.name for f in Limits.__dataclass_fields__.values()])
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_every_limit_must_be_positive(name: str, value: float) -> None:
    with pytest.raises(ConfigError) as err:
        parse_search_config(with_value(f"limits.{name}", value))
    assert err.value.field == f"limits.{name}"


def test_the_overlap_message_reads_as_the_design_says() -> None:
    with pytest.raises(ConfigError) as err:
        parse_search_config(with_value("sensor.overlap_m", 100))
    assert str(err.value).startswith("sensor.overlap_m: 100 must be less than 2·range_m (100)")


@pytest.mark.parametrize(
    ("area", "field", "words"),
    [
        ({"corners_ne_m": [[0, 0], [0, 100], [100, 100]]}, "area.corners_ne_m", "4 corners"),
        ({"corners_ne_m": [[0, 0], [0, 100], [0, 200], [0, 300]]}, "area.corners_ne_m", ""),
        ({"corners_ne_m": [[0, 0], [100, 100], [0, 100], [100, 0]]}, "area.corners_ne_m", "cross"),
        ({"corners_ne_m": [[0, 0], [0, 100], [100, 130], [100, 0]]}, "area.corners_ne_m", ""),
        ({"corners_ne_m": [[0, 0], [0, "x"], [100, 100], [100, 0]]}, "area.corners_ne_m[1][1]", ""),
        ({"corners_ne_m": [[0, 0], [0, 1, 2], [100, 100], [100, 0]]}, "area.corners_ne_m[1]", ""),
        ({"corners_ne_m": "0,0 0,100"}, "area.corners_ne_m", "4 corners"),
        ({}, "area", "exactly one"),
        (
            {
                "corners_ne_m": DEFAULT_CORNERS,
                "corners_latlon_deg": [[47.4, 10.9]] * 4,
            },
            "area",
            "not both",
        ),
        (
            {"corners_ne_m": DEFAULT_CORNERS, "corner_alt_m": [2600, 2600, 2650, 2600]},
            "area.corner_alt_m",
            "one plane",
        ),
        (
            {"corners_ne_m": DEFAULT_CORNERS, "corner_alt_m": [2600, 2600, 2600]},
            "area.corner_alt_m",
            "4 altitudes",
        ),
        (
            {"corners_ne_m": DEFAULT_CORNERS, "corner_alt_m": [2600, 2600, True, 2600]},
            "area.corner_alt_m[2]",
            "number",
        ),
        (
            {"corners_latlon_deg": [[47.4, 10.9], [95.0, 10.9], [47.5, 11.0], [47.4, 11.0]]},
            "area.corners_latlon_deg[1]",
            "out of range",
        ),
        ({"corners_ne_m": DEFAULT_CORNERS, "corners": 4}, "area.corners", "unknown key"),
        ([1, 2, 3], "area", "mapping"),
        (None, "area", "missing"),
    ],
)
def test_bad_areas_are_refused_naming_the_field(area: object, field: str, words: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_search_config({"area": area})
    assert err.value.field == field
    assert words in err.value.reason


@pytest.mark.parametrize(
    ("data", "field"),
    [
        (None, "S.yaml"),
        ([1, 2], "S.yaml"),
        ({"sensor": {}}, "area"),
        (minimal() | {"planner": {}}, "planner"),
        (minimal() | {"sensor": 50}, "sensor"),
    ],
)
def test_bad_documents_are_refused(data: object, field: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_search_config(data, source="S.yaml")
    assert err.value.field == field


def test_the_dataclasses_validate_themselves() -> None:
    with pytest.raises(ConfigError, match=r"^sensor\.overlap_m"):
        SensorSpec(range_m=10.0, overlap_m=25.0)
    with pytest.raises(ConfigError, match=r"^limits\.jerk_m_s3"):
        Limits(jerk_m_s3=0.0)


def test_files_are_read_and_their_problems_named(tmp_path: Path) -> None:
    good = tmp_path / "search.yaml"
    good.write_text(yaml.safe_dump(minimal() | {"victims": {"expected": 2}}), encoding="utf-8")
    assert load_search_config(good).expected_victims == 2

    with pytest.raises(ConfigError) as err:
        load_search_config(tmp_path / "missing.yaml")
    assert err.value.reason == "no such file"

    twice = tmp_path / "twice.yaml"
    twice.write_text("area: {corners_ne_m: [[0,0],[0,1],[1,1],[1,0]]}\nsensor: {}\nsensor: {}\n")
    with pytest.raises(ConfigError, match="twice"):
        load_search_config(twice)

    broken = tmp_path / "broken.yaml"
    broken.write_text("area: [\n", encoding="utf-8")
    with pytest.raises(ConfigError) as err:
        load_search_config(broken)
    assert err.value.field == str(broken) and "not valid YAML" in err.value.reason


def test_aliases_are_refused_before_they_can_expand(tmp_path: Path) -> None:
    """Nine nested aliases ("billion laughs") inside a number: 10^9 items if expanded, and an
    error message that never finished. Refused at the first alias, naming the line."""
    laughs = ["a: &a [1,1,1,1,1,1,1,1,1,1]"]
    for k in range(9):
        prev, name = chr(ord("a") + k), chr(ord("b") + k)
        laughs.append(f"{name}: &{name} [{', '.join(['*' + prev] * 10)}]")
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(
        "\n".join(laughs) + "\narea: {corners_ne_m: [[0,0],[0,1],[1,1],[1,0]]}\n"
        "sensor: {range_m: *j}\n",
        encoding="utf-8",
    )
    with pytest.raises(ConfigError) as err:
        load_search_config(bomb)
    assert "aliases (*name) are not allowed" in err.value.reason
    assert "line 2" in err.value.reason
    assert len(str(err.value)) < 200


def test_latlon_corners_resolve_around_home() -> None:
    ne = [(20.0, -150.0), (20.0, 150.0), (170.0, 150.0), (170.0, -150.0)]
    latlon = [
        [geodetic_from_ned(HOME, n, e, 0.0).lat_deg, geodetic_from_ned(HOME, n, e, 0.0).lon_deg]
        for n, e in ne
    ]
    config = parse_search_config({"area": {"corners_latlon_deg": latlon}})
    area, terrain = config.area.resolve(HOME)
    for got, want in zip(area.corners_ne_m, ne, strict=True):
        assert got == pytest.approx(want, abs=1e-6)
    assert terrain.alt_m(100.0, 0.0) == HOME.alt_m


def test_latlon_corners_far_from_home_are_refused() -> None:
    far = Geodetic(HOME.lat_deg + 1.0, HOME.lon_deg, HOME.alt_m)
    latlon = [[far.lat_deg, far.lon_deg], [far.lat_deg, far.lon_deg + 0.01]]
    latlon += [[far.lat_deg + 0.01, far.lon_deg + 0.01], [far.lat_deg + 0.01, far.lon_deg]]
    config = parse_search_config({"area": {"corners_latlon_deg": latlon}})
    with pytest.raises(ConfigError) as err:
        config.area.resolve(HOME)
    assert err.value.field == "area.corners_latlon_deg[0]" and "km from home" in err.value.reason


def test_corner_altitudes_give_a_sloped_terrain_plane() -> None:
    # 50 m of rise over the 150 m from the south edge to the north edge: an 18° slope.
    data = minimal()
    data["area"]["corner_alt_m"] = [2600.0, 2600.0, 2650.0, 2650.0]
    area, terrain = parse_search_config(data).area.resolve(HOME)
    assert terrain.slope_deg == pytest.approx(math.degrees(math.atan(50.0 / 150.0)))
    for (n, e), alt in zip(area.corners_ne_m, data["area"]["corner_alt_m"], strict=True):
        assert terrain.alt_m(n, e) == pytest.approx(alt)
