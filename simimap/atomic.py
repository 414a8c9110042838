"""Finished output lands whole: a folder written beside its destination replaces it in one rename.

Every results folder this project writes carries a marker file (RESULT_MARKER: JSON with the format, the code
version and commit, the command and the resolved config's key), so that a later `--force` replaces only a folder that is
known to be ours, never a user's folder that merely exists at that path.
"""

from __future__ import annotations

import functools
import hashlib
import json
import shutil
import subprocess
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

RESULT_MARKER = ".simimap-result"
MARKER_FORMAT = "simimap-result"
# "$Format:%h$" in the repository; `git archive` writes the commit into it (.gitattributes: export-subst), so a tree
# exported without its .git still says which code it is
ARCHIVE_COMMIT_FILE = Path(__file__).with_name("COMMIT")


def move_into_place(done: Path, path: Path) -> None:
    """Rename the finished folder `done` to `path` (same filesystem), replacing an old `path` only once the new
    one is complete: the old one is renamed aside first and removed after, so a crash leaves one of the two."""
    if path.exists():
        old = path.parent / f".{path.name}.old-{uuid.uuid4().hex[:8]}"
        path.rename(old)
        done.rename(path)
        shutil.rmtree(old, ignore_errors=True)
    else:
        done.rename(path)


def code_version() -> str:
    """The installed distribution's version (a source tree run without installing says so)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("simimappose")
    except PackageNotFoundError:
        return "(not installed)"


@functools.cache
def code_commit() -> str:
    """The git commit of the code that runs: its checkout's HEAD ("+dirty" when tracked files differ from it), else
    the commit `git archive` wrote into ARCHIVE_COMMIT_FILE, else "unknown"."""
    root = str(Path(__file__).resolve().parents[1])
    try:
        head = subprocess.run(["git", "-C", root, "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              timeout=30)
        if head.returncode == 0:
            dirty = subprocess.run(["git", "-C", root, "status", "--porcelain", "--untracked-files=no"],
                                   capture_output=True, text=True, timeout=30).stdout.strip()
            return head.stdout.strip() + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return archived_commit(ARCHIVE_COMMIT_FILE)


def archived_commit(path: Path) -> str:
    """The commit a `git archive` export wrote into `path`; "unknown" while it still holds the placeholder."""
    try:
        text = path.read_text(encoding="utf-8").strip()
    except OSError:
        return "unknown"
    return text if text and not text.startswith("$Format") else "unknown"


def config_key(config: dict[str, Any]) -> str:
    """A hash of a resolved config (JSON types) and the code version: equal keys mean the same run would be
    repeated (sweep --resume skips it)."""
    text = json.dumps({"config": config, "version": code_version()}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def read_marker(folder: Path) -> dict[str, Any] | None:
    """The marker of a results folder written by this project, or None (no marker, or not ours)."""
    p = folder / RESULT_MARKER
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return doc if isinstance(doc, dict) and doc.get("format") == MARKER_FORMAT else None


def write_marker(folder: Path, command: str, key: str | None = None) -> Path:
    """Mark `folder` as a results folder of this project (what wrote it, and the key of its resolved config)."""
    doc = {"format": MARKER_FORMAT, "version": code_version(), "commit": code_commit(), "command": command,
           "config_key": key}
    p = folder / RESULT_MARKER
    p.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return p


def check_out_dir(out: Path, force: bool, flag: str = "--out") -> None:
    """Refuse a destination the command must not replace: a file; a non-empty folder without `force`; with
    `force`, a non-empty folder that holds no RESULT_MARKER (not written by this project). Raises ValueError."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"{flag} {out} exists and is not a directory; choose another path")
    if not out.exists() or not any(out.iterdir()):
        return
    if not force:
        raise ValueError(f"{flag} {out} is not empty; choose a new directory or pass --force to replace its results")
    if read_marker(out) is None:
        raise ValueError(f"{flag} {out} exists but holds no {RESULT_MARKER} marker, so it is not a simimap result "
                         "that --force may replace; choose another path or remove it yourself")


def partial_sibling(path: Path) -> Path:
    """A fresh hidden folder beside `path` (same filesystem, so it can be renamed onto it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.partial-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    return tmp


@contextmanager
def staged_dir(path: Path) -> Iterator[Path]:
    """Write a folder whole: yields a temporary sibling of `path` to write into; on success it replaces `path`
    (a RESULT_MARKER folder or an empty one: see check_out_dir), on an exception it is removed and `path` is left
    as it was."""
    tmp = partial_sibling(path)
    try:
        yield tmp
        if path.exists() and path.is_dir() and any(path.iterdir()) and read_marker(path) is None:
            raise ValueError(f"{path} holds files this project did not write (no {RESULT_MARKER} marker), so the "
                             "results were not moved there and it is left as it is; choose another path")
        move_into_place(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
