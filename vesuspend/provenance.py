"""Provenance shared by every stage: what produced a result, with what, and how long it took;
and the atomic writes that keep a killed run from leaving a half-written result.

Standard library only, so that every stage (meshes -> fem_dns -> closure -> dpm) may import it
without pulling in gmsh, dolfinx or another stage.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import socket
import subprocess
import tempfile
from importlib import metadata
from pathlib import Path

_REPO = Path(__file__).resolve().parent.parent


def project_version() -> str:
    """Package version plus the git commit (with ``-dirty`` when the tree has local edits)."""
    try:
        version = metadata.version("vesuspend")
    except metadata.PackageNotFoundError:
        version = "unknown"
    try:
        commit = subprocess.run(["git", "-C", str(_REPO), "describe", "--always", "--dirty"],
                                capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return f"{version}+{commit}" if commit else version


def provenance(**extra) -> dict:
    """A provenance record: version, host, time stamp (UTC), plus the caller's fields."""
    record = {
        "version": project_version(),
        "host": socket.gethostname(),
        "machine": f"{platform.machine()} {os.cpu_count()} cores, {platform.python_implementation()} {platform.python_version()}",
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    record.update(extra)
    return record


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename, so that a killed run
    never leaves a half-written result behind."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        # mkstemp makes the file private (0600); results get the permissions of an ordinary file
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_json(path: str | os.PathLike, data) -> None:
    """``atomic_write_text`` for a JSON document (indented, keys in insertion order)."""
    atomic_write_text(path, json.dumps(data, indent=2, default=json_default) + "\n")


def json_default(obj):
    """``json.dumps`` default of every record writer: numpy scalars and arrays as lists."""
    # numpy scalars and arrays without importing numpy here
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"cannot write {type(obj).__name__} to JSON")
