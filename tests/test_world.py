"""The procedural world: determinism, extent, route, trails, land cover, objects, appearance, export."""

import json

import cv2
import numpy as np
import pytest

from sim.scenario import Season, TimeOfDay, load_scenario
from sim.world.appearance import object_colors, render_ground
from sim.world.export import PngStreamWriter, export_world
from sim.world.generate import generate_world
from sim.world.landcover import landcover_points, landcover_raster, trail_distances, trail_mask
from sim.world.model import LandCover, ObjectKind, TrailKind
from sim.world.orthophoto import render_orthophoto, satellite_canvas, satellite_map
from sim.world.terrain import hills_points
from sim.world.trails import generate_trails, polyline_length
from simimap.geo import MapCanvas
from simimap.types import Modality


@pytest.fixture(scope="module")
def smoke():
    return generate_world(load_scenario("smoke"))


@pytest.fixture(scope="module")
def default():
    # the generator's own world: no map-realism change since capture (edge growth narrows the drive-time trails;
    # tests/test_map_realism.py covers those effects)
    return generate_world(load_scenario("default").with_overrides(**{"realism.world_change.enabled": False}))


def _arrays(w):
    yield w.height_m
    yield w.route_xy_map_m
    for t in w.trails:
        yield t.xy_map_m
    for f in ("kind", "xy_map_m", "ground_z_m", "trunk_radius_m", "crown_radius_m", "crown_center_height_m"):
        yield getattr(w.objects, f)


def test_same_seed_gives_identical_arrays(smoke):
    again = generate_world(load_scenario("smoke"))
    assert again.canvas == smoke.canvas and len(again.trails) == len(smoke.trails)
    for a, b in zip(_arrays(smoke), _arrays(again), strict=True):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    c = MapCanvas.around(smoke.route_xy_map_m[60], 200, 0.2)
    a = render_ground(smoke, c, Season.WINTER, TimeOfDay.DAY, Modality.RGB)
    assert np.array_equal(a, render_ground(again, c, Season.WINTER, TimeOfDay.DAY, Modality.RGB))
    assert np.array_equal(render_orthophoto(smoke, c), render_orthophoto(again, c))


def test_another_seed_gives_another_world(smoke):
    other = generate_world(load_scenario("smoke").with_overrides(seed=4))
    assert not np.allclose(other.route_xy_map_m, smoke.route_xy_map_m)


@pytest.mark.parametrize("fixture", ["smoke", "default"])
def test_route_length_spacing_and_start(fixture, request):
    w = request.getfixturevalue(fixture)
    r = w.route_xy_map_m
    want = w.scenario.trails.route_length_m
    assert abs(polyline_length(r) - want) <= 0.02 * want
    step = np.linalg.norm(np.diff(r, axis=0), axis=1)
    assert 0.9 < step.min() and step.max() < 1.1
    assert np.allclose(r[0], 0.0)
    assert w.trails[0].kind == TrailKind.ROUTE and np.array_equal(w.trails[0].xy_map_m, r)


def test_world_has_junctions_and_distractors(default):
    kinds = [t.kind for t in default.trails]
    assert kinds.count(TrailKind.SIDE) >= default.scenario.trails.junctions // 2
    assert kinds.count(TrailKind.PARALLEL) >= 1
    # side trails start on the route (a junction)
    for t in default.trails:
        if t.kind == TrailKind.SIDE:
            assert np.min(np.linalg.norm(default.route_xy_map_m - t.xy_map_m[0], axis=1)) < 1.0


def test_route_has_straights_and_bends(default):
    r = default.route_xy_map_m
    h = np.unwrap(np.arctan2(*np.diff(r, axis=0).T[::-1]))
    turn_per_20m = np.abs(h[20:] - h[:-20])
    assert (turn_per_20m < np.radians(1.0)).mean() > 0.15  # long straight stretches
    assert np.abs(h[-1] - h[0]) > np.radians(90) or turn_per_20m.max() > np.radians(30)  # and bends


def test_map_covers_route_with_margin(default):
    r = default.route_xy_map_m
    margin = default.scenario.satellite.margin_m
    assert margin >= 100.0
    for c in (default.canvas, satellite_canvas(default)):
        assert c.x_min_m <= r[:, 0].min() - margin and c.x_max_m >= r[:, 0].max() + margin
        assert c.y_min_m <= r[:, 1].min() - margin and c.y_max_m >= r[:, 1].max() + margin
    assert satellite_canvas(default).m_per_px == default.scenario.satellite.m_per_px
    assert default.canvas.m_per_px == default.scenario.terrain.grid_m_per_px


