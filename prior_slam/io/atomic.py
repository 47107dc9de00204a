"""Writing files so that a reader never sees half of one, and nothing is overwritten silently."""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from prior_slam.errors import OutputExistsError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def refuse_existing(path: str | os.PathLike[str], force: bool = False, what: str = 'output') -> Path:
    """Raise OutputExistsError if ``path`` exists and ``force`` is not set; return it as a Path."""
    p = Path(path)
    if p.exists() and not force:
        msg = f'{what} {str(p)!r} exists; choose another path or pass --force'
        raise OutputExistsError(msg)
    return p


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it over ``path`` in one step.

    The temporary keeps the target's suffix so writers that pick a format by extension
    (OpenCV) still work. On error the temporary is removed and ``path`` is untouched.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f'.{target.stem}.', suffix=f'.tmp{target.suffix}',
                               dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    # mkstemp creates the file readable by its owner only; give it the mode a plain open()
    # would (0666 less the umask), so a saved map is as readable as any other output.
    os.chmod(tmp_path, 0o666 & ~_umask())
    try:
        yield tmp_path
        with open(tmp_path, 'rb+') as handle:
            os.fsync(handle.fileno())
        os.replace(tmp_path, target)
    except BaseException:
        if tmp_path.is_dir():
            shutil.rmtree(tmp_path, ignore_errors=True)
        else:
            tmp_path.unlink(missing_ok=True)
        raise


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    return write_bytes_atomic(path, text.encode('utf-8'))
