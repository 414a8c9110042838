"""`simimap` command line: parses arguments, runs an Experiment (or the sweep, recorder, bag converter, world
export), prints, and maps errors to exit codes; nothing else.

Everything heavy is imported inside the commands: the thread settings must be in place before numba, torch
and BLAS load, and the simulator (`sim`, which loads MuJoCo and gymnasium) is needed only by the commands that
simulate, so that `simimap replay LOG` runs on a recorded or real log without MuJoCo installed.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

log = logging.getLogger("simimap")


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (what is wrong, then where the usage is), exit status 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}; see {self.prog} --help\n")


def _overrides(args: argparse.Namespace):
    from testbed.sources import ScenarioOverrides

    return ScenarioOverrides(drive_season=args.drive_season, night=args.night, seed=args.seed,
                             max_duration_s=args.max_duration, realism=args.realism)


def _scenario(args: argparse.Namespace):
    from testbed.check import check_scenario_inputs
    from testbed.sources import load_scenario

    scenario = load_scenario(args.scene, _overrides(args))
    check_scenario_inputs(scenario)  # before minutes of world generation
    return scenario


def _check_out(out: Path, force: bool) -> Path:
    """Refuse to mix a new result into an old one: an existing non-empty DIR needs --force, and --force replaces
    only a folder this project wrote (its .simimap-result marker). Nothing is created here: the results are
    written into a temporary sibling and renamed onto DIR when complete (simimap.atomic.staged_dir)."""
    from simimap.atomic import check_out_dir

    try:
        check_out_dir(out, force)
    except ValueError as err:
        raise CliError(str(err)) from None
    return out


def _command_line(args: argparse.Namespace) -> str:
    """The command as typed, for the results folder's marker."""
    return " ".join(["simimap", *args.argv]) if getattr(args, "argv", None) is not None else f"simimap {args.command}"


def _folder_arg(flag: str, value: str) -> Path:
    """A flag that names a folder (made if missing): refused in one line when a file stands there."""
    path = Path(value)
    if path.exists() and not path.is_dir():
        raise CliError(f"{flag} {path} is a file, not a folder; give a folder path (it is created if missing)")
    return path


def _cache_dir(args: argparse.Namespace) -> Path:
    from testbed.experiment import DEFAULT_CACHE

    return _folder_arg("--cache-dir", args.cache_dir) if args.cache_dir else DEFAULT_CACHE


def _preset(args: argparse.Namespace) -> dict | None:
    """The PipelineConfig overrides of --preset (None: the defaults, which are the tuned preset)."""
    from simimap.methods import METHOD_PRESETS

    return None if args.preset == "tuned" else {"method": METHOD_PRESETS[args.preset].model_dump(mode="json")}


def cmd_run(args: argparse.Namespace) -> int:
    from simimap.methods import select_methods
    from testbed.experiment import Experiment, bev_saver
    from testbed.sources import SimulatedSource

    scenario = _scenario(args)
    out = _check_out(Path(args.out), args.force)
    on_frame = [bev_saver(_folder_arg("--save-bev", args.save_bev))] if args.save_bev else []
    source = SimulatedSource(scenario, worker=not args.sim_in_process, render_process=args.render_process)
    experiment = Experiment(source, select_methods(args.method), out, cache_dir=_cache_dir(args),
                            pipeline_overrides=_preset(args), on_frame=on_frame, progress=True,
                            command=_command_line(args))
    print(experiment.run().summary())
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from simimap.methods import select_methods
    from testbed.experiment import Experiment
    from testbed.sources import LogSource

    out = _check_out(Path(args.out), args.force)
    experiment = Experiment(LogSource(Path(args.log), args.map_ce90_m), select_methods(args.method), out,
                            cache_dir=_cache_dir(args), pipeline_overrides=_preset(args), progress=True,
                            command=_command_line(args))
    print(experiment.run().summary())
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    scenario = _scenario(args)
    if args.format == "mcap":
        from sim.bag import record_bag

        path = record_bag(scenario, Path(args.out), progress=sys.stderr.isatty(), overwrite=args.force)
        print(f"wrote ROS 2 bag {path}")
        return 0
    from sim.log import record_log

    path = record_log(scenario, Path(args.out), progress=sys.stderr.isatty(), overwrite=args.force)
    print(f"wrote sensor log {path}")
    return 0