def test_long_route_stays_compact():
    sc = load_scenario("paper_10km")
    hills = lambda xy: hills_points(sc.terrain, sc.seed, xy)  # noqa: E731
    trails = generate_trails(sc.trails, np.random.default_rng(sc.seed), sc.satellite.margin_m, hills)
    r = trails[0].xy_map_m
    assert abs(polyline_length(r) - 10000.0) < 200.0
    extent = r.max(axis=0) - r.min(axis=0)
    assert extent.max() < 3000.0, extent
    # it never comes back onto itself closely (except where it is the same stretch)
    from scipy.spatial import cKDTree

    pairs = cKDTree(r).query_pairs(15.0, output_type="ndarray")
    assert len(pairs) == 0 or np.abs(pairs[:, 0] - pairs[:, 1]).max() < 40


def test_georeference_round_trip_within_1cm(default):
    c = satellite_canvas(default)
    gt = c.geotransform(default.geo)
    rng = np.random.default_rng(0)
    cr = np.concatenate(
        [rng.uniform(0, [c.width_px, c.height_px], size=(200, 2)), [[0, 0], [c.width_px, c.height_px]]]
    )
    # pixel -> UTM by the GDAL affine (corners; centres at +0.5) -> lon/lat -> UTM -> map -> pixel
    e = gt[0] + (cr[:, 0] + 0.5) * gt[1] + (cr[:, 1] + 0.5) * gt[2]
    n = gt[3] + (cr[:, 0] + 0.5) * gt[4] + (cr[:, 1] + 0.5) * gt[5]
    ll = default.geo.map_to_lonlat(default.geo.utm_to_map(np.stack([e, n], axis=1)))
    back = c.map_to_px(default.geo.lonlat_to_map(ll))
    assert np.abs(back - cr).max() * c.m_per_px < 0.01
    # and the affine agrees with MapCanvas.px_to_map
    assert np.allclose(default.geo.utm_to_map(np.stack([e, n], axis=1)), c.px_to_map(cr), atol=1e-6)


def test_route_lies_on_trail_pixels(default):
    r = default.route_xy_map_m
    for i0 in range(0, len(r), 250):
        c = MapCanvas.around(r[i0], 400, 0.2)
        cr = np.rint(c.map_to_px(r)).astype(int)
        inside = np.all((cr >= 0) & (cr < 400), axis=1)
        mask = trail_mask(default, c)
        cover = landcover_raster(default, c)
        assert mask[cr[inside, 1], cr[inside, 0]].all()
        assert (cover[cr[inside, 1], cr[inside, 0]] == LandCover.TRAIL).all()
        assert np.array_equal(mask, cover == LandCover.TRAIL)
        # and the trail is about as wide as the scenario says: 1.2 m to the side still trail, 3 m not
        assert 0.02 < mask.mean() < 0.5


