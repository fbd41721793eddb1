"""Atomic output: every file and folder uasim writes is either complete or absent.

- A file is written to a hidden temporary sibling and renamed onto its name (:func:`atomic_path`).
- An output folder is built as a hidden temporary sibling holding a manifest
  (``uasim-manifest.json``: what wrote it and the list of its files), then renamed onto its name
  (:func:`atomic_dir`). An existing folder with a uasim manifest is replaced whole, so a re-run never
  merges into old output; a non-empty folder without one is refused unless ``overwrite=True``
  (``--overwrite`` on the command line). :func:`check_output_dir` makes the same checks up front, so a
  command can refuse a bad output location before any work.
- Temporary siblings are named ``.<name>.uasim-tmp.<pid>.<random>[suffix]`` (and a replaced folder
  is parked for a moment as ``.<name>.uasim-old.<pid>.<random>``). A process that dies without running
  its clean-up (SIGKILL, out of memory) leaves one behind; the next write to the same name removes
  the siblings whose process is gone. The pattern cannot match a user's file: it needs the
  ``.uasim-tmp.`` tag, a process id and the random part.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
import shutil
from collections.abc import Iterator, Mapping
from pathlib import Path

from uasim.errors import InputError

__all__ = [
    "MANIFEST_NAME",
    "atomic_dir",
    "atomic_path",
    "check_output_dir",
    "check_parent_writable",
    "open_input",
    "read_manifest",
    "remove_stale_temps",
]

MANIFEST_NAME = "uasim-manifest.json"
_TAGS = ("uasim-tmp", "uasim-old")


def _parent(path: Path) -> Path:
    return path.parent if str(path.parent) else Path(".")


def check_parent_writable(path: str | os.PathLike) -> Path:
    """Return ``path`` as a Path after checking that its folder exists and can be written.

    Raises :class:`InputError` naming the path otherwise.
    """
    path = Path(path)
    parent = _parent(path)
    if path.is_dir():
        raise InputError(f"output {str(path)!r} is a directory; give a file name")
    if not parent.is_dir():
        raise InputError(f"output folder {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"output folder {str(parent)!r} is not writable")
    return path


def read_manifest(path: str | os.PathLike) -> dict | None:
    """The manifest of a folder uasim wrote, or None when ``path`` holds no valid one."""
    try:
        data = json.loads((Path(path) / MANIFEST_NAME).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("written_by") == "uasim" else None


def check_output_dir(path: str | os.PathLike, *, overwrite: bool = False) -> Path:
    """Check, before any work, that ``path`` can become an output folder; return it as a Path.

    Allowed: a new name in an existing writable folder, an empty folder, a folder uasim wrote (it
    has a manifest; it will be replaced whole), or any folder when ``overwrite`` is true. Anything
    else raises :class:`InputError` naming the path and what to do.
    """
    path = Path(path)
    parent = _parent(path)
    if path.name in ("", ".", "..") or Path.cwd().resolve().is_relative_to(path.resolve()):
        raise InputError(f"output folder {str(path)!r} is the current folder or above it; give a new folder name")
    if path.exists() and not path.is_dir():
        raise InputError(f"output {str(path)!r} exists and is not a folder")
    if not parent.is_dir():
        raise InputError(f"output folder {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"output folder {str(parent)!r} is not writable")
    if path.is_dir():
        if not os.access(path, os.W_OK | os.X_OK):
            raise InputError(f"output folder {str(path)!r} is not writable")
        if not overwrite and read_manifest(path) is None and any(path.iterdir()):
            raise InputError(f"output folder {str(path)!r} exists and was not written by uasim (it has no "
                             f"{MANIFEST_NAME}); give a new folder or --overwrite to replace it")
    return path


def _temp_name(name: str, tag: str = "uasim-tmp") -> str:
    return f".{name}.{tag}.{os.getpid()}.{secrets.token_hex(4)}"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return pid > 0
    return True


def remove_stale_temps(path: str | os.PathLike) -> list[Path]:
    """Remove the temporary siblings of ``path`` left by uasim processes that are no longer running.

    Returns what was removed. Siblings of a live process (another run writing to the same place, or
    this one) are left alone.
    """
    path = Path(path)
    parent = _parent(path)
    pattern = re.compile(rf"^\.{re.escape(path.name)}\.(?:{'|'.join(_TAGS)})\.(\d+)\.[0-9a-f]{{8}}(?:\.\w+)?$")
    removed = []
    try:
        entries = list(parent.iterdir())
    except OSError:
        return removed
    for entry in entries:
        match = pattern.match(entry.name)
        if match is None or _pid_alive(int(match.group(1))):
            continue
        with contextlib.suppress(OSError):
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
            removed.append(entry)
    return removed


def open_input(path: str | os.PathLike, mode: str = "r", *, label: str = "file", kind: str = "file", **kwargs):
    """Open a user-given input file; a missing, directory or unreadable path raises InputError.

    ``label`` names the file in messages ("trajectory file 'x.csv' does not exist"), ``kind`` says what a
    directory should have been ("'runs' is a directory, not a trajectory CSV file"). Keyword arguments go
    to :func:`open`.
    """
    path = Path(path)
    try:
        return open(path, mode, **kwargs)
    except FileNotFoundError:
        raise InputError(f"{label} {str(path)!r} does not exist") from None
    except IsADirectoryError:
        raise InputError(f"{str(path)!r} is a directory, not a {kind}") from None
    except PermissionError:
        raise InputError(f"{label} {str(path)!r} is not readable") from None


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` with the same suffix; rename it onto ``path`` on success.

    The suffix is kept because some writers (USD, image and point-cloud libraries) pick the format
    from the extension. On any exception the temporary file is removed and ``path`` is untouched.
    Stale temporary siblings of ``path`` from dead processes are removed first.
    """
    path = check_parent_writable(path)
    remove_stale_temps(path)
    tmp_path = _parent(path) / (_temp_name(path.name) + (path.suffix or ".tmp"))
    fd = os.open(tmp_path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666 & ~_umask())
    os.close(fd)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def _manifest(root: Path, info: Mapping[str, object] | None) -> dict:
    from uasim._version import __version__

    files = sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())
    return {"written_by": "uasim", "uasim_version": __version__, **dict(info or {}),
            "files": [{"path": f, "bytes": (root / f).stat().st_size} for f in files]}


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike, *, overwrite: bool = False,
               manifest: Mapping[str, object] | None = None) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; on success it replaces ``path`` whole.

    The folder gets ``uasim-manifest.json`` (``manifest`` entries, e.g. the command, plus the list of
    files and their sizes; no dates, so the same run gives the same bytes). ``path`` must pass
    :func:`check_output_dir`. An existing ``path`` is moved aside, the new folder renamed into place and
    the old one removed, so ``path`` is at every moment the complete result of one run or absent. On any
    exception the temporary folder is removed and ``path`` is left as it was.
    """
    path = check_output_dir(path, overwrite=overwrite)
    remove_stale_temps(path)
    parent = _parent(path)
    tmp = parent / _temp_name(path.name)
    tmp.mkdir()
    try:
        yield tmp
        data = _manifest(tmp, manifest)
        (tmp / MANIFEST_NAME).write_text(json.dumps(data, indent=1) + "\n")
        old = None
        if path.exists():
            old = parent / _temp_name(path.name, "uasim-old")
            os.rename(path, old)
        os.rename(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
