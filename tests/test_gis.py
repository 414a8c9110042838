"""GIS files of `simimap world`: the satellite GeoTIFF reads back with rasterio in the scene's EPSG with the bounds of
the PNG's world file and the PNG's pixels; the route GeoJSON gives the planned route back; trajectories GeoJSON."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from sim.scenario import load_scenario
from sim.world.export import export_world
from sim.world.generate import generate_world
from sim.world.orthophoto import satellite_map
from simimap.geo import GeoFrame
from simimap.gis import read_geotiff, read_route_geojson, trajectories_geojson


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    pytest.importorskip("rasterio")
    world = generate_world(load_scenario("smoke"))
    out = tmp_path_factory.mktemp("world")
    export_world(world, out)
    return world, out


def test_geotiff_has_the_scenes_crs_and_the_world_files_bounds(exported):
    import rasterio

    world, out = exported
    with rasterio.open(out / "satellite.tif") as src:
        assert src.crs.to_epsg() == world.geo.epsg == world.scenario.geo.epsg
        assert src.count == 3 and src.dtypes == ("uint8",) * 3
        bounds, res, shape = src.bounds, src.res, (src.height, src.width)
        tif = np.moveaxis(src.read(), 0, 2)
    # the ESRI world file: pixel size, rotations, centre of the upper-left pixel (6 decimals)
    a, d, b, e, c, f = (float(v) for v in (out / "satellite.pgw").read_text().split())
    png = cv2.imread(str(out / "satellite.png"), cv2.IMREAD_COLOR)[..., ::-1]
    h, w = png.shape[:2]
    assert shape == (h, w) and res == (a, -e) and b == d == 0.0
    pgw_bounds = (c - a / 2, f - e / 2 + h * e, c - a / 2 + w * a, f - e / 2)  # left, bottom, right, top
    assert np.allclose(tuple(bounds), pgw_bounds, atol=1e-6, rtol=0), (tuple(bounds), pgw_bounds)
    assert np.array_equal(tif, png)
    assert json.loads((out / "satellite.json").read_text())["geotransform"][0] == bounds.left


def test_geotiff_reads_back_as_the_localizers_prior(exported):
    world, out = exported
    sat, back = satellite_map(world), read_geotiff(out / "satellite.tif")
    assert back.geo == sat.geo and back.canvas == sat.canvas  # the origin and canvas tags make them exact
    assert np.array_equal(back.pixels, sat.pixels)


def test_route_geojson_holds_the_planned_route(exported):
    world, out = exported
    route = read_route_geojson(out / "route.geojson", world.geo)
    # the localizer's route (digitised from the map in the field profile), not the trail
    assert route.shape == world.prior_route_xy_map_m.shape
    assert np.abs(route - world.prior_route_xy_map_m).max() < 1e-6  # lon/lat at full precision
    kinds = [f["properties"]["kind"] for f in json.loads((out / "route.geojson").read_text())["features"]]
    assert kinds.count("planned_route") == 1 and "start" in kinds and "goal" in kinds


def test_route_geojson_without_a_marked_route_is_refused(tmp_path):
    geo = GeoFrame.from_lonlat(105.9, 38.6, 32648)
    line = {"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[105.9, 38.6], [105.901, 38.6]]},
            "properties": {}}
    p = tmp_path / "r.geojson"
    p.write_text(json.dumps({"type": "FeatureCollection", "features": [line, line]}))
    with pytest.raises(ValueError, match="planned_route"):
        read_route_geojson(p, geo)
    p.write_text(json.dumps({"type": "FeatureCollection", "features": [line]}))  # the only LineString: taken
    xy = read_route_geojson(p, geo)
    assert np.allclose(xy[0], 0, atol=1e-6) and 85 < xy[1, 0] < 90  # 0.001 deg of longitude at 38.6 N: ~87 m


def test_trajectories_geojson_round_trips_through_lon_lat():
    geo = GeoFrame.from_lonlat(105.9, 38.6, 32648)
    t = np.arange(5) * 0.1
    xy = np.column_stack([np.linspace(0, 40, 5), np.linspace(-3, 3, 5), np.zeros(5)])
    doc = trajectories_geojson(t, {"estimate": xy}, geo)
    (f,) = doc["features"]
    assert f["geometry"]["type"] == "LineString" and f["properties"]["kind"] == "estimate"
    assert np.abs(geo.lonlat_to_map(np.array(f["geometry"]["coordinates"])) - xy[:, :2]).max() < 2e-4
    with pytest.raises(ValueError, match="5 times"):
        trajectories_geojson(t, {"odometry": xy[:3]}, geo)