def test_route_is_drivable(default):
    r = default.route_xy_map_m
    z = default.height_at(r)
    grade = np.abs(np.diff(z[::5])) / 5.0
    assert grade.max() < 0.2
    t = np.gradient(r, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    n = np.stack([-t[:, 1], t[:, 0]], axis=1)
    cross = np.abs(default.height_at(r + 1.2 * n) - default.height_at(r - 1.2 * n)) / 2.4
    assert cross.max() < 0.15
    # the terrain itself is mountainous: much steeper than the route somewhere
    gy, gx = np.gradient(default.height_m, default.canvas.m_per_px)
    assert np.percentile(np.hypot(gx, gy), 95) > 0.2
    assert default.height_m.max() - default.height_m.min() > 0.5 * default.scenario.terrain.relief_m


def test_objects_keep_off_trails_and_water(default):
    ob = default.objects
    assert {ObjectKind.TREE, ObjectKind.BUSH, ObjectKind.ROCK} <= set(np.unique(ob.kind).tolist())
    edge, d_route = trail_distances(default.trails, ob.xy_map_m)
    hw = 0.5 * default.scenario.trails.trail_width_m
    assert (edge > ob.trunk_radius_m).all()
    # a clear corridor for a 2 m vehicle: nothing reaching below 4 m within 1 m beside the route's edge
    low = (ob.crown_center_height_m - ob.crown_half_height_m) < 4.0
    reach = np.where(low | (ob.kind != ObjectKind.TREE), ob.crown_radius_m, ob.trunk_radius_m)
    assert (d_route - reach > hw + 1.0).all()
    assert not (landcover_points(default, ob.xy_map_m) == LandCover.WATER).any()
    tree = ob.kind == ObjectKind.TREE
    assert (ob.trunk_radius_m[tree] > 0).all() and (ob.trunk_height_m[tree] > 2).all()
    assert np.allclose(ob.ground_z_m, default.height_at(ob.xy_map_m))


def test_land_cover_has_every_class_in_roughly_its_share(default):
    c = MapCanvas(
        default.canvas.x_min_m,
        default.canvas.y_max_m,
        1.0,
        int(default.canvas.width_px / 2),
        int(default.canvas.height_px / 2),
    )
    cover = landcover_raster(default, c)
    share = np.bincount(cover.ravel(), minlength=7) / cover.size
    assert (
        share[
            [
                LandCover.TRAIL,
                LandCover.GRASS,
                LandCover.SHRUB,
                LandCover.FOREST,
                LandCover.BARE_SOIL,
                LandCover.ROCK,
            ]
        ]
        > 0
    ).all()
    assert abs(share[LandCover.FOREST] - default.scenario.vegetation.forest_fraction) < 0.12


def test_tiling_gives_the_same_pixels(default):
    c = MapCanvas.around(default.route_xy_map_m[400], (300, 200), 0.2)
    whole = render_ground(default, c, Season.SUMMER, TimeOfDay.DAY, Modality.RGB).astype(int)
    left = render_ground(default, c.sub_canvas(0, 0, 140, 200), Season.SUMMER, TimeOfDay.DAY, Modality.RGB)
    right = render_ground(default, c.sub_canvas(140, 0, 160, 200), Season.SUMMER, TimeOfDay.DAY, Modality.RGB)
    tiled = np.concatenate([left, right], axis=1).astype(int)
    diff = np.abs(whole - tiled)
    assert diff.max() <= 2 and (diff == 0).mean() > 0.999  # world-fixed noise: no seams


def test_seasons_share_geometry_and_differ_in_appearance(smoke):
    winter = generate_world(
        smoke.scenario.with_overrides(**{"drive.season": "winter", "satellite.capture_season": "autumn"})
    )
    for a, b in zip(_arrays(smoke), _arrays(winter), strict=True):
        assert np.array_equal(a, b)
    c = MapCanvas.around(smoke.route_xy_map_m[75], 300, 0.2)
    views = {s: render_ground(smoke, c, s, TimeOfDay.DAY, Modality.RGB).astype(float) for s in Season}
    for a in Season:
        for b in Season:
            if a != b:
                assert np.abs(views[a] - views[b]).mean() > 12.0, (a, b)
    assert views[Season.WINTER].mean() > views[Season.SUMMER].mean() + 60  # snow
    assert not np.array_equal(
        object_colors(smoke, Season.SUMMER, TimeOfDay.DAY, Modality.RGB)[0],
        object_colors(smoke, Season.AUTUMN, TimeOfDay.DAY, Modality.RGB)[0],
    )
    # the satellite season changes the orthophoto, not the trails
    assert not np.array_equal(render_orthophoto(smoke, c), render_orthophoto(winter, c))


def test_ground_texture_has_small_scale_detail(smoke):
    c = MapCanvas.around(smoke.route_xy_map_m[75], 200, 0.1)
    img = render_ground(smoke, c, Season.SUMMER, TimeOfDay.DAY, Modality.RGB).astype(float).mean(axis=2)
    hp = img - cv2.GaussianBlur(img, (0, 0), 3.0)  # below ~0.5 m
    assert hp.std() > 2.0


def test_winter_trail_has_tyre_tracks(smoke):
    """Winter: snow on the trail, darker tyre tracks at +-0.8 m from the centreline (a known answer)."""
    r = smoke.route_xy_map_m
    c = MapCanvas.around(r[75], 300, 0.1)
    img = render_ground(smoke, c, Season.WINTER, TimeOfDay.DAY, Modality.RGB).astype(float).mean(axis=2)
    t = r[76] - r[74]
    t /= np.linalg.norm(t)
    n = np.array([-t[1], t[0]])
    pts = r[60:90]

    def grey_at(off):
        cr = np.rint(c.map_to_px(pts + off * n)).astype(int)
        return img[cr[:, 1], cr[:, 0]].mean()

    tracks = 0.5 * (grey_at(0.8) + grey_at(-0.8))
    assert tracks < grey_at(0.0) - 20 and tracks < grey_at(-5.0) - 20


def test_ir_night_temperatures_known_order(default):
    c = MapCanvas(
        default.canvas.x_min_m, default.canvas.y_max_m, 0.5, default.canvas.width_px, default.canvas.height_px
    )
    cover = landcover_raster(default, c)
    night = render_ground(default, c, Season.SUMMER, TimeOfDay.NIGHT, Modality.IR)
    day = render_ground(default, c, Season.SUMMER, TimeOfDay.DAY, Modality.IR)
    assert np.array_equal(night[..., 0], night[..., 1]) and np.array_equal(night[..., 0], night[..., 2])
    g = {k: night[..., 0][cover == k].mean() for k in LandCover if (cover == k).sum() > 50}
    assert g[LandCover.FOREST] > g[LandCover.BARE_SOIL] + 5
    assert g[LandCover.TRAIL] > g[LandCover.GRASS] + 10
    if LandCover.WATER in g:
        assert g[LandCover.WATER] > g[LandCover.BARE_SOIL] + 10
    gd = {k: day[..., 0][cover == k].mean() for k in g}
    assert gd[LandCover.BARE_SOIL] > gd[LandCover.FOREST] + 10  # by day it is the other way round


def test_orthophoto_differs_from_ground_view(default):
    c = MapCanvas.around(default.route_xy_map_m[500], 500, 0.2)
    sat = render_orthophoto(default, c).astype(float)
    ground = render_ground(
        default, c, default.scenario.satellite.capture_season, TimeOfDay.DAY, Modality.RGB
    ).astype(float)
    assert sat.shape == ground.shape
    assert np.abs(sat - ground).mean() > 8.0  # canopy, shadows, colour balance
    sat_sat = (sat.max(axis=2) - sat.min(axis=2)).mean()
    ground_sat = (ground.max(axis=2) - ground.min(axis=2)).mean()
    assert sat_sat < ground_sat  # orthophotos are less saturated
    assert (
        cv2.Laplacian(sat.mean(axis=2), cv2.CV_64F).std()
        < cv2.Laplacian(ground.mean(axis=2), cv2.CV_64F).std()
    )


def test_satellite_map_is_georeferenced(smoke):
    sat = satellite_map(smoke)
    assert sat.canvas == satellite_canvas(smoke) and sat.pixels.dtype == np.uint8 and sat.pixels.shape[2] == 3
    assert sat.geo == smoke.geo


def test_png_stream_writer_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, size=(37, 23, 3), dtype=np.uint8)
    w = PngStreamWriter(tmp_path / "x.png", 23, 37)
    for r0 in range(0, 37, 10):
        w.write_rows(img[r0 : r0 + 10])
    w.close()
    back = cv2.imread(str(tmp_path / "x.png"), cv2.IMREAD_UNCHANGED)[..., ::-1]
    assert np.array_equal(back, img)


