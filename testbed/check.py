"""`simimap check PATH...`: validate inputs before a long run, as the commands that use them would at their start
and while reading them: a scenario or suite TOML, a sensor log (every frame read and audited), a GeoTIFF map.

Each check raises the command's own one-line error (a ValueError naming the file and the key) or returns a line
saying what was checked.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import TYPE_CHECKING

from simimap.logio import HEADER

if TYPE_CHECKING:
    from sim.scenario import Scenario

GEOTIFF_SUFFIXES = (".tif", ".tiff")


def check_path(path: Path) -> str:
    """One line describing a valid input at `path`; raises ValueError (one line) for an invalid one."""
    if path.is_dir():
        if (path / HEADER).is_file():
            return check_log(path)
        raise ValueError(f"{path}: a folder but not a sensor log (no {HEADER}); check takes a scenario or suite "
                         "TOML, a sensor log folder or a GeoTIFF")
    if path.suffix.lower() in GEOTIFF_SUFFIXES:
        from simimap.gis import read_geotiff

        sat = read_geotiff(path, flag="map")
        c = sat.canvas
        return f"{path}: GeoTIFF map, EPSG:{sat.geo.epsg}, {c.width_px}x{c.height_px} px at {c.m_per_px:g} m/px: ok"
    if path.suffix.lower() == ".toml" or not path.suffix:
        return check_toml(path)
    raise ValueError(f"{path}: unknown kind of input (suffix {path.suffix!r}); check takes a scenario or suite TOML, "
                     "a sensor log folder or a .tif GeoTIFF")


def _is_suite(path: Path) -> bool:
    """A suite has [[runs]]; anything unreadable is left to the scenario loader's messages."""
    try:
        return "runs" in tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False


def check_toml(path: Path) -> str:
    if path.is_file() and _is_suite(path):
        from testbed.sweep import plan_sweep

        suite, planned = plan_sweep(path)
        return f"{path}: suite {suite.name!r}, {len(planned)} runs, every run valid: ok"
    from testbed.sources import load_scenario

    scenario = load_scenario(str(path))
    check_scenario_inputs(scenario)
    return f"{path}: scenario {scenario.name!r}: ok"


def check_scenario_inputs(scenario: Scenario) -> None:
    """The files a scenario names, checked as far as they can be without its world: the GeoTIFF of
    `[satellite] geotiff_path` exists, is readable, georeferenced in the scenario's UTM zone at a usable
    resolution (its coverage of the route is checked when the world is built)."""
    tif = scenario.satellite.geotiff_path
    if not tif:
        return
    from simimap.gis import open_geotiff

    flag = "satellite.geotiff_path"
    with open_geotiff(Path(tif), flag) as src:
        if src.crs.to_epsg() != scenario.geo.epsg:
            raise ValueError(f"{flag} {tif}: CRS EPSG:{src.crs.to_epsg()}, but the scenario's geo.epsg is "
                             f"{scenario.geo.epsg}; reproject it (gdalwarp -t_srs EPSG:{scenario.geo.epsg}) or "
                             "change geo.epsg")


def check_log(path: Path) -> str:
    """Open a sensor log, read its map prior and every frame through the entry audit (simimap.frame_check)."""
    from simimap.frame_check import FrameAudit
    from simimap.logio import read_log
    from simimap.prior import prior_from_log
    from testbed.sources import logged_scenario

    lg = read_log(path)
    logged_scenario(lg.metadata, path, ValueError)
    prior_from_log(lg)  # replay needs it
    audit = FrameAudit(lg.rig, str(path))
    n = sum(1 for _ in audit.check(lg.frames()))
    skipped = audit.skipped()
    note = f"; skipped: {', '.join(f'{k} {v}' for k, v in skipped.items())}" if skipped else ""
    return f"{path}: sensor log, {n} of {len(lg)} frames usable{note}: ok"
