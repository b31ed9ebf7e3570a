"""Atomic writes of files and folders: a reader sees the old content or the new one, never a part of either.

A file is written to a temporary file in the same folder (same filesystem, so the rename is atomic), flushed
and fsync'd, then ``os.replace``'d over the target, and the folder is fsync'd so that the rename itself
survives a power cut. A folder is built under a temporary sibling name and swapped into place at the end.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import secrets
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

_AT_FDCWD = -100
_RENAME_EXCHANGE = 2  # linux/fs.h: atomically exchange two existing paths


def fsync_dir(path: str | Path) -> None:
    """Make the entries of folder ``path`` (creations, renames, deletions) durable."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def temp_sibling(path: str | Path, *, tag: str = "tmp") -> Path:
    """A fresh name next to ``path`` (hidden, with the writer's pid so stale ones can be told apart)."""
    path = Path(path)
    return path.with_name(f".{path.name}.{tag}-{os.getpid()}-{secrets.token_hex(4)}")


@contextlib.contextmanager
def atomic_file(path: str | Path, mode: str = "w", *, encoding: str | None = "utf-8") -> Iterator[IO[Any]]:
    """Open a temporary file that replaces ``path`` when the block ends without an exception.

    ``mode`` is "w" (text) or "wb" (bytes). On an exception the temporary file is removed and ``path`` is left
    as it was.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_file mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    tmp = temp_sibling(path)
    f = open(tmp, mode, encoding=None if mode == "wb" else encoding)  # noqa: SIM115 (closed below)
    try:
        yield f
        f.flush()
        os.fsync(f.fileno())
        f.close()
        os.replace(tmp, path)
    except BaseException:
        f.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)


def write_bytes(path: str | Path, data: bytes) -> None:
    """Replace the content of ``path`` with ``data`` atomically."""
    with atomic_file(path, "wb") as f:
        f.write(data)


def write_text(path: str | Path, text: str) -> None:
    """Replace the content of ``path`` with ``text`` (UTF-8) atomically."""
    with atomic_file(path, "w") as f:
        f.write(text)


def fsync_tree(path: str | Path) -> None:
    """fsync every file and folder under ``path`` (and ``path`` itself), so a later rename publishes data
    that is already on disk."""
    path = Path(path)
    for root, _dirs, files in os.walk(path):
        for name in files:
            fd = os.open(os.path.join(root, name), os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        fsync_dir(root)


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two existing paths (Linux renameat2 RENAME_EXCHANGE); False where not supported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    renameat2.restype = ctypes.c_int
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.EPERM):
        return False
    raise OSError(err, os.strerror(err), str(b))


def previous_name(path: str | Path) -> Path:
    """Where ``replace_dir`` parks the old folder for a moment on filesystems that cannot swap atomically."""
    path = Path(path)
    return path.with_name(f".{path.name}.previous")


def replace_dir(src: str | Path, dst: str | Path) -> None:
    """Move the finished folder ``src`` to ``dst``, replacing whatever folder ``dst`` was, atomically.

    ``src`` must be a sibling of ``dst`` (same filesystem) and already fsync'd (``fsync_tree``). Where the
    filesystem cannot exchange two paths, the old folder is first renamed to ``previous_name(dst)``; a crash
    between the two renames leaves it there, and readers look for it when ``dst`` is missing.
    """
    src, dst = Path(src), Path(dst)
    parked = previous_name(dst)
    if not dst.exists():
        os.rename(src, dst)
    elif _exchange(src, dst):
        fsync_dir(dst.parent)
        shutil.rmtree(src, ignore_errors=True)  # src now holds the old folder
    else:
        if parked.exists():
            shutil.rmtree(parked)
        os.rename(dst, parked)
        os.rename(src, dst)
    fsync_dir(dst.parent)
    if parked.exists():  # from the rename pair above, or from a writer that died between the two
        shutil.rmtree(parked, ignore_errors=True)


def remove_stale_siblings(path: str | Path, *, tag: str = "tmp") -> list[Path]:
    """Remove temporary siblings of ``path`` left by writers that died (their pid no longer runs)."""
    path = Path(path)
    removed: list[Path] = []
    parent = path.parent if path.parent.exists() else None
    if parent is None:
        return removed
    prefix = f".{path.name}.{tag}-"
    for entry in parent.iterdir():
        if not entry.name.startswith(prefix):
            continue
        pid_text = entry.name[len(prefix) :].split("-", 1)[0]
        if not pid_text.isdigit() or _pid_alive(int(pid_text)):
            continue
        if entry.is_dir():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                entry.unlink()
        removed.append(entry)
    return removed


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