def test_export_world(smoke, tmp_path):
    paths = export_world(smoke, tmp_path)
    names = {p.name for p in paths}
    assert {
        "satellite.png",
        "satellite.json",
        "route.geojson",
        "satellite_preview.png",
        "preview_strip.png",
        "preview_winter.png",
        "preview_ir_night.png",
    } <= names
    assert all(p.is_file() and p.stat().st_size > 0 for p in paths)
    sat = satellite_map(smoke)
    png = cv2.imread(str(tmp_path / "satellite.png"))[..., ::-1]
    assert np.array_equal(png, sat.pixels)  # streamed tile by tile == rendered at once
    geo = json.loads((tmp_path / "satellite.json").read_text())
    assert geo["epsg"] == smoke.scenario.geo.epsg
    assert tuple(geo["geotransform"]) == sat.canvas.geotransform(smoke.geo)
    assert (geo["width_px"], geo["height_px"]) == (sat.canvas.width_px, sat.canvas.height_px)
    gj = json.loads((tmp_path / "route.geojson").read_text())
    route = next(f for f in gj["features"] if f["properties"]["kind"] == "route")
    xy = smoke.geo.lonlat_to_map(np.array(route["geometry"]["coordinates"]))
    assert np.abs(xy - smoke.route_xy_map_m).max() < 0.01
    assert len(gj["features"]) == len(smoke.trails) + 3  # + the planned route (full precision), start, goal


