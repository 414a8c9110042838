"""Issue 16: seeded fuzzing of every input kind through the real CLI in process. Each run corrupts packaged
scenarios and suites, a tiny recorded sensor log and GeoTIFF / PNG maps (FUZZ_CASES in all, over 200) and asserts
that each ends with exit 0 or a one-line exit-2 error, never a traceback. The files are corrupted, the drives
stay short: scenarios and suites go through `simimap check` (the same loading as run/sweep, without the
simulation), logs through `replay --method odometry` or `check` (every frame read and audited)."""

import io
import json
import os
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from bad_input_tools import assert_clean, run_cli, write_geotiff

ROOT = Path(__file__).resolve().parents[1]
SEED = int(os.environ.get("SIMIMAP_FUZZ_SEED", "16"))  # another seed: SIMIMAP_FUZZ_SEED=N pytest ...
N_SCENARIOS, N_SUITES, N_LOGS_REPLAYED, N_LOGS_CHECKED, N_GEOTIFFS, N_PNGS = 70, 40, 25, 35, 25, 15
FUZZ_CASES = N_SCENARIOS + N_SUITES + N_LOGS_REPLAYED + N_LOGS_CHECKED + N_GEOTIFFS + N_PNGS

# values a corrupted field may take: wrong signs, sizes, types, non-finite numbers
VALUES = [-1, 0, 1, 10**12, -(10**12), 0.5, -0.5, 1e300, float("nan"), float("inf"), "", "x" * 300, "summer",
          True, [], [1.0, 2.0, 3.0], [[0.0]], {"k": 1}, "../../etc", None]


def _bytes_mutation(data: bytes, rng: np.random.Generator) -> bytes:
    """One of: bit flips, a deleted span, inserted junk, a truncation, a duplicated span."""
    b = bytearray(data)
    n = max(len(b), 1)
    kind = rng.integers(5)
    if kind == 0:
        for i in rng.integers(0, n, size=int(rng.integers(1, 16))):
            if i < len(b):
                b[i] ^= 1 << int(rng.integers(8))
    elif kind == 1:
        i = int(rng.integers(0, n))
        del b[i : i + int(rng.integers(1, 64))]
    elif kind == 2:
        i = int(rng.integers(0, n))
        b[i:i] = rng.integers(0, 256, size=int(rng.integers(1, 32))).astype(np.uint8).tobytes()
    elif kind == 3:
        b = b[: int(rng.integers(0, n))]
    else:
        i = int(rng.integers(0, n))
        b[i:i] = b[i : i + int(rng.integers(1, 64))]
    return bytes(b)


