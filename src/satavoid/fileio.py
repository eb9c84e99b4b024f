"""Atomic file output, shared by every stage: readers see the old file or the new, never half.

Every writer goes through a temporary file in the destination's folder and `os.replace`.
Files get the usual permissions, 0644 less the process umask (`tempfile.mkstemp` alone would
leave them 0600, unreadable to the rest of a team sharing a results folder). A temporary
output left by an interrupted run (`<name>.tmp`, `.<name>.tmp-<pid>`, ...) is removed by the
next run of the same writer (`remove_stale`), never by anyone else.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


FILE_MODE = 0o666 & ~_umask()  # 0644 under the usual umask 022
DIR_MODE = 0o777 & ~_umask()


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write `data` to `path` (parents created) through a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """UTF-8 text with "\\n" line ends, atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | Path, obj: Any) -> Path:
    """Indented, key-sorted JSON; NaN and infinities are an error (they are not JSON)."""
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True,
                                              allow_nan=False) + "\n")


def atomic_copy(src: str | Path, dst: str | Path) -> Path:
    return atomic_write_bytes(dst, Path(src).read_bytes())


def _fmt(v: Any) -> Any:
    return repr(float(v)) if isinstance(v, float | np.floating) else v


def write_csv(path: str | Path, columns: Sequence[str], rows: Sequence[dict]) -> Path:
    """Rows of dicts as CSV (floats by repr: round-trips exactly), atomically."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_fmt(r[c]) for c in columns])
    return atomic_write_text(path, buf.getvalue())


def fix_modes(root: str | Path) -> None:
    """Give every file under `root` FILE_MODE and every folder DIR_MODE (for outputs written
    by libraries that create their own files, e.g. a Parquet writer)."""
    root = Path(root)
    if root.is_file():
        os.chmod(root, FILE_MODE)
        return
    for dirpath, _dirs, files in os.walk(root):
        os.chmod(dirpath, DIR_MODE)
        for f in files:
            os.chmod(os.path.join(dirpath, f), FILE_MODE)


def remove_path(path: str | Path) -> None:
    """Remove a file or a folder tree if it exists."""
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def replace_path(tmp: str | Path, final: str | Path) -> None:
    """Swap a finished temporary file or folder into place. For a folder the old one is
    moved aside first and deleted only after the new one is in place."""
    tmp, final = Path(tmp), Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    if final.is_dir() and not final.is_symlink():
        old = final.with_name(f".{final.name}.old-{os.getpid()}")
        remove_path(old)
        os.replace(final, old)
        try:
            os.replace(tmp, final)
        except BaseException:
            os.replace(old, final)
            raise
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, final)


def stale_siblings(final: str | Path) -> list[Path]:
    """Temporary outputs of `final` left by an interrupted run: `<name>.tmp`, `<name>.tmp2`,
    `.<name>.tmp-<pid>`, `.<name>.<random>.tmp`, `.<name>.old-<pid>`."""
    final = Path(final)
    parent, name = final.parent, final.name
    if not parent.is_dir():
        return []
    pats = (f"{name}.tmp", f"{name}.tmp2", f".{name}.tmp-*", f".{name}.*.tmp",
            f".{name}.old-*", f".{name}.tmp")
    out: list[Path] = []
    for pat in pats:
        out.extend(p for p in parent.glob(pat) if p not in out)
    return sorted(out)


def remove_stale(*finals: str | Path) -> list[Path]:
    """Remove the stale temporary outputs of each of `finals`; returns what was removed."""
    removed = []
    for f in finals:
        for p in stale_siblings(f):
            remove_path(p)
            removed.append(p)
    return removed