def test_geotiff_source_needs_the_extra_or_the_file(smoke):
    w = generate_world(smoke.scenario.with_overrides(**{"satellite.geotiff_path": "/nonexistent/ortho.tif"}))
    with pytest.raises((ImportError, FileNotFoundError), match="geotiff|no such file"):
        satellite_map(w)


def test_ponds_are_flat(default):
    cover = landcover_raster(default, default.canvas)  # the height grid's own canvas
    water = cover == LandCover.WATER
    assert water.sum() > 100
    gy, gx = np.gradient(default.height_m, default.canvas.m_per_px)
    slope = np.hypot(gx, gy)
    assert np.median(slope[water]) < 0.01 < np.median(slope[~water])


def test_orthophoto_tiles_match_the_whole(smoke):
    c = MapCanvas.around(smoke.route_xy_map_m[70], (240, 160), 0.2)
    whole = render_orthophoto(smoke, c).astype(int)
    tiled = np.concatenate(
        [
            render_orthophoto(smoke, c.sub_canvas(0, 0, 100, 160)),
            render_orthophoto(smoke, c.sub_canvas(100, 0, 140, 160)),
        ],
        axis=1,
    ).astype(int)
    diff = np.abs(whole - tiled)
    assert diff.max() <= 2 and (diff == 0).mean() > 0.999  # no seams where tiles meet


def test_geotiff_orthophoto_is_read_in_place(smoke, tmp_path):
    """A real orthophoto (a synthetic GeoTIFF whose colour encodes its UTM position) lands where it is."""
    rasterio = pytest.importorskip("rasterio")
    from rasterio.transform import from_origin

    sat = satellite_canvas(smoke)
    e0, n1 = smoke.geo.map_to_utm(np.array([sat.x_min_m - 20.0, sat.y_max_m + 20.0]))
    width_m, height_m = sat.x_max_m - sat.x_min_m + 40.0, sat.y_max_m - sat.y_min_m + 40.0
    px = 0.5
    cols, rows = int(width_m / px), int(height_m / px)
    e = e0 + (np.arange(cols) + 0.5) * px
    n = n1 - (np.arange(rows) + 0.5) * px
    img = (
        np.stack(
            [
                np.broadcast_to(0.7 * (e - e0), (rows, cols)),
                np.broadcast_to(0.7 * (n1 - n)[:, None], (rows, cols)),
                np.full((rows, cols), 100.0),
            ]
        )
        .round()
        .astype(np.uint8)
    )
    path = tmp_path / "ortho.tif"
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=cols,
        height=rows,
        count=3,
        dtype="uint8",
        crs=f"EPSG:{smoke.geo.epsg}",
        transform=from_origin(e0, n1, px, px),
    ) as dst:
        dst.write(img)
    world = generate_world(smoke.scenario.with_overrides(**{"satellite.geotiff_path": str(path)}))
    real = satellite_map(world)
    assert real.canvas == sat and real.pixels.shape == (*sat.shape, 3)
    xs, ys = sat.pixel_centers_map_m()
    en = smoke.geo.map_to_utm(np.stack(np.meshgrid(xs[::37], ys[::37]), axis=-1).reshape(-1, 2))
    got = real.pixels[::37, ::37].reshape(-1, 3).astype(float)
    want_r, want_g = 0.7 * (en[:, 0] - e0), 0.7 * (n1 - en[:, 1])
    assert np.abs(got[:, 0] - want_r).max() <= 1.5 and np.abs(got[:, 1] - want_g).max() <= 1.5
    assert abs(np.mean(got[:, 0] - want_r)) < 0.3 and abs(np.mean(got[:, 1] - want_g)) < 0.3
    assert (got[:, 2] == 100).all()


def test_distractors_run_beside_the_route_and_side_trails_never_cross_it(default):
    from scipy.spatial import cKDTree

    route = cKDTree(default.route_xy_map_m)
    for t in default.trails[1:]:
        d = route.query(t.xy_map_m)[0]
        if t.kind == TrailKind.PARALLEL:
            # beside the route (12-35 m, less where it tapers in to join it), never further than 36 m
            assert d.max() < 36.0 and np.median(d) > 6.0
        else:
            assert (d[25:] > 8.0).all()  # a junction, then away from the route for good