def _leaves(node, path=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(node, list) and node and all(isinstance(v, dict) for v in node):
        for i, v in enumerate(node):
            yield from _leaves(v, (*path, i))
    else:
        yield path


def _set(node, path, value) -> None:
    for p in path[:-1]:
        node = node[p]
    if value is None and isinstance(node, dict):
        del node[path[-1]]
    else:
        node[path[-1]] = value


def _value_mutation(doc: dict, rng: np.random.Generator) -> dict:
    """A random leaf set to a random VALUE (None: deleted), a key renamed, or an unknown key added."""
    doc = json.loads(json.dumps(doc))
    leaves = [p for p in _leaves(doc) if p]
    kind = rng.integers(4)
    if kind <= 1 and leaves:
        _set(doc, leaves[int(rng.integers(len(leaves)))], VALUES[int(rng.integers(len(VALUES)))])
    elif kind == 2 and leaves:
        path = leaves[int(rng.integers(len(leaves)))]
        node = doc
        for p in path[:-1]:
            node = node[p]
        if isinstance(node, dict):
            node[f"{path[-1]}_typo"] = node.pop(path[-1])
    else:
        doc[f"unknown_{int(rng.integers(100))}"] = 1
    return doc


def _toml_case(text: str, rng: np.random.Generator) -> bytes:
    if rng.random() < 0.4:
        return _bytes_mutation(text.encode(), rng)
    doc = _value_mutation(tomllib.loads(text), rng)
    try:
        return tomli_w.dumps(_drop_none(doc)).encode()
    except (TypeError, ValueError):  # a value TOML cannot hold (e.g. a mixed list): corrupt the bytes instead
        return _bytes_mutation(text.encode(), rng)


def _drop_none(obj):
    if isinstance(obj, dict):
        return {k: _drop_none(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, list):
        return [_drop_none(v) for v in obj if v is not None]
    return obj


def _write_new(path: Path, data: bytes) -> None:
    """Replace a file by a new one (the fuzzed logs share the unmodified files with the original as hard links)."""
    path.unlink(missing_ok=True)
    path.write_bytes(data)


def _random_array(like: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    kind = rng.integers(9)
    shape = like.shape
    if kind == 0:
        return np.zeros((0,) + shape[1:], like.dtype)
    if kind == 1:
        return rng.random(tuple(int(rng.integers(0, 5)) for _ in range(int(rng.integers(0, 3)))))
    if kind == 2:
        return np.full(shape, np.nan)
    if kind == 3:
        return np.full(shape, np.inf)
    if kind == 4:
        return np.full(shape, 1e300)
    if kind == 5:
        return np.full(shape, "x", dtype="<U3")
    if kind == 6:
        return np.ones(shape, dtype=bool)
    if kind == 7:
        return np.full(shape, -1.0)
    return np.ones(shape, dtype=np.complex128)


def _array_mutation(log_dir: Path, rng: np.random.Generator) -> None:
    """One array of one frame file replaced by a random one (a valid .npz with bad content)."""
    frames = sorted((log_dir / "frames").glob("*.npz"))
    path = frames[int(rng.integers(len(frames)))]
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    key = sorted(arrays)[int(rng.integers(len(arrays)))]
    arrays[key] = _random_array(arrays[key], rng)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    _write_new(path, buf.getvalue())


def _log_mutation(log_dir: Path, rng: np.random.Generator) -> None:
    """Byte damage to one file of the log, or a corrupted field of its header or map prior."""
    kind = rng.integers(4)
    if kind == 0:
        header = json.loads((log_dir / "log.json").read_text())
        _write_new(log_dir / "log.json", json.dumps(_value_mutation(header, rng)).encode())
    elif kind == 1:
        prior = log_dir / "attachments" / "prior.json"
        _write_new(prior, json.dumps(_value_mutation(json.loads(prior.read_text()), rng)).encode())
    else:
        files = sorted(p for p in log_dir.rglob("*") if p.is_file())
        path = files[int(rng.integers(len(files)))]
        _write_new(path, _bytes_mutation(path.read_bytes(), rng))


@pytest.fixture(scope="module")
def geotiff(tmp_path_factory) -> bytes:
    return write_geotiff(tmp_path_factory.mktemp("map") / "map.tif", px_m=0.5).read_bytes()


def _link_copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, copy_function=os.link)
    return dst


def test_fuzzed_inputs_end_cleanly(tiny_log, geotiff, tmp_path, capsys):
    rng = np.random.default_rng(SEED)
    scenes = [(ROOT / "scenes" / f"{n}.toml").read_text() for n in ("smoke", "default", "paper_5km")]
    suites = [p.read_text() for p in sorted((ROOT / "benchmarks" / "suites").glob("*.toml"))]
    outcomes = {"exit 0": 0, "exit 2": 0}

    def run(args: list[str], where: str) -> None:
        rc, err = run_cli(capsys, args)
        assert_clean(rc, err, where)
        outcomes[f"exit {rc}"] += 1

    for i in range(N_SCENARIOS):
        p = tmp_path / f"scene{i}.toml"
        p.write_bytes(_toml_case(scenes[i % len(scenes)], rng))
        run(["check", str(p)], f"scenario {i}: {p.read_bytes()[:3000]!r}")
    for i in range(N_SUITES):
        p = tmp_path / f"suite{i}.toml"
        p.write_bytes(_toml_case(suites[i % len(suites)], rng))
        run(["check", str(p)], f"suite {i}: {p.read_bytes()[:3000]!r}")
    for i in range(N_LOGS_REPLAYED + N_LOGS_CHECKED):
        log = _link_copy(tiny_log, tmp_path / f"log{i}")
        (_array_mutation if i < N_LOGS_REPLAYED else _log_mutation)(log, rng)
        args = (["replay", str(log), "--method", "odometry", "--out", str(tmp_path / f"out{i}")]
                if i < N_LOGS_REPLAYED else ["check", str(log)])
        run(args, f"log {i}")
        shutil.rmtree(log)
    for i in range(N_GEOTIFFS):
        p = tmp_path / f"map{i}.tif"
        p.write_bytes(_bytes_mutation(geotiff[:2048], rng) + geotiff[2048:] if i % 2 else _bytes_mutation(geotiff, rng))
        run(["check", str(p)], f"geotiff {i}")
    for i in range(N_PNGS):
        log = _link_copy(tiny_log, tmp_path / f"plog{i}")
        png = log / "attachments" / "satellite.png"
        _write_new(png, _bytes_mutation(png.read_bytes(), rng))
        run(["check", str(log)], f"satellite png {i}")
        shutil.rmtree(log)
    print(f"fuzz seed {SEED}: {outcomes}")
    assert sum(outcomes.values()) == FUZZ_CASES >= 200
    # the corruption bites: most cases are refused, some still pass as valid input
    assert outcomes["exit 2"] > FUZZ_CASES // 2 and outcomes["exit 0"] > 0, outcomes