def cmd_convert(args: argparse.Namespace) -> int:
    from simimap.logio import read_log
    from simimap.prior import prior_geo
    from simimap.rosbag import write_bag

    lg = read_log(Path(args.log))
    path = write_bag(Path(args.out), lg.rig, lg.frames(), lg.metadata, geo=prior_geo(lg), overwrite=args.force)
    print(f"wrote ROS 2 bag {path}")
    return 0


def cmd_localize(args: argparse.Namespace) -> int:
    from simimap.methods import select_methods
    from testbed.experiment import Experiment
    from testbed.sources import BagSource

    source = BagSource(Path(args.bag), Path(args.map), Path(args.route), topics=args.topics, calib=args.calib,
                       map_ce90_m=args.map_ce90_m)
    try:
        import rasterio  # noqa: F401  (the --map GeoTIFF needs it: say so in one line)
    except ImportError:
        raise CliError("localize reads the --map GeoTIFF with rasterio: pip install 'simimappose[geotiff]'") from None
    out = _check_out(Path(args.out), args.force)
    experiment = Experiment(source, select_methods(args.method), out, cache_dir=_cache_dir(args),
                            pipeline_overrides=_preset(args), progress=True, command=_command_line(args))
    print(experiment.run().summary())
    return 0


def cmd_world(args: argparse.Namespace) -> int:
    from sim.world.export import export_world
    from sim.world.generate import generate_world
    from simimap.atomic import staged_dir, write_marker

    scenario = _scenario(args)
    out = _check_out(Path(args.out), args.force)
    t0 = time.perf_counter()
    world = generate_world(scenario)
    with staged_dir(out) as tmp:
        paths = [out / p.relative_to(tmp) for p in export_world(world, tmp)]
        write_marker(tmp, _command_line(args))
    print(f"world {scenario.name}: {len(paths)} files in {out} ({time.perf_counter() - t0:.1f} s)")
    for p in paths:
        print(f"  {p}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from testbed.sweep import run_sweep

    print(run_sweep(Path(args.suite), Path(args.out), workers=args.workers, ray_address=args.ray,
                    resume=args.resume, force=args.force, command=_command_line(args)))
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    from testbed.check import check_path

    for path in args.paths:
        print(check_path(Path(path)))
    return 0


def cmd_train_similarity(args: argparse.Namespace) -> int:
    from sim.datasets import train_similarity_from_sim
    from simimap.atomic import staged_dir, write_marker

    out = _check_out(Path(args.out), args.force)
    with staged_dir(out) as tmp:
        pt, metrics = train_similarity_from_sim(tmp, seed=args.seed, minutes=args.minutes, n_worlds=args.worlds)
        write_marker(tmp, _command_line(args))
    pt = out / pt.relative_to(tmp)
    print(f"wrote {pt}")
    for k, v in metrics.items():
        print(f"  {k}: {v}")
    print("use it: copy the .pt and .toml into simimap/similarity/weights/ (the shipped weights)")
    return 0


def _scene_args(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("scene", nargs="?", default=None, help="scenario TOML or packaged name (default: default)")
    sp.add_argument("--drive-season", choices=("summer", "autumn", "winter"),
                    help="override drive.season (default: the scenario's)")
    sp.add_argument("--night", action="store_true",
                    help="drive at night, IR cameras for the BEV (default: the scenario's time of day)")
    sp.add_argument("--seed", type=int, help="override the scenario's seed (default: the scenario's)")
    sp.add_argument("--max-duration", type=float,
                    help="stop the drive after this many simulated seconds (default: the scenario's)")
    sp.add_argument("--realism", choices=("field", "ideal"),
                    help="override [realism] profile: field-grade sensors and prior map, or the exact testbed "
                         "(default: the scenario's)")


def _out_args(sp: argparse.ArgumentParser, what: str, default: str | None = None) -> None:
    """--out (required unless it has a default) and --force."""
    sp.add_argument("--out", required=default is None, default=default,
                    help=f"{what} to write (default: {default})" if default else f"{what} to write (required)")
    sp.add_argument("--force", action="store_true",
                    help=f"replace an existing, non-empty {what} (default: refuse)")


def _ce90_m(text: str) -> float:
    from simimap.geo import check_ce90_m

    try:
        return check_ce90_m(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"{err} (0 or more, e.g. 3.5)") from None


def _map_accuracy_arg(sp: argparse.ArgumentParser, default_text: str) -> None:
    sp.add_argument("--map-ce90-m", type=_ce90_m, metavar="M",
                    help="the satellite map's horizontal accuracy as its producer states it, CE90 in metres (e.g. "
                         "WorldView-3 without ground control: 3.5); added to every stated covariance "
                         f"(default: {default_text})")


def _method_args(sp: argparse.ArgumentParser, choices: tuple[str, ...]) -> None:
    sp.add_argument("--method", choices=choices, default="simimappose",
                    help="localization method, or all of them (default: simimappose)")
    sp.add_argument("--preset", choices=("tuned", "paper"), default="tuned",
                    help="the matching methods' configuration (simimap.methods.METHOD_PRESETS): tuned (chosen on "
                    "the tuning worlds, benchmarks/bench_variants.py) or the paper's exactly (default: tuned)")
    sp.add_argument("--cache-dir", help="satellite similarity cache (default: .cache/simimap in the cwd)")


def _bag_parsers(sub, method_choices: tuple[str, ...]) -> None:
    """The ROS 2 bag commands (issue 18; docs/YOUR_VEHICLE.md)."""
    cv = sub.add_parser("convert", help="convert a sensor log (npz) into a ROS 2 bag (MCAP)")
    cv.add_argument("log", help="sensor log directory written by `simimap record`")
    _out_args(cv, "bag directory")
    cv.set_defaults(func=cmd_convert)

    lz = sub.add_parser("localize", help="localize a ROS 2 bag against a GeoTIFF map and a GeoJSON route")
    lz.add_argument("bag", help="rosbag2 directory (MCAP or sqlite3) or a single .mcap file")
    lz.add_argument("--map", required=True, metavar="SAT.tif",
                    help="satellite orthophoto: north-up 8-bit RGB GeoTIFF in a UTM CRS (required)")
    lz.add_argument("--route", required=True, metavar="ROUTE.geojson",
                    help="planned route: a GeoJSON LineString in WGS84 lon/lat (required)")
    lz.add_argument("--calib", metavar="CALIB.yaml",
                    help="calibration overriding the bag's /tf_static, CameraInfo and custom data (default: none)")
    lz.add_argument("--topics", metavar="TOPICS.toml",
                    help="topic names and LiDAR field conventions (default: ouster-ros /ouster/points, /imu/data, "
                         "/gnss/fix, /gnss/heading, /cameras/*/image_raw/compressed)")
    _map_accuracy_arg(lz, "none declared")
    _method_args(lz, method_choices)
    _out_args(lz, "results directory")
    lz.set_defaults(func=cmd_localize)


def build_parser() -> argparse.ArgumentParser:
    from simimap.atomic import code_version
    from simimap.methods import ALL_METHODS, METHOD_NAMES  # loads numba: call after _set_threads

    method_choices = (*METHOD_NAMES, ALL_METHODS)
    p = _Parser(prog="simimap", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"simimap {code_version()}",
                   help="print the version and exit")
    p.add_argument("-v", "--verbose", action="store_true", help="log progress details (default: warnings only)")
    p.add_argument("--threads", type=int, help="threads per library (torch, numba, BLAS, the software renderer) "
                                               "(default: 1)")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="simulate a scenario and localize it")
    _scene_args(r)
    _method_args(r, method_choices)
    _out_args(r, "results directory", default="results/run")
    r.add_argument("--save-bev", metavar="DIR", help="also write the BEV image every 10 frames to DIR (PNG) "
                                                     "(default: none)")
    r.add_argument("--sim-in-process", action="store_true",
                   help="simulate in this process, between the localizer's frames (default: in a worker process "
                        "that runs ahead, on a core of its own; the same frames and metrics either way)")
    r.add_argument("--render-process", action="store_true",
                   help="render the cameras in a process of their own, while the LiDAR is cast (default: "
                        "rendered where the simulation runs)")
    r.set_defaults(func=cmd_run)

    rp = sub.add_parser("replay", help="localize a recorded sensor log (no simulator needed)")
    rp.add_argument("log", help="sensor log directory written by `simimap record`")
    _map_accuracy_arg(rp, "the log's own, which `simimap record` writes")
    _method_args(rp, method_choices)
    _out_args(rp, "results directory")
    rp.set_defaults(func=cmd_replay)

    rc = sub.add_parser("record", help="simulate a scenario and write its sensor log (or a ROS 2 bag)")
    _scene_args(rc)
    _out_args(rc, "log or bag directory")
    rc.add_argument("--format", choices=("npz", "mcap"), default="npz",
                    help="npz: the sensor log of docs/LOG_FORMAT.md; mcap: a ROS 2 bag (docs/YOUR_VEHICLE.md) "
                         "(default: npz)")
    rc.set_defaults(func=cmd_record)

    w = sub.add_parser("world", help="write the satellite map, route and appearance previews of a scenario")
    _scene_args(w)
    _out_args(w, "world directory")
    w.set_defaults(func=cmd_world)

    sw = sub.add_parser("sweep", help="many runs from a suite TOML, one table")
    sw.add_argument("suite", help="suite TOML (see benchmarks/suites/)")
    _out_args(sw, "sweep directory")
    sw.add_argument("--workers", type=int, default=1, help="parallel worker processes, spawned (default: 1)")
    sw.add_argument("--ray", metavar="ADDRESS",
                    help="run on a Ray cluster at ADDRESS, needs `pip install ray` (default: local processes)")
    sw.add_argument("--resume", action="store_true",
                    help="continue the sweep in --out: skip runs finished with the same resolved config and code "
                         "version, rerun the others (default: a new sweep)")
    sw.set_defaults(func=cmd_sweep)

    ck = sub.add_parser("check", help="validate scenario or suite TOMLs, sensor logs and GeoTIFF maps before a run")
    ck.add_argument("paths", nargs="+", metavar="PATH",
                    help="scenario or suite TOML, sensor log folder, or GeoTIFF map (.tif)")
    ck.set_defaults(func=cmd_check)

    t = sub.add_parser("train-similarity", help="train the road-similarity U-Net on the testbed's imagery")
    _out_args(t, "training directory")
    t.add_argument("--seed", type=int, default=0, help="training seed (default: 0)")
    t.add_argument("--minutes", type=float, default=None, help="cap on the training time (default: the config's)")
    t.add_argument("--worlds", type=int, default=8,
                   help="procedural worlds rendered for training images (default: 8)")
    t.set_defaults(func=cmd_train_similarity)
    _bag_parsers(sub, method_choices)
    return p


def _set_threads(n: int | None) -> None:
    """Threads for torch/OpenMP, numba and BLAS, set before those libraries load. Default 1: the stages run one
    after another, and on a shared 2-core machine extra threads mostly spin (torch at 250x250 px: 47 ms on one
    thread, 590 ms on two while another process was busy). kiss-icp's registration and the U-Net always run on
    one thread: their parallel reductions would make the results depend on the thread count."""
    # LP_NUM_THREADS: Mesa's llvmpipe, the software rasterizer that renders the cameras
    for var in ("OMP_NUM_THREADS", "NUMBA_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "LP_NUM_THREADS"):
        if n is not None:
            os.environ[var] = str(n)
        else:
            os.environ.setdefault(var, "1")


def _threads_arg(argv: list[str] | None) -> int | None:
    """--threads, read before the full parser is built (building it loads numba through the method registry)."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--threads")
    known, _ = pre.parse_known_args(argv)
    try:
        return None if known.threads is None else int(known.threads)
    except ValueError:  # the full parser reports it
        return None


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")  # before any `import mujoco` (headless rendering)
    _set_threads(_threads_arg(argv))
    args = build_parser().parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    try:
        return args.func(args)
    except (CliError, ValueError, OSError) as err:
        # ScenarioError, LogError, SweepError and every library input error are ValueErrors whose message says
        # what to fix; an OSError (no such file, permission denied, a name too long, a full disk) names its file
        if args.verbose:
            log.exception("failed")
        print(f"simimap {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"simimap {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
