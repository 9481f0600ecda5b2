"""Write-to-temp-then-rename helpers.

Every output that a user or a resumed run may read later is written through these, so that an interrupted
run (Ctrl-C, a killed job, a full disk) leaves either the previous complete file or the new complete file,
never a half-written one. The temporary file lives in the destination folder because ``os.replace`` is only
atomic within one file system.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterable, Iterator

__all__ = ["atomic_path", "atomic_write_text", "atomic_write_pieces", "atomic_write_bytes"]

# mkstemp creates files readable by the owner only; results should get the permissions an ordinary
# open() would give them. The umask can only be read by setting it, so do that once, at import.
_UMASK = os.umask(0)
os.umask(_UMASK)


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: Path) -> None:
    # The rename itself is only durable once the directory entry is on disk; some platforms (Windows)
    # cannot open a directory, and losing durability there is better than failing the write.
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, durable: bool = True) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it is synced and renamed onto ``path``.

    The body writes the complete file to the yielded path (with any library: h5py, meshio, plain open).
    If the body raises, the temporary file is removed and ``path`` is left untouched. ``durable=False``
    skips the fsyncs: the rename still keeps a crashed or killed process from leaving a half-written file
    (the kernel has the data), only a power cut may lose it; for files rewritten at every dump, where the
    fsyncs cost 10 ms a frame.
    """
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    folder.mkdir(parents=True, exist_ok=True)
    # A leading dot keeps half-written files out of ParaView's file-series grouping and of globbing users;
    # the target's suffix is kept last so libraries that pick a format from the name still work.
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp" + target.suffix, dir=folder)
    os.close(fd)
    tmp = Path(tmp_name)
    with contextlib.suppress(OSError):
        os.chmod(tmp, 0o666 & ~_UMASK)
    try:
        yield tmp
        if durable:
            _fsync_file(tmp)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    if durable:
        _fsync_dir(folder)


def atomic_write_bytes(path: str | os.PathLike, data: bytes, durable: bool = True) -> None:
    """Replace ``path`` with ``data`` atomically."""
    with atomic_path(path, durable) as tmp:
        with open(tmp, "wb") as handle:
            handle.write(data)


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8", durable: bool = True) -> None:
    """Replace ``path`` with ``text`` atomically (LF line endings on every platform)."""
    atomic_write_bytes(path, text.encode(encoding), durable)


# Characters of text gathered before they are encoded and written (atomic_write_pieces).
_WRITE_CHARS = 1 << 20


def atomic_write_pieces(path: str | os.PathLike, pieces: Iterable[str], encoding: str = "utf-8",
                        durable: bool = True) -> None:
    """Replace ``path`` with the concatenated ``pieces`` of text atomically, written about a megabyte at a time:
    the text of a large aggregate never exists whole (LF line endings on every platform)."""
    with atomic_path(path, durable) as tmp:
        with open(tmp, "wb") as handle:
            held, size = [], 0
            for piece in pieces:
                held.append(piece)
                size += len(piece)
                if size >= _WRITE_CHARS:
                    handle.write("".join(held).encode(encoding))
                    held, size = [], 0
            handle.write("".join(held).encode(encoding))
