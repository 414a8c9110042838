"""The satellite map: the capture season's world seen from above, georeferenced, north-up, in the map frame.

What distinguishes it from the ground view (sim.world.appearance): tree crowns and bushes cover the ground;
the sun (from the south-east, 50 deg up, as at a late-morning capture) casts crown shadows and shades the
hills;
the colour is that of an orthophoto (less saturated, warmer white balance, a little haze and contrast loss);
and it is slightly blurred, as by resampling a ~0.3 m product to 0.2 m/px (the paper resamples BigMap tiles to
0.2 m/px with bilinear interpolation, Sec. IV).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from sim.faults.config import map_fault
from sim.scenario import Season, TimeOfDay
from sim.world.appearance import _ground_rgb, ground_layers, is_conifer, object_colors
from sim.world.generate import world_canvas
from sim.world.model import ObjectKind, World
from sim.world.terrain import Fbm, _hash_unit, noise_seed
from simimap.geo import GeoRaster, MapCanvas
from simimap.types import Modality

if TYPE_CHECKING:
    from sim.realism.map_config import MapRealismConfig

log = logging.getLogger(__name__)

SUN_AZIMUTH_DEG = 135.0  # clockwise from north: the sun in the south-east
SUN_ELEVATION_DEG = 50.0
SHADOW_STRENGTH = 0.45  # fraction of the light a crown shadow removes
TILE_PX = 2048
HILLSHADE_GAIN = 0.6  # tempers the terrain shading (orthophotos are captured with diffuse sky light too)


@dataclass(frozen=True)
class CaptureLook:
    """How one satellite capture saw the ground (the defaults: today's ideal image).

    sun_*: the capture's sun. texture_tag: suffix of the fine-texture seeds ("" = the drive-time ground's own
    grain; another day and sensor see other fine detail). relief_shift: horizontal displacement (x east, y north)
    of a point per metre of its height above the ground (tan(off-nadir) away from the sensor): crowns are drawn
    where an off-nadir view puts them, their shadows stay on the ground (sim.realism.satellite)."""

    sun_azimuth_deg: float = SUN_AZIMUTH_DEG  # clockwise from north
    sun_elevation_deg: float = SUN_ELEVATION_DEG
    texture_tag: str = ""
    relief_shift: tuple[float, float] = (0.0, 0.0)


IDEAL_LOOK = CaptureLook()


def _sun_dir(look: CaptureLook = IDEAL_LOOK) -> np.ndarray:
    """Unit vector (x east, y north) pointing *towards* the sun, horizontal part."""
    a = math.radians(look.sun_azimuth_deg)
    return np.array([math.sin(a), math.cos(a)])


def _hillshade(world: World, canvas: MapCanvas, look: CaptureLook = IDEAL_LOOK) -> np.ndarray:
    """(H,W) float32 relative illumination (1 on flat ground) of the terrain under the sun."""
    g = world.canvas
    # window of the height grid covering the canvas (+2 cells)
    cr0 = g.map_to_px(np.array([canvas.x_min_m, canvas.y_max_m]))
    cr1 = g.map_to_px(np.array([canvas.x_max_m, canvas.y_min_m]))
    c0 = int(np.clip(np.floor(cr0[0]) - 2, 0, g.width_px - 1))
    r0 = int(np.clip(np.floor(cr0[1]) - 2, 0, g.height_px - 1))
    c1 = int(np.clip(np.ceil(cr1[0]) + 3, c0 + 2, g.width_px))
    r1 = int(np.clip(np.ceil(cr1[1]) + 3, r0 + 2, g.height_px))
    z = world.height_m[r0:r1, c0:c1].astype(np.float32)
    dz_dcol = np.gradient(z, axis=1) / g.m_per_px  # d z / d x (east)
    dz_drow = -np.gradient(z, axis=0) / g.m_per_px  # d z / d y (north); rows run south
    el = math.radians(look.sun_elevation_deg)
    sx, sy = _sun_dir(look) * math.cos(el)
    sz = math.sin(el)
    # n = (-dz/dx, -dz/dy, 1)/|.|; illumination n . s relative to flat ground
    shade = (-dz_dcol * sx - dz_drow * sy + sz) / np.sqrt(1.0 + dz_dcol**2 + dz_drow**2) / sz
    xs, ys = canvas.pixel_centers_map_m()
    mx = ((xs - g.x_min_m) / g.m_per_px - 0.5 - c0).astype(np.float32)
    my = ((g.y_max_m - ys) / g.m_per_px - 0.5 - r0).astype(np.float32)
    out = cv2.remap(
        shade.astype(np.float32),
        np.broadcast_to(mx[None, :], canvas.shape).copy(),
        np.broadcast_to(my[:, None], canvas.shape).copy(),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    out = np.float32(1.0 - HILLSHADE_GAIN) + np.float32(HILLSHADE_GAIN) * out
    return np.clip(out, np.float32(0.4), np.float32(1.3), out=out)


def _objects_in(world: World, canvas: MapCanvas, pad_m: float) -> np.ndarray:
    xy = world.objects.xy_map_m
    return np.flatnonzero(
        (xy[:, 0] > canvas.x_min_m - pad_m)
        & (xy[:, 0] < canvas.x_max_m + pad_m)
        & (xy[:, 1] > canvas.y_min_m - pad_m)
        & (xy[:, 1] < canvas.y_max_m + pad_m)
    )


def _grade_matrix() -> tuple[np.ndarray, np.ndarray]:
    """Colour of a satellite product as one affine map rgb -> M rgb + b: 28 % desaturation, warm white
    balance, 12 % atmospheric haze (flattened contrast)."""
    desat = 0.72 * np.eye(3) + 0.28 / 3.0 * np.ones((3, 3))
    balance = np.diag([1.04, 1.0, 0.9])
    m = 0.88 * balance @ desat
    b = 0.12 * np.array([178.0, 182.0, 186.0])
    return m.astype(np.float32), b.astype(np.float32)


def _grade(rgb: np.ndarray) -> np.ndarray:
    """(...,3) float -> graded (...,3) float32 (see _grade_matrix)."""
    m, b = _grade_matrix()
    if rgb.ndim == 3:
        return cv2.transform(rgb.astype(np.float32, copy=False), np.concatenate([m, b[:, None]], axis=1))
    return rgb.astype(np.float32) @ m.T + b


EDGE_PAD_PX = 8  # rendered beyond the canvas and cropped, so blurs see the same neighbours in any tiling


def render_orthophoto(world: World, canvas: MapCanvas, look: CaptureLook = IDEAL_LOOK) -> np.ndarray:
    """The satellite orthophoto of the capture season over `canvas`, (H,W,3) uint8 north-up.

    Ground albedo (appearance) x hillshade x crown shadows, then crowns/bushes/rocks drawn from above (lit on
    the sun side), orthophoto colour balance and haze, and a slight resampling blur. Any tiling of a canvas
    gives the same pixels as the whole (the blurs run on an 8 px wider canvas)."""
    p = EDGE_PAD_PX
    big = canvas.sub_canvas(-p, -p, canvas.width_px + 2 * p, canvas.height_px + 2 * p)
    return np.ascontiguousarray(_render(world, big, look)[p:-p, p:-p])


def _render(world: World, canvas: MapCanvas, look: CaptureLook = IDEAL_LOOK) -> np.ndarray:
    season = world.scenario.satellite.capture_season
    cls, under, tf, tex = ground_layers(world, canvas, look.texture_tag)
    grade_m, grade_b = _grade_matrix()
    rgb = _ground_rgb(cls, under, tf, tex, season, grade_m)  # graded palette: no per-pixel colour transform
    light = _hillshade(world, canvas, look)
    ob = world.objects
    tan_el = math.tan(math.radians(look.sun_elevation_deg))
    # a 20 m tree's shadow reaches 17 m at 50 deg (+ its crown); a lower sun casts longer ones
    idx = _objects_in(world, canvas, max(26.0, 9.0 + 20.0 / tan_el))
    s = 16.0  # cv2 sub-pixel shift=4
    sun = _sun_dir(look)
    order = idx[np.argsort(ob.crown_center_height_m[idx] + ob.crown_half_height_m[idx])]
    if len(order):
        shadow = np.zeros(canvas.shape, np.uint8)
        length = ob.crown_center_height_m[order] / tan_el
        ccr = np.rint(canvas.map_to_px(ob.xy_map_m[order] - sun * length[:, None]) * s).astype(np.int64)
        base = np.rint(canvas.map_to_px(ob.xy_map_m[order]) * s).astype(np.int64)
        across = np.rint(ob.crown_radius_m[order] / canvas.m_per_px * s).astype(np.int64)
        along = np.rint(
            (ob.crown_radius_m[order] + 0.6 * ob.crown_half_height_m[order] / tan_el) / canvas.m_per_px * s
        ).astype(np.int64)
        trunk_px = np.maximum(1, np.rint(2 * ob.trunk_radius_m[order] / canvas.m_per_px)).astype(np.int64)
        has_trunk = ob.trunk_radius_m[order] > 0
        ang = -math.degrees(math.atan2(-sun[1], -sun[0]))  # image angle (rows down) of the shadow's long axis
        for j in range(len(order)):
            cv2.ellipse(
                shadow,
                (int(ccr[j, 0]), int(ccr[j, 1])),
                (int(along[j]), int(across[j])),
                ang,
                0,
                360,
                255,
                -1,
                cv2.LINE_AA,
                4,
            )
            if has_trunk[j]:
                cv2.line(
                    shadow,
                    (int(base[j, 0]), int(base[j, 1])),
                    (int(ccr[j, 0]), int(ccr[j, 1])),
                    255,
                    int(trunk_px[j]),
                    cv2.LINE_AA,
                    4,
                )
        sh = cv2.GaussianBlur(shadow, (0, 0), 1.2)
        light *= np.float32(1.0) - np.float32(SHADOW_STRENGTH / 255.0) * sh
    rgb *= light[..., None]
    rgb += grade_b  # the haze offset of the grading (positive: the result stays >= 0)
    img = cv2.convertScaleAbs(rgb)  # saturating, rounding float -> uint8
    if len(order):
        # crowns reach at most 4 m from the stem, plus their relief displacement (at most ~20 m x tan)
        near = _objects_in(world, canvas, 5.0 + 20.0 * float(np.hypot(*look.relief_shift)))
        _draw_crowns(world, canvas, img, order[np.isin(order, near)], season, look)
    return cv2.GaussianBlur(img, (0, 0), 0.7)


LOBES = 4  # a deciduous crown seen from above: a clump of lobes, not a disc


def _draw_crowns(
    world: World, canvas: MapCanvas, img: np.ndarray, order: np.ndarray, season, look: CaptureLook = IDEAL_LOOK
) -> None:
    """Draw crowns, bushes and rocks of `order` (lowest first) onto img (H,W,3) uint8 in place: each a dark
    (self-shadowed) body with a lit part towards the sun; deciduous crowns as clumps of lobes; leaf grain."""
    ob = world.objects
    s = 16.0  # cv2 sub-pixel shift=4
    crown_rgb, _ = object_colors(world, season, TimeOfDay.DAY, Modality.RGB)
    col = _grade(crown_rgb[order].astype(np.float32))
    dark = np.clip(col * 0.78, 0, 255)
    lit = np.clip(col * 1.06, 0, 255)
    xy_seen = ob.xy_map_m[order]
    if look.relief_shift != (0.0, 0.0):  # an off-nadir view shows each crown displaced by its height
        xy_seen = xy_seen + ob.crown_center_height_m[order, None] * np.asarray(look.relief_shift)
    c = canvas.map_to_px(xy_seen)
    r = ob.crown_radius_m[order] / canvas.m_per_px
    sun = _sun_dir(look)
    sun_px = np.array([sun[0], -sun[1]])
    lobed = (ob.kind[order] == ObjectKind.TREE) & ~is_conifer(world)[order]
    xy = np.round(ob.xy_map_m[order] * 100.0).astype(np.int64)
    phase = np.pi * (1.0 + _hash_unit(xy[:, 0], xy[:, 1], noise_seed(world.scenario.seed, "lobes")))
    k = np.arange(LOBES)
    ang = phase[:, None] + 2 * np.pi * k[None, :] / LOBES  # (n, LOBES)
    lobe_c = c[:, None, :] + 0.42 * r[:, None, None] * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    cover = np.zeros(canvas.shape, np.uint8)

    def disc(img_: np.ndarray, centre: np.ndarray, rad: float, colour, aa: bool = True) -> None:
        cv2.circle(
            img_,
            (int(round(centre[0] * s)), int(round(centre[1] * s))),
            int(round(rad * s)),
            colour,
            -1,
            cv2.LINE_AA if aa else cv2.LINE_8,
            4,
        )

    for j in range(len(order)):
        d, li = dark[j].tolist(), lit[j].tolist()
        if lobed[j]:
            for m in range(LOBES):
                disc(img, lobe_c[j, m], 0.62 * r[j], d)
                disc(cover, lobe_c[j, m], 0.62 * r[j], 255, aa=False)
            for m in range(LOBES):
                disc(img, lobe_c[j, m] + sun_px * 0.22 * r[j], 0.4 * r[j], li)
        else:
            disc(img, c[j], r[j], d)
            disc(cover, c[j], r[j], 255, aa=False)
            disc(img, c[j] + sun_px * 0.25 * r[j], 0.68 * r[j], li)
    on = np.flatnonzero(cover.ravel())
    if len(on):
        xs, ys = canvas.pixel_centers_map_m()
        grain_seed = noise_seed(world.scenario.seed, "crown-grain" + look.texture_tag)
        grain = Fbm(0.5, 2, grain_seed, gain=0.6).grid(xs, ys).ravel()[on]
        flat = img.reshape(-1, 3)
        flat[on] = np.clip(flat[on] * (1.0 + 0.45 * grain)[:, None], 0, 255).astype(np.uint8)


def satellite_canvas(world: World) -> MapCanvas:
    """The satellite map's canvas: route bbox + satellite.margin_m at satellite.m_per_px."""
    sat = world.scenario.satellite
    return world_canvas(world.route_xy_map_m, sat.margin_m, sat.m_per_px)


