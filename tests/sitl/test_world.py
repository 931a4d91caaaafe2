"""The avalanche world: world.yaml parsing and validation, transmitter placement, truth file."""

import copy
import dataclasses
import json
import math
import os
import pathlib
from typing import Any

import numpy as np
import pytest
import yaml

from avalanche import ConfigError, Geodetic, geodetic_from_ned
from sitl import world as world_mod
from sitl.world import (
    REALISM,
    ArvaSettings,
    EstimatorNoise,
    GpsNoise,
    Transmitter,
    Wind,
    World,
    build_world,
    default_world_path,
    load_world_config,
    parse_world_config,
    truth_dict,
    write_truth,
)

HOME = {"lat_deg": 47.4210, "lon_deg": 10.9850, "alt_m": 2600.0}
CORNERS = [[20.0, -150.0], [20.0, 150.0], [170.0, 150.0], [170.0, -150.0]]


def base() -> dict[str, Any]:
    """A valid world document, the shape of configs/world.yaml."""
    return {
        "home": dict(HOME),
        "area": {"corners_ne_m": copy.deepcopy(CORNERS)},
        "transmitters": {"count": 4, "depth_m": [0.5, 2.0]},
    }


def sloped_alts(grad_n: float, grad_e: float) -> list[float]:
    """Corner altitudes of the plane alt = 2600 + grad_n·n + grad_e·e."""
    return [2600.0 + grad_n * n + grad_e * e for n, e in CORNERS]


def edited(path: str, value: object) -> dict[str, Any]:
    """``base()`` with one dotted key set (or deleted, for value ``DELETE``)."""
    data = base()
    *parents, last = path.split(".")
    node = data
    for key in parents:
        node = node.setdefault(key, {})
    if value is DELETE:
        del node[last]
    else:
        node[last] = value
    return data


DELETE = object()


# -- the default file --------------------------------------------------------------------------


def test_default_world_loads_as_documented() -> None:
    config = load_world_config()
    assert default_world_path() == pathlib.Path(world_mod.__file__).resolve().parents[1] / (
        "configs/world.yaml"
    )
    assert config.home == Geodetic(47.4210, 10.9850, 2600.0)
    assert config.area.corners_ne_m == tuple(tuple(c) for c in CORNERS)
    assert config.area.area_m2 == pytest.approx(300.0 * 150.0)
    assert config.terrain.slope_deg == 0.0
    assert config.terrain.alt_m(0.0, 0.0) == 2600.0
    assert config.transmitter_count == 4
    assert config.depth_range_m == (0.5, 2.0)
    assert config.explicit == ()
    assert config.arva == ArvaSettings()
    assert config.wind == Wind()
    assert config.gps == GpsNoise()
    # home is south of the debris: the drone launches from its edge
    assert not config.area.contains(0.0, 0.0)
    assert config.area.distance_outside_m(0.0, 0.0) == pytest.approx(20.0)


def test_default_world_builds_four_buried_transmitters() -> None:
    world = build_world(load_world_config(), np.random.default_rng(0))
    assert [t.channel for t in world.transmitters] == [1, 2, 3, 4]
    for t in world.transmitters:
        n, e, d = t.pos_ned_m
        assert world.area.contains(n, e)
        assert 0.5 <= t.depth_m <= 2.0
        assert d == pytest.approx(t.depth_m)  # flat terrain at home altitude
        assert world.ground_down_m(n, e) == 0.0
        assert 0.5 <= t.period_s <= 1.3
        assert 0.0 <= t.first_pulse_s < t.period_s
        assert math.fsum(v * v for v in t.moment_ned) == pytest.approx(1.0)


# -- refused configurations ----------------------------------------------------------------------


