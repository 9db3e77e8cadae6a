"""Where a vehicle keeps its files, and its flight logs' directory (names, listing, bounds, locks).

The per-user data directory is ``$TRICOPTER_SITL_DATA_DIR``, else ``$XDG_DATA_HOME/tricopter-sitl``,
else ``~/.local/share/tricopter-sitl`` (the XDG base directory rule, as PX4 SITL keeps its
``rootfs`` per build). Vehicle N's flight logs are ``ROOT/vehicle-N/log/YYYY-MM-DD/HH_MM_SS.ulg``,
PX4's layout on its SD card, named by the UTC date and time the log began. ROOT is the data
directory, or the launcher's ``--log-dir``.

The logger holds an exclusive ``flock`` on the log it is writing, for as long as it writes it;
LOG_ERASE (gcs_bridge/logs.py) and the logger's own bound keep a locked file. A lock goes with its
process, so a logger that died leaves no file that can never be erased.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import fcntl
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

DATA_DIR_ENV = "TRICOPTER_SITL_DATA_DIR"
APP = "tricopter-sitl"
LOG_SUFFIX = ".ulg"
RECORDING_SUFFIX = ".mcap"  # a flight's Foxglove recording, beside its ULog (removed with it)
NAME_FORMAT = "%Y-%m-%d/%H_%M_%S"  # the log's UTC start: a date directory and a time-of-day name


def data_dir(env: dict[str, str] | None = None) -> Path:
    """The per-user data directory (not created here)."""
    e = os.environ if env is None else env
    if e.get(DATA_DIR_ENV):
        return Path(e[DATA_DIR_ENV])
    home = Path(e.get("HOME", "~")).expanduser()
    base = Path(e["XDG_DATA_HOME"]) if e.get("XDG_DATA_HOME") else home / ".local" / "share"
    return base / APP


def vehicle_dir(root: Path, vid: int | str) -> Path:
    """Vehicle ``vid``'s own directory under ROOT."""
    return Path(root) / f"vehicle-{vid}"


def flight_log_dir(root: Path, vid: int | str) -> Path:
    """Where vehicle ``vid``'s flight logs go (ROOT/vehicle-N/log)."""
    return vehicle_dir(root, vid) / "log"


@dataclass(frozen=True)
class LogFile:
    """One flight log on disk: its path, when it began (UTC, s since 1970) and its size now [bytes]."""

    path: Path
    time_utc: int
    size: int


def _time_of(log_dir: Path, path: Path) -> int:
    rel = path.relative_to(log_dir).with_suffix("").as_posix()
    if rel.count("_") == 3:  # a suffix _K (two logs begun in one second) does not change the time
        rel = rel.rsplit("_", 1)[0]
    try:
        t = dt.datetime.strptime(rel, NAME_FORMAT)
    except ValueError:
        return int(path.stat().st_mtime)  # a file put there by hand: its modification time
    return int(t.replace(tzinfo=dt.UTC).timestamp())


def list_logs(log_dir: Path) -> list[LogFile]:
    """The logs in ``log_dir`` (its date directories), oldest first; none if it does not exist."""
    d = Path(log_dir)
    out = []
    for p in sorted(d.glob(f"*/*{LOG_SUFFIX}")) if d.is_dir() else ():
        try:
            out.append(LogFile(p, _time_of(d, p), p.stat().st_size))
        except OSError:  # erased between the listing and the stat
            continue
    return sorted(out, key=lambda f: (f.time_utc, f.path.as_posix()))


def new_log_path(log_dir: Path, when: dt.datetime) -> Path:
    """A path for a log that begins at ``when`` (UTC): ``DATE/HH_MM_SS.ulg``, ``_1``, ... if taken."""
    stem = Path(log_dir) / when.astimezone(dt.UTC).strftime(NAME_FORMAT)
    p = stem.with_suffix(LOG_SUFFIX)
    k = 0
    while p.exists():
        k += 1
        p = stem.parent / f"{stem.name}_{k}{LOG_SUFFIX}"
    return p


def open_locked(path: Path) -> BinaryIO:
    """Create ``path`` (and its directory) for writing, holding an exclusive lock on it until closed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fh = open(path, "xb")  # noqa: SIM115 (the caller closes it)
    fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    return fh


def is_being_written(path: Path) -> bool:
    """Does a process hold the writer's lock on ``path``?"""
    try:
        with open(path, "rb") as fh:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
            return False
    except FileNotFoundError:
        return False


def remove_log(path: Path) -> bool:
    """Remove a log that nobody writes, its recording beside it (the .mcap, sitl/view/record.py), and
    its date directory once empty; False if it is being written."""
    if is_being_written(path):
        return False
    path.with_suffix(RECORDING_SUFFIX).unlink(missing_ok=True)
    try:
        path.unlink()
    except FileNotFoundError:
        return True
    with contextlib.suppress(OSError):  # other logs of that day
        path.parent.rmdir()
    return True


def bound_logs(log_dir: Path, max_files: int, max_bytes: int) -> list[Path]:
    """Remove the oldest logs not being written until at most ``max_files`` remain and they take at
    most ``max_bytes``; the removed paths."""
    logs = list_logs(log_dir)
    total = sum(f.size for f in logs)
    removed = []
    for f in logs:
        if len(logs) - len(removed) <= max_files and total <= max_bytes:
            break
        if remove_log(f.path):
            removed.append(f.path)
            total -= f.size
    return removed


def write_json_atomic(path: Path, doc: object, *, sort_keys: bool = False) -> None:
    """Write ``doc`` as JSON to ``path`` atomically (a temporary file beside it, fsync, rename): a crash
    leaves the old file or the new one, never half of one. OSError (or ValueError for a NaN) on failure,
    and nothing is left behind."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}-", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(doc, fh, indent=1, sort_keys=sort_keys, allow_nan=False)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
