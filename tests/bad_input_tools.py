"""Helpers of the bad-input tests (test_bad_inputs.py, test_fuzz_inputs.py): the CLI in process, the clean-exit
check, and small GeoTIFFs."""

from pathlib import Path

import numpy as np

from testbed.cli import main

SMOKE_EPSG = 32648  # scenes use the default [geo]: UTM 48N around (105.9 E, 38.6 N)


def run_cli(capsys, args: list[str]) -> tuple[int, str]:
    """(exit status, stderr) of the CLI in this process; argparse's own exits included."""
    capsys.readouterr()
    try:
        rc = main(args)
    except SystemExit as exit_:
        rc = exit_.code
    return rc, capsys.readouterr().err


def assert_clean(rc: int, err: str, where: str) -> None:
    """Exit 0, or exit 2 with exactly one line and no traceback."""
    assert "Traceback" not in err, f"{where}: {err}"
    assert rc in (0, 2), f"{where}: exit {rc}: {err[-2000:]}"
    if rc == 2:
        errors = [ln for ln in err.strip().splitlines() if not ln.startswith("WARNING")]
        assert len(errors) == 1, f"{where}: {err}"


def write_geotiff(path: Path, px_m: float = 1.0, size: int = 64, crs: str | None = f"EPSG:{SMOKE_EPSG}",
                   dtype: str = "uint8", rotated: bool = False, offset_m: float = 0.0,
                   cover_m: float | None = None, tags: dict[str, str] | None = None) -> Path:
    """A small GeoTIFF around the default scene origin; cover_m: size it to cover that many metres; tags: GDAL
    metadata items."""
    import rasterio
    from rasterio.transform import Affine, from_origin

    from simimap.geo import GeoFrame

    geo = GeoFrame.from_lonlat(105.9, 38.6, SMOKE_EPSG)
    if cover_m is not None:
        size = int(cover_m / px_m)
    e0 = geo.origin_easting_m - size * px_m / 2 + offset_m
    n1 = geo.origin_northing_m + size * px_m / 2
    transform = from_origin(e0, n1, px_m, px_m)
    if rotated:
        transform = transform @ Affine.rotation(10.0)
    with rasterio.open(path, "w", driver="GTiff", width=size, height=size, count=3, dtype=dtype, crs=crs,
                       transform=transform) as dst:
        dst.write(np.full((3, size, size), 90, dtype=dtype))
        if tags:
            dst.update_tags(**tags)
    return path