BAD_CONFIGS = {
    "unknown top-level key": (edited("weather", {}), "weather"),
    "unknown area key": (edited("area.corner_alts", [1, 2, 3, 4]), "area.corner_alts"),
    "unknown arva key": (edited("arva.gain", 2.0), "arva.gain"),
    "unknown explicit key": (
        edited(
            "transmitters.explicit",
            [{"ne_m": [50, 0], "depth_m": 1.0, "moment_ned": [1, 0, 0], "colour": "red"}],
        ),
        "transmitters.explicit[0].colour",
    ),
    "not a mapping": ([1, 2, 3], "world.yaml"),
    "empty document": (None, "world.yaml"),
    "missing home": (edited("home", DELETE), "home"),
    "missing home altitude": (edited("home.alt_m", DELETE), "home.alt_m"),
    "latitude out of range": (edited("home.lat_deg", 95.0), "home.lat_deg"),
    "longitude out of range": (edited("home.lon_deg", -190.0), "home.lon_deg"),
    "3 corners": (edited("area.corners_ne_m", CORNERS[:3]), "area.corners_ne_m"),
    "crossed corners": (
        edited("area.corners_ne_m", [CORNERS[0], CORNERS[2], CORNERS[1], CORNERS[3]]),
        "area.corners_ne_m",
    ),
    "not a parallelogram": (
        edited("area.corners_ne_m", [CORNERS[0], CORNERS[1], [170.0, 160.0], CORNERS[3]]),
        "area.corners_ne_m",
    ),
    "text in a corner": (
        edited("area.corners_ne_m", [CORNERS[0], CORNERS[1], ["x", 150.0], CORNERS[3]]),
        "area.corners_ne_m[2][0]",
    ),
    "both corner forms": (
        edited("area.corners_latlon_deg", [[47.42, 10.98]] * 4),
        "area",
    ),
    "no corners": (edited("area.corners_ne_m", DELETE), "area"),
    "slope over 45 degrees": (
        edited("area.corner_alt_m", sloped_alts(1.2, 0.0)),
        "area.corner_alt_m",
    ),
    "non-coplanar corner altitudes": (
        edited("area.corner_alt_m", [2600.0, 2600.0, 2600.0, 2610.0]),
        "area.corner_alt_m",
    ),
    "home off the terrain plane": (edited("area.corner_alt_m", [2610.0] * 4), "home.alt_m"),
    "explicit transmitter outside the area": (
        edited(
            "transmitters.explicit", [{"ne_m": [0, 0], "depth_m": 1.0, "moment_ned": [1, 0, 0]}]
        ),
        "transmitters.explicit[0].ne_m",
    ),
    "explicit negative depth": (
        edited(
            "transmitters.explicit", [{"ne_m": [50, 0], "depth_m": -1.0, "moment_ned": [1, 0, 0]}]
        ),
        "transmitters.explicit[0].depth_m",
    ),
    "explicit zero moment": (
        edited(
            "transmitters.explicit", [{"ne_m": [50, 0], "depth_m": 1.0, "moment_ned": [0, 0, 0]}]
        ),
        "transmitters.explicit[0].moment_ned",
    ),
    "explicit period outside EN 300 718": (
        edited(
            "transmitters.explicit",
            [{"ne_m": [50, 0], "depth_m": 1.0, "moment_ned": [0, 0, 1], "period_s": 3.0}],
        ),
        "transmitters.explicit[0].period_s",
    ),
    "empty explicit list": (edited("transmitters.explicit", []), "transmitters.explicit"),
    "negative depth range": (edited("transmitters.depth_m", [-0.5, 2.0]), "transmitters.depth_m"),
    "inverted depth range": (edited("transmitters.depth_m", [2.0, 0.5]), "transmitters.depth_m"),
    "bool count": (edited("transmitters.count", True), "transmitters.count"),
    "fractional count": (edited("transmitters.count", 2.5), "transmitters.count"),
    "negative count": (edited("transmitters.count", -1), "transmitters.count"),
    "missing count": (edited("transmitters.count", DELETE), "transmitters.count"),
    "negative range": (edited("arva.range_m", -50.0), "arva.range_m"),
    "fine range beyond range": (edited("arva.fine_range_m", 60.0), "arva.fine_range_m"),
    "negative relative noise": (edited("arva.relative_noise", -0.1), "arva.relative_noise"),
    "number as text": (edited("arva.range_m", "5e1"), "arva.range_m"),
    "infinite range": (edited("arva.range_m", math.inf), "arva.range_m"),
    "negative wind": (edited("wind.speed_m_s", -3.0), "wind.speed_m_s"),
    "zero gps correlation time": (edited("gps.tau_s", 0.0), "gps.tau_s"),
}