def iter_tiles(canvas: MapCanvas, tile_px: int = TILE_PX):
    """Yield (row0, col0, sub-canvas) blocks of at most tile_px square covering the canvas, row-major."""
    for r0 in range(0, canvas.height_px, tile_px):
        for c0 in range(0, canvas.width_px, tile_px):
            yield (
                r0,
                c0,
                canvas.sub_canvas(
                    c0, r0, min(tile_px, canvas.width_px - c0), min(tile_px, canvas.height_px - r0)
                ),
            )


def satellite_map(world: World, map_realism: MapRealismConfig | None = None) -> GeoRaster:
    """The localizer's prior: orthophoto (H,W,3) uint8 over satellite_canvas(world), built tile by tile.

    It shows the world at capture time (world.at_capture(): trails since overgrown, no new tracks or puddles).
    map_realism (sim.realism.map_config; None: the scenario's, `scenario.realism.map_realism`): its satellite and
    georegistration sections make it a field-grade product (another sensor and day, misregistered, with the
    accuracy its producer would state: sim.realism.georegistration.stated_ce90_m), see
    sim.realism.satellite.field_satellite_map; both off (the ideal profile) give the exact image. With
    satellite.geotiff_path set, the real orthophoto is read instead (needs the `geotiff` extra) and map_realism
    does not apply (a real image has its own). A map_misregistration fault of the scenario (sim.faults) moves the
    image on top of its own georegistration field, or renders another capture season."""
    if world.scenario.satellite.geotiff_path:
        return load_geotiff(world, Path(world.scenario.satellite.geotiff_path))
    if map_realism is None:
        map_realism = world.scenario.realism.map_realism
    fault = map_fault(world.scenario.faults)
    if fault is not None and fault.capture_season is not None:  # a stale map (sim.faults): another season's capture
        sc = world.scenario
        season = sc.satellite.model_copy(update={"capture_season": Season(fault.capture_season)})
        world = dataclasses.replace(world, scenario=sc.model_copy(update={"satellite": season}))
    if not is_exact_render(world, map_realism):
        from sim.realism.georegistration import stated_ce90_m  # noqa: PLC0415 (sim.realism imports this module)
        from sim.realism.satellite import field_satellite_map  # noqa: PLC0415

        sat = field_satellite_map(world, map_realism)
        return dataclasses.replace(sat, ce90_m=stated_ce90_m(map_realism.georegistration, sat.canvas))
    return render_satellite(world.at_capture(), IDEAL_LOOK)


