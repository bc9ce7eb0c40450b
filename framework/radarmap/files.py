"""Writing files so that a reader never sees half of one, and a power cut leaves the old one or the new.

A file is written beside its name, its data flushed to the disk (``fsync``), renamed over the
name, and the folder's entry flushed too: without the flushes, a file system may put the rename
on the disk before the data, and a power cut (a vehicle's, in the field) leave an empty or
partial file under the new name.
"""

from __future__ import annotations

import errno
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from .errors import DataError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: Files are created with the permissions a plain ``open()`` would give them (mkstemp's are 0600).
FILE_MODE = 0o666 & ~_umask()


#: What a file system says when it cannot flush (some FUSE and network mounts): no flush, no error.
_CANNOT_SYNC = frozenset({errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP})


def sync_file(path: str | Path) -> None:
    """Flush a file's data to the disk; an error (EIO: the data did not reach it) is raised,
    but not a file system's saying that it cannot flush at all. Opened for writing: Windows
    flushes only such a handle."""
    fd = os.open(path, os.O_RDWR | getattr(os, "O_BINARY", 0))
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in _CANNOT_SYNC:
            raise
    finally:
        os.close(fd)


def sync_folder(path: str | Path) -> None:
    """Flush a folder's entries (its renames) to the disk, where the platform and file system
    can: not on Windows, which cannot open a folder, nor on file systems that refuse it."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: str | Path, write: Callable[[str], object]) -> Path:
    """Call ``write(tmp_name)`` to write a temporary file beside ``path``, flush it to the disk,
    rename it to ``path`` and flush the folder's entry.

    On any error the temporary file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        os.chmod(tmp, FILE_MODE)
        write(tmp)
        sync_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    sync_folder(path.parent)
    return path


#: The longest file or folder name most file systems take, in bytes.
NAME_MAX = 255


def check_writable_folder(folder: str | Path, what: str) -> Path:
    """Fail early, before any work, if ``folder`` cannot become an output folder."""
    folder = Path(folder)
    longest = max((len(os.fsencode(part)) for part in folder.parts), default=0)
    if longest > NAME_MAX:
        raise DataError(f"{what}: {folder} has a name of {longest} bytes; file systems take at most {NAME_MAX}")
    existing = folder
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise DataError(f"{what}: {existing} is a file, so {folder} cannot be an output folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise DataError(f"{what}: cannot write into {existing}")
    return folder


@contextmanager
def staging_directory(final_dir: str | Path) -> Iterator[Path]:
    """A temporary folder inside ``final_dir`` whose files move into ``final_dir`` on success.

    If the block raises, the staged files are deleted, nothing in ``final_dir`` changes, and a
    ``final_dir`` created for the purpose is removed again. Before anything moves, every
    destination is checked, so a conflict (a folder where a file goes, or a folder of other
    files where a map-tiles folder goes) leaves all as it was. A staged folder replaces a folder
    of its name whole (an earlier run's tiles). What the files replace is set aside in the stage
    until all have moved: if a move fails, the ones done are undone.
    """
    final_dir = Path(final_dir)
    created = not final_dir.exists()
    final_dir.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=".radarmap-staging-", dir=final_dir))
    try:
        yield stage
        items = sorted(stage.iterdir())
        for item in items:
            _check_replaceable(item, final_dir / item.name)
        _sync_tree(stage)
        _move_all(items, final_dir, stage)
        sync_folder(final_dir)
        if created:
            sync_folder(final_dir.parent)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        if created and final_dir.is_dir() and not any(final_dir.iterdir()):
            final_dir.rmdir()
        raise
    shutil.rmtree(stage, ignore_errors=True)


def _sync_tree(folder: Path) -> None:
    """Flush every file under ``folder`` and every folder's entries, before they move."""
    for root, _, files in os.walk(folder):
        for name in files:
            sync_file(Path(root) / name)
        sync_folder(root)


#: The file that marks a staged folder as one a later run may replace whole (a map-tiles store)
REPLACEABLE_FOLDER_MARK = "index.json"


def _check_replaceable(item: Path, target: Path) -> None:
    if not target.exists():
        return
    if target.is_dir() != item.is_dir():
        raise DataError(f"{target}: exists and is a {'folder' if target.is_dir() else 'file'}; "
                        f"cannot write the {'folder' if item.is_dir() else 'file'} {item.name} there")
    if target.is_dir() and any(target.iterdir()) and not (
            (item / REPLACEABLE_FOLDER_MARK).is_file() and (target / REPLACEABLE_FOLDER_MARK).is_file()):
        raise DataError(f"{target}: is a folder that is not empty and holds no {REPLACEABLE_FOLDER_MARK} "
                        f"(not an earlier run's output); not replacing it with {item.name}")


def _move_all(items: list[Path], final_dir: Path, stage: Path) -> None:
    """Move ``items`` (in ``stage``) into ``final_dir``, what they replace set aside in
    ``stage``; on an error, put everything back as it was before raising."""
    done: list[tuple[Path, Path, Path | None]] = []         # (staged item, target, set aside)
    try:
        for item in items:
            target = final_dir / item.name
            aside = None
            if target.exists():
                aside = stage / f".replaced-{item.name}"
                os.replace(target, aside)
            done.append((item, target, aside))
            os.replace(item, target)
    except BaseException:
        for item, target, aside in reversed(done):
            if target.exists() and not item.exists():
                os.replace(target, item)
            if aside is not None:
                os.replace(aside, target)
        raise
