"""Folders as bytes: how a trained model crosses a process or machine boundary in a job result."""
from __future__ import annotations

import io
import os
import tarfile
from pathlib import Path

from ..utils.io import atomic_directory


def pack_folder(path: str | os.PathLike) -> bytes:
    """The folder's files as an uncompressed tar in memory, byte-identical for identical files
    (sorted names, zero times and owners)."""
    path = Path(path)
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.PAX_FORMAT) as tar:
        for f in sorted(p for p in path.rglob("*") if p.is_file()):
            data = f.read_bytes()
            info = tarfile.TarInfo(f.relative_to(path).as_posix())
            info.size, info.mtime, info.mode = len(data), 0, 0o644
            tar.addfile(info, io.BytesIO(data))
    return buf.getvalue()


def unpack_folder(data: bytes, dest: str | os.PathLike) -> Path:
    """Write a `pack_folder` tar to `dest`, replacing it in one rename (atomic_directory)."""
    dest = Path(dest)
    with tarfile.open(fileobj=io.BytesIO(data), mode="r") as tar, atomic_directory(dest) as stage:
        tar.extractall(stage, filter="data")  # refuses absolute paths, "..", links out of the folder
    return dest


__all__ = ["pack_folder", "unpack_folder"]
