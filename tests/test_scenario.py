"""Scenario files: every packaged scene validates; malformed files give one-line errors naming file, key."""

from pathlib import Path

import pytest

from sim.scenario import SCENES_DIR, ScenarioError, Season, load_scenario

SCENES = sorted(SCENES_DIR.glob("*.toml"))


def _write(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def _error(path: Path | str) -> str:
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert "\n" not in msg, f"error is not one line: {msg!r}"
    return msg


def test_there_are_the_required_scenes():
    assert {"default", "smoke", "paper_5km", "paper_10km"} <= {p.stem for p in SCENES}


@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
def test_every_scene_validates(path):
    sc = load_scenario(path)
    assert sc.name == path.stem
    assert sc.satellite.margin_m >= 100.0  # the map covers the route with at least 100 m


def test_scene_lengths_match_their_purpose():
    assert load_scenario("smoke").trails.route_length_m <= 200.0
    assert 800.0 <= load_scenario("default").trails.route_length_m <= 1500.0
    assert load_scenario("paper_5km").trails.route_length_m == pytest.approx(5200.0, rel=0.02)
    assert load_scenario("paper_10km").trails.route_length_m == pytest.approx(10000.0, rel=0.02)


def test_bare_name_resolves_to_packaged_scene():
    assert load_scenario("smoke") == load_scenario(SCENES_DIR / "smoke.toml")


def test_unknown_key_is_named(tmp_path):
    p = _write(tmp_path, 'name = "x"\n[terrain]\nrelief = 30.0\n')
    msg = _error(p)
    assert str(p) in msg and "terrain.relief" in msg and "unknown key" in msg


def test_unknown_top_level_section_is_named(tmp_path):
    p = _write(tmp_path, 'name = "x"\n[terain]\nrelief_m = 30.0\n')
    msg = _error(p)
    assert str(p) in msg and "terain" in msg and "unknown key" in msg


def test_wrong_type_is_named(tmp_path):
    p = _write(tmp_path, 'name = "x"\n[terrain]\nrelief_m = "high"\n')
    msg = _error(p)
    assert str(p) in msg and "terrain.relief_m" in msg and "number" in msg


def test_out_of_range_names_the_bound(tmp_path):
    p = _write(tmp_path, 'name = "x"\n[trails]\nroute_length_m = 10.0\n')
    msg = _error(p)
    assert str(p) in msg and "trails.route_length_m" in msg and "50" in msg


def test_bad_enum_lists_allowed_values(tmp_path):
    p = _write(tmp_path, 'name = "x"\n[satellite]\ncapture_season = "spring"\n')
    msg = _error(p)
    assert "satellite.capture_season" in msg
    for s in Season:
        assert s.value in msg


def test_bad_toml(tmp_path):
    p = _write(tmp_path, 'name = "x"\n[terrain\nrelief_m = 3\n')
    msg = _error(p)
    assert str(p) in msg and "not valid TOML" in msg


def test_missing_file_lists_packaged_scenes(tmp_path):
    msg = _error(tmp_path / "nope.toml")
    assert "nope.toml" in msg and "no such scenario file" in msg and "smoke" in msg


def test_epsg_outside_utm_ranges(tmp_path):
    p = _write(tmp_path, 'name = "x"\n[geo]\nepsg = 4326\n')
    msg = _error(p)
    assert str(p) in msg and "geo.epsg" in msg and "32601" in msg


def test_epsg_of_the_wrong_zone_suggests_the_right_one(tmp_path):
    p = _write(tmp_path, 'name = "x"\n[geo]\norigin_lon_deg = 105.9\norigin_lat_deg = 38.6\nepsg = 32633\n')
    msg = _error(p)
    assert str(p) in msg and "geo" in msg and "32648" in msg


def test_missing_required_name(tmp_path):
    p = _write(tmp_path, "seed = 3\n")
    msg = _error(p)
    assert str(p) in msg and "name" in msg


def test_overrides_validate_and_name_unknown_keys():
    sc = load_scenario("smoke")
    assert sc.with_overrides(**{"drive.season": "winter"}).drive.season == Season.WINTER
    with pytest.raises(ScenarioError, match="unknown key"):
        sc.with_overrides(**{"drive.seasn": "winter"})
    with pytest.raises(ScenarioError, match="drive.season"):
        sc.with_overrides(**{"drive.season": "spring"})


def test_ground_vegetation_follows_the_realism_profile_unless_set():
    """Left out, `sensors.lidar.ground_vegetation` is on under the field profile and off under ideal; an explicit
    key wins either way, and switching the profile by an override re-resolves a left-out key."""
    field = load_scenario("smoke")
    assert field.sensors.lidar.ground_vegetation is None and field.ground_vegetation is True
    ideal = field.with_overrides(**{"realism.profile": "ideal"})
    assert ideal.ground_vegetation is False
    assert ideal.with_overrides(**{"realism.profile": "field"}).ground_vegetation is True
    assert field.with_overrides(**{"sensors.lidar.ground_vegetation": False}).ground_vegetation is False
    assert ideal.with_overrides(**{"sensors.lidar.ground_vegetation": True}).ground_vegetation is True


def test_the_simulated_lidar_gets_the_layer_the_profile_resolves():
    from sim.simulation import Simulation

    sc = load_scenario("smoke").with_overrides(**{"sensors.cameras_enabled": False, "sensors.lidar.beams": 16,
                                                  "sensors.lidar.azimuth_steps": 128})
    assert Simulation(sc, seed=0).lidar.vegetation is not None
    ideal = sc.with_overrides(**{"realism.profile": "ideal"})
    assert Simulation(ideal, seed=0).lidar.vegetation is None
