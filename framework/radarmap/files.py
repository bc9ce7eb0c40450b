"""Writing files so that a reader never sees half of one."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path


def atomic_write(path: str | Path, write: Callable[[str], object]) -> Path:
    """Call ``write(tmp_name)`` to write a temporary file beside ``path``, then rename it to ``path``.

    On any error the temporary file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


@contextmanager
def staging_directory(final_dir: str | Path) -> Iterator[Path]:
    """A temporary folder inside ``final_dir`` whose files move into ``final_dir`` on success.

    If the block raises, the staged files are deleted and nothing in ``final_dir`` changes.
    """
    final_dir = Path(final_dir)
    final_dir.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=".radarmap-staging-", dir=final_dir))
    try:
        yield stage
        for item in sorted(stage.iterdir()):
            os.replace(item, final_dir / item.name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
