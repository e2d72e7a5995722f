"""Atomic artifact writes, output-folder safety and content hashes.

Nothing half-written is ever left on disk, every JSON we write is strict (non-finite numbers become
null), and a folder is only ever replaced when it is recognisably our own earlier output: it holds
OUTPUT_MARKER, the manifest `atomic_directory` writes listing every file and folder it put there,
and nothing else. An empty folder is also replaceable. Anything else is refused with an
OutputError unless the caller passes force=True (the CLI's --force). An existing *file* where a
folder is wanted is always refused.

A folder being written is staged beside its target as `.NAME.pid<PID>.<random>.partial`;
`clean_stale_partials` removes the ones whose process is gone (a killed run).
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from .errors import OutputError

OUTPUT_MARKER = ".usv-nmpc-output.json"  # manifest of a folder we wrote (see the module docstring)


_UMASK = os.umask(0)
os.umask(_UMASK)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")


def strict_json_value(obj: Any) -> Any:
    """`obj` with NaN / inf (Python or NumPy) replaced by None, so it is strict JSON (RFC 8259)."""
    if isinstance(obj, dict):
        return {k: strict_json_value(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json_value(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict_json_value(obj.tolist())
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if np.isfinite(v) else None
    return obj


def dumps_json(obj: Any) -> str:
    """Strict JSON text: a non-finite number is written as null (the producer says why in a field)."""
    return json.dumps(strict_json_value(obj), indent=2, sort_keys=True, default=_json_default,
                      allow_nan=False) + "\n"


def read_json(path: str | os.PathLike, what: str = "a JSON file", error: type[Exception] = ValueError) -> Any:
    """The JSON in `path`; text that is not JSON raises `error` naming the file and what it should hold."""
    try:
        return json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:  # RecursionError: nested too deep
        raise error(f"{path}: not valid JSON, expected {what} ({exc})") from None


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write to a temporary file in the same folder, fsync, then rename over `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the file the user's usual mode
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    return atomic_write_text(path, dumps_json(obj))


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    except OverflowError:
        return False
    return True


def _tree(folder: Path) -> set[str]:
    """Relative paths of every file and folder under `folder` (symlinks not followed)."""
    out = set()
    for root, dirs, files in os.walk(folder):
        rel = Path(root).relative_to(folder)
        out.update(str(rel / n) for n in dirs + files)
    return out


def foreign_entries(folder: str | os.PathLike) -> list[str]:
    """What in an existing folder we did not write: [] for an empty folder or our own earlier
    output (everything in it listed by its OUTPUT_MARKER), else the unknown entries (all of them
    if there is no marker)."""
    folder = Path(folder)
    found = _tree(folder) - {OUTPUT_MARKER}
    try:
        listed = set(json.loads((folder / OUTPUT_MARKER).read_text())["entries"])
    except (OSError, ValueError, KeyError, TypeError):
        listed = set()
    return sorted(found - listed)


def _writable_parent(path: Path, what: str) -> None:
    """The nearest existing ancestor of `path` is a folder we may create entries in."""
    anc = path.parent
    while not anc.exists():
        if anc.parent == anc:
            break
        anc = anc.parent
    if not anc.is_dir():
        raise OutputError(f"{what} {path}: {anc} is not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise OutputError(f"{what} {path}: cannot write in {anc} (permission denied)")


def check_output_dir(path: str | os.PathLike, force: bool = False, what: str = "output folder",
                     replace: bool = True) -> Path:
    """Refuse an output folder we cannot or may not write, before any work starts.

    replace=True: the folder will be replaced as a whole (see the module docstring).
    replace=False: files are added to it (a resumable study): it only has to be a writable folder.
    """
    path = Path(path)
    if path.exists() or path.is_symlink():
        if not path.is_dir():
            raise OutputError(f"{what} {path} is an existing file, not a folder; choose another path")
        if not os.access(path, os.W_OK | os.X_OK):
            raise OutputError(f"{what} {path} is not writable (permission denied)")
        if replace:
            if not os.access(path.parent, os.W_OK | os.X_OK):
                raise OutputError(f"{what} {path}: cannot replace it, {path.parent} is not writable")
            foreign = [] if force else foreign_entries(path)
            if foreign:
                shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3 else "")
                legacy = ("" if (path / OUTPUT_MARKER).exists()
                          else f" (no {OUTPUT_MARKER}: not our output, or written by an older usv-nmpc)")
                raise OutputError(
                    f"{what} {path} holds files usv-nmpc did not write ({shown}){legacy}; it would be replaced. "
                    f"Choose a new folder, or pass --force to replace it")
    else:
        _writable_parent(path, what)
    return path


def write_marker(folder: Path) -> None:
    """List everything now in `folder` as ours (called just before it is published)."""
    entries = sorted(_tree(folder) - {OUTPUT_MARKER})
    (folder / OUTPUT_MARKER).write_text(json.dumps({"written_by": "usv-nmpc", "entries": entries}, indent=1))


@contextmanager
def atomic_directory(path: str | os.PathLike, force: bool = False) -> Iterator[Path]:
    """Yield a staging folder; on success it replaces `path` in one rename, on error it is removed.

    A reader therefore sees either the old complete folder or the new complete one. `path` may be
    replaced only if it is our own earlier output or empty (else OutputError, checked before the
    work and again before the rename), or with force=True.
    """
    path = Path(path)
    check_output_dir(path, force)
    path.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{path.name}.pid{os.getpid()}.", suffix=".partial", dir=path.parent))
    os.chmod(stage, 0o777 & ~_UMASK)
    try:
        yield stage
        write_marker(stage)
        old = None
        if path.exists() or path.is_symlink():
            check_output_dir(path, force)  # nothing foreign was added while we worked
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            if old.exists():
                shutil.rmtree(old)
            os.replace(path, old)
        os.replace(stage, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise


_PARTIAL = re.compile(r"^\.(?P<name>.+)\.pid(?P<pid>\d+)\..*\.partial$")
_OLD = re.compile(r"^\.(?P<name>.+)\.old-(?P<pid>\d+)$")


def clean_stale_partials(folder: str | os.PathLike) -> list[Path]:
    """Remove staging folders in `folder` left by a process that is gone (SIGKILL, power loss).

    A `.NAME.old-PID` (the previous version, set aside for the final rename) is put back when the
    kill came between the two renames and NAME is missing; otherwise it is removed. Returns what
    was removed or restored. A live process's staging folders are never touched.
    """
    folder = Path(folder)
    done = []
    if not folder.is_dir():
        return done
    for entry in folder.iterdir():
        m = _PARTIAL.match(entry.name) or _OLD.match(entry.name)
        if m is None or not entry.is_dir() or pid_alive(int(m["pid"])):
            continue
        target = folder / m["name"]
        if m.re is _OLD and not target.exists():
            os.replace(entry, target)
        else:
            shutil.rmtree(entry, ignore_errors=True)
        done.append(entry)
    return done


def sha256_file(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def sha256_json(obj: Any) -> str:
    """Stable hash of a JSON-able object (settings keys for caches)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=_json_default).encode()).hexdigest()