@pytest.mark.parametrize("data, field", BAD_CONFIGS.values(), ids=BAD_CONFIGS.keys())
def test_bad_config_names_the_field(data: object, field: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_world_config(data)
    assert info.value.field == field
    message = str(info.value)
    assert message.startswith(f"{field}: ")
    assert "\n" not in message
    assert len(info.value.reason) > 5


def test_home_off_plane_says_by_how_much_and_what_the_plane_gives() -> None:
    with pytest.raises(ConfigError) as info:
        parse_world_config(edited("area.corner_alt_m", [2610.0] * 4))
    assert "10.00 m below" in info.value.reason
    assert "2610.00 m" in info.value.reason


def test_home_within_a_metre_of_the_plane_is_accepted() -> None:
    data = edited("area.corner_alt_m", [2600.6] * 4)
    assert parse_world_config(data).terrain.alt_m(0.0, 0.0) == pytest.approx(2600.6)


@pytest.mark.parametrize(
    "text, needle",
    [
        ("home: {lat_deg: 47.4\n  area: [", "not valid YAML"),
        ("home: {lat_deg: 1, lon_deg: 2, alt_m: 3}\nhome: {lat_deg: 1}\n", "twice"),
    ],
    ids=["syntax error", "duplicate key"],
)
def test_unreadable_yaml_is_a_config_error_naming_the_file(
    tmp_path: pathlib.Path, text: str, needle: str
) -> None:
    path = tmp_path / "w.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_world_config(path)
    assert info.value.field == str(path)
    assert needle in info.value.reason
    assert "\n" not in str(info.value)


def test_missing_file_is_a_config_error(tmp_path: pathlib.Path) -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_world_config(tmp_path / "absent.yaml")


def test_optional_sections_left_empty_take_the_defaults(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "w.yaml"
    path.write_text(yaml.safe_dump(base()) + "arva:\nwind:\ngps:\n")
    config = load_world_config(path)
    assert (config.arva, config.wind, config.gps) == (ArvaSettings(), Wind(), GpsNoise())


def test_arva_noise_floor_can_be_switched_off() -> None:
    config = parse_world_config(edited("arva.noise_floor_range_m", math.inf))
    assert config.arva.noise_floor_range_m == math.inf


# -- geometry ----------------------------------------------------------------------------------


def test_latlon_corners_equal_the_ne_corners_converted() -> None:
    home = Geodetic(**HOME)
    latlon = []
    for n, e in CORNERS:
        g = geodetic_from_ned(home, n, e, 0.0)
        latlon.append([g.lat_deg, g.lon_deg])
    # 20 m north of home is 20 / 111.3 km of a degree of latitude
    assert latlon[0][0] - HOME["lat_deg"] == pytest.approx(20.0 / 111_319.5, rel=1e-3)
    data = base()
    data["area"] = {"corners_latlon_deg": latlon}
    from_latlon = parse_world_config(data).area.corners_ne_m
    from_ne = parse_world_config(base()).area.corners_ne_m
    for (n1, e1), (n2, e2) in zip(from_latlon, from_ne, strict=True):
        assert math.hypot(n1 - n2, e1 - e2) < 1e-6


def test_transmitters_lie_inside_the_area_at_their_depth_below_a_sloped_plane() -> None:
    grad_n, grad_e = 0.3, -0.1  # 17.5° slope rising to the north-west
    data = edited("area.corner_alt_m", sloped_alts(grad_n, grad_e))
    data["transmitters"] = {"count": 200, "depth_m": [0.5, 3.0]}
    world = build_world(parse_world_config(data), np.random.default_rng(4))
    assert world.terrain.slope_deg == pytest.approx(math.degrees(math.atan(math.hypot(0.3, 0.1))))
    assert len(world.transmitters) == 200
    for t in world.transmitters:
        n, e, d = t.pos_ned_m
        assert 20.0 <= n <= 170.0 and -150.0 <= e <= 150.0
        surface_alt_m = 2600.0 + grad_n * n + grad_e * e
        assert world.ground_down_m(n, e) == pytest.approx(2600.0 - surface_alt_m, abs=1e-6)
        assert 2600.0 - d == pytest.approx(surface_alt_m - t.depth_m, abs=1e-6)
        assert 0.5 <= t.depth_m <= 3.0


def test_random_transmitters_are_uniform_over_the_area_with_isotropic_moments() -> None:
    data = edited("transmitters.count", 1000)
    world = build_world(parse_world_config(data), np.random.default_rng(11))
    pos = np.array([t.pos_ned_m for t in world.transmitters])
    moments = np.array([t.moment_ned for t in world.transmitters])
    periods = np.array([t.period_s for t in world.transmitters])
    # uniform over 150 m × 300 m: mean at the centre, std = side / √12
    assert pos[:, 0].mean() == pytest.approx(95.0, abs=5.0)
    assert pos[:, 1].mean() == pytest.approx(0.0, abs=10.0)
    assert pos[:, 0].std() == pytest.approx(150.0 / math.sqrt(12), rel=0.1)
    assert pos[:, 1].std() == pytest.approx(300.0 / math.sqrt(12), rel=0.1)
    # uniform on the sphere: zero mean, each squared component 1/3 on average
    np.testing.assert_allclose(moments.mean(axis=0), 0.0, atol=0.1)
    np.testing.assert_allclose((moments**2).mean(axis=0), 1.0 / 3.0, atol=0.05)
    assert periods.min() >= 0.5 and periods.max() <= 1.3
    assert periods.mean() == pytest.approx(0.9, abs=0.03)


def test_explicit_transmitters_replace_count() -> None:
    data = edited(
        "transmitters.explicit",
        [
            {"ne_m": [60, -40], "depth_m": 1.0, "moment_ned": [2, 0, 0]},
            {"ne_m": [120, 80], "depth_m": 0.0, "moment_ned": [0, 3, 4], "period_s": 1.1},
        ],
    )
    config = parse_world_config(data)
    assert config.transmitter_count == 2  # the list replaces count: 4
    world = build_world(config, np.random.default_rng(0))
    first, second = world.transmitters
    assert (first.channel, second.channel) == (1, 2)
    assert first.pos_ned_m == (60.0, -40.0, 1.0)
    assert first.moment_ned == (1.0, 0.0, 0.0)
    assert 0.5 <= first.period_s <= 1.3
    assert second.pos_ned_m == (120.0, 80.0, 0.0)
    assert second.moment_ned == pytest.approx((0.0, 0.6, 0.8))
    assert second.period_s == 1.1


def test_zero_transmitters_is_a_valid_world() -> None:
    world = build_world(
        parse_world_config(edited("transmitters.count", 0)), np.random.default_rng()
    )
    assert world.transmitters == ()


def test_same_seed_same_world_other_seed_other_world() -> None:
    config = load_world_config()
    a = build_world(config, np.random.default_rng(42))
    b = build_world(config, np.random.default_rng(42))
    c = build_world(config, np.random.default_rng(43))
    assert a == b
    assert a.transmitters != c.transmitters


def test_world_refuses_a_transmitter_outside_the_area_or_off_its_depth() -> None:
    config = load_world_config()
    outside = Transmitter(1, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0), 1.0, 1.0, 0.0)
    with pytest.raises(ConfigError, match="outside the area"):
        World(config.home, config.area, config.terrain, (outside,))
    shallow = Transmitter(1, (50.0, 0.0, 0.2), (1.0, 0.0, 0.0), 1.0, 1.0, 0.0)
    with pytest.raises(ConfigError, match="below the terrain"):
        World(config.home, config.area, config.terrain, (shallow,))


def test_transmitter_refuses_a_non_unit_moment() -> None:
    with pytest.raises(ConfigError, match="unit vector"):
        Transmitter(1, (50.0, 0.0, 1.0), (2.0, 0.0, 0.0), 1.0, 1.0, 0.0)


# -- the truth file ----------------------------------------------------------------------------


def test_truth_file_is_valid_json_with_the_ground_truth(tmp_path: pathlib.Path) -> None:
    world = build_world(load_world_config(), np.random.default_rng(3))
    path = tmp_path / "truth.json"
    write_truth(world, path)
    truth = json.loads(path.read_text())
    assert truth == json.loads(json.dumps(truth_dict(world)))
    assert truth["home"] == HOME
    assert truth["area"]["corners_ne_m"] == CORNERS
    assert truth["terrain"]["slope_deg"] == 0.0
    assert [t["channel"] for t in truth["transmitters"]] == [1, 2, 3, 4]
    for entry, t in zip(truth["transmitters"], world.transmitters, strict=True):
        assert entry["pos_ned_m"] == list(t.pos_ned_m)
        assert entry["moment_ned"] == list(t.moment_ned)
        assert entry["depth_m"] == t.depth_m
        assert entry["period_s"] == t.period_s
        geo = geodetic_from_ned(world.home, *t.pos_ned_m)
        assert (entry["lat_deg"], entry["lon_deg"], entry["alt_m"]) == (
            geo.lat_deg,
            geo.lon_deg,
            geo.alt_m,
        )
        assert entry["alt_m"] == pytest.approx(2600.0 - t.depth_m)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["truth.json"]  # no temporary left


def test_truth_file_is_replaced_atomically(
    tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = load_world_config()
    path = tmp_path / "truth.json"
    write_truth(build_world(config, np.random.default_rng(1)), path)
    before = path.read_text()

    def failing_replace(src: object, dst: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk full"):
        write_truth(build_world(config, np.random.default_rng(2)), path)
    assert path.read_text() == before  # the old file is intact, never half-written
    assert sorted(p.name for p in tmp_path.iterdir()) == ["truth.json"]

    monkeypatch.undo()
    write_truth(build_world(config, np.random.default_rng(2)), path)
    assert path.read_text() != before


# --- realism profiles -------------------------------------------------------------------------


def test_the_default_world_is_realistic() -> None:
    config = load_world_config()
    assert config.realism == "realistic"
    assert (config.wind, config.gps, config.estimator) == (Wind(), GpsNoise(), EstimatorNoise())
    assert config.gps.horizontal_m == 0.8 and config.estimator.heading_deg == 2.0


def test_the_ideal_world_has_no_errors_and_no_wind() -> None:
    config = parse_world_config({"realism": "ideal", **base()})
    assert config.wind.speed_m_s == config.wind.gust_m_s == 0.0
    assert config.gps.horizontal_m == config.gps.vertical_m == config.gps.latency_s == 0.0
    e = config.estimator
    assert e.attitude_deg == e.heading_deg == e.velocity_m_s == e.baro_m == 0.0


def test_a_key_set_in_a_section_overrides_the_profile_and_only_that_key() -> None:
    config = parse_world_config(
        {"realism": "harsh", **base(), "gps": {"horizontal_m": 1.0}, "estimator": None}
    )
    harsh = REALISM["harsh"]
    assert config.gps == dataclasses.replace(harsh.gps, horizontal_m=1.0)
    assert config.estimator == harsh.estimator and config.wind == harsh.wind
    assert config.wind.speed_m_s >= 10.0 and config.estimator.heading_deg >= 8.0


@pytest.mark.parametrize(
    ("doc", "field", "why"),
    [
        ({"realism": "extreme"}, "realism", "expected one of ideal, realistic, harsh"),
        ({"realism": 3}, "realism", "expected one of ideal, realistic, harsh"),
        ({"gps": {"latency_s": 2.0}}, "gps.latency_s", "must be in [0, 1] s"),
        ({"estimator": {"heading_deg": -1.0}}, "estimator.heading_deg", "must be >= 0"),
        ({"estimator": {"heading_tau_s": 0.0}}, "estimator.heading_tau_s", "must be > 0"),
        ({"estimator": {"compass": 1.0}}, "estimator.compass", "unknown"),
    ],
)
def test_a_bad_realism_or_estimator_value_names_its_field(
    doc: dict[str, Any], field: str, why: str
) -> None:
    with pytest.raises(ConfigError) as err:
        parse_world_config({**base(), **doc})
    assert err.value.field == field and why in str(err.value)