def is_exact_render(world: World, map_realism: MapRealismConfig | None = None) -> bool:
    """True when satellite_map(world, map_realism) is the plain render of world.at_capture() (no GeoTIFF, no
    field-grade satellite or georegistration effect), so that an exporter may stream it tile by tile."""
    if world.scenario.satellite.geotiff_path:
        return False
    mr = world.scenario.realism.map_realism if map_realism is None else map_realism
    return not (mr.satellite.enabled or mr.georegistration.enabled or map_fault(world.scenario.faults))


def render_satellite(world: World, look: CaptureLook) -> GeoRaster:
    """The orthophoto of `world` seen with `look`, (H,W,3) uint8 over satellite_canvas(world), tile by tile."""
    canvas = satellite_canvas(world)
    pixels = np.empty((*canvas.shape, 3), np.uint8)
    for r0, c0, sub in iter_tiles(canvas):
        pixels[r0 : r0 + sub.height_px, c0 : c0 + sub.width_px] = render_orthophoto(world, sub, look)
    return GeoRaster(pixels, canvas, world.geo)


def load_geotiff(world: World, path: Path) -> GeoRaster:
    """A real orthophoto (GeoTIFF in the world's UTM zone), resampled bilinearly to satellite_canvas()."""
    try:
        from rasterio.enums import Resampling
        from rasterio.windows import from_bounds
    except ImportError:
        raise ImportError(
            "satellite.geotiff_path needs rasterio: pip install 'simimappose[geotiff]'"
        ) from None
    from simimap.gis import check_covers, open_geotiff, read_bands, stated_ce90_tag

    canvas = satellite_canvas(world)
    flag = "satellite.geotiff_path"
    with open_geotiff(path, flag) as src:  # missing, unreadable, no georeference, wrong resolution: one line
        ce90_m = stated_ce90_tag(src.tags(), path, flag)
        epsg = src.crs.to_epsg() if src.crs else None
        if epsg != world.geo.epsg:
            raise ValueError(
                f"{path}: CRS EPSG:{epsg}, but the scenario's geo.epsg is {world.geo.epsg}; "
                "reproject it (gdalwarp -t_srs EPSG:%d) or change geo.epsg" % world.geo.epsg
            )
        check_covers(tuple(src.bounds), world.geo.map_to_utm(world.route_xy_map_m), path, flag)
        e0, n1 = world.geo.map_to_utm(np.array([canvas.x_min_m, canvas.y_max_m]))
        e1, n0 = world.geo.map_to_utm(np.array([canvas.x_max_m, canvas.y_min_m]))
        win = from_bounds(e0, n0, e1, n1, transform=src.transform)
        data = read_bands(
            src, path, flag,
            window=win,
            boundless=True,
            out_shape=(3, canvas.height_px, canvas.width_px),
            resampling=Resampling.bilinear,
        )
    return GeoRaster(np.ascontiguousarray(np.moveaxis(data, 0, 2)).astype(np.uint8), canvas, world.geo, ce90_m)
