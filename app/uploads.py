"""Unpacking uploaded sessions safely: archives and multipart file sets, checked before anything lands.

Every upload is unpacked into a fresh folder under ``SESSIONS/.incoming/``, checked member by member (no
absolute paths, no ``..``, no links or devices, sizes counted as they are written so a zip bomb stops at the
limit), and only then handed on; the caller validates the session and renames the folder into place.
Nothing is written outside the sessions folder at any point.
"""

from __future__ import annotations

import re
import shutil
import stat
import tarfile
import zipfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import IO

from .errors import AppError

SESSION_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")  # whole name: fullmatch (``$`` allows "\n")
# What the app writes into a session folder itself (workspace.py): an upload that brings its own would be
# trusted as if the app had written it (a job "running" for ever, results, a journal or review states nobody
# checked).
APP_FILES = (".job.json", ".job.log", "results", "edits.jsonl", "edits-archive", "review.json")
# Archive litter that is not part of a session.
_IGNORED_PARTS = {"__MACOSX", ".DS_Store", "Thumbs.db"}
_CHUNK = 1 << 20


class UploadError(AppError):
    """An upload the app refuses: 400 unsafe content, 413 too big, 415 not an archive, 422 not a session."""


@dataclass(frozen=True)
class Limits:
    """What one upload may hold once unpacked."""

    max_unpacked_bytes: int
    max_files: int
    # What is left of the sessions folder's quota (Settings.max_sessions_bytes); None: no quota.
    quota_left_bytes: int | None = None


@dataclass(frozen=True)
class SessionLimits:
    """What an uploaded session may ask of a run, checked once it loads: frames, and the capture space (mm,
    per axis) and its voxels at the session's voxel size. A detection saying ``"frame": 10**12`` would
    otherwise make a session of 10^12 frames, and an absurd space a volume no tensor can hold."""

    max_frames: int
    max_space_mm: float
    max_voxels: int = 64_000_000

    def check(self, session, name: str) -> None:
        if session.num_frames > self.max_frames:
            raise UploadError(
                f"{name}: the session has {session.num_frames} frames (its videos, images or the highest "
                f"'frame' of its detections), more than the limit of {self.max_frames}",
                status=422,
            )
        size = [float(v) for v in session.space.size]
        if not all(0 < v <= self.max_space_mm for v in size):
            shown = " x ".join(f"{v:g}" for v in size)
            raise UploadError(
                f"{name}: the capture space is {shown} mm; each side must be more than 0 and at most "
                f"{self.max_space_mm:g} mm (session.json 'space')",
                status=422,
            )
        voxels = 1
        for n in session.space.shape:
            voxels *= int(n)
        if voxels > self.max_voxels:
            raise UploadError(
                f"{name}: the capture space has {voxels} voxels at its voxel size, more than {self.max_voxels}",
                status=422,
            )


def check_session_name(name: str) -> str:
    """``name``, if it is a safe folder name (letters, digits, '.', '_', '-'; not starting with '.')."""
    if not SESSION_NAME.fullmatch(name) or ".." in name:
        raise UploadError(
            f"session name {name!r} is not allowed: use 1-64 letters, digits, '.', '_' or '-', "
            "starting with a letter or digit"
        )
    return name


def member_path(name: str) -> PurePosixPath | None:
    """The relative path an archive member or uploaded file may be written to; None for archive litter.

    Raises UploadError for absolute paths, drive letters, backslashes and ``..`` components.
    """
    if "\\" in name or "\x00" in name:
        raise UploadError(f"archive member {name!r} has a backslash or NUL in its path")
    path = PurePosixPath(name)
    if path.is_absolute() or re.match(r"^[A-Za-z]:", name):
        raise UploadError(f"archive member {name!r} has an absolute path")
    parts = [p for p in path.parts if p not in ("", ".")]
    if ".." in parts:
        raise UploadError(f"archive member {name!r} points outside the session ('..')")
    if not parts or any(p in _IGNORED_PARTS or p.startswith("._") for p in parts):
        return None
    return PurePosixPath(*parts)


def archive_kind(path: Path) -> str:
    """'zip' or 'tar' (tar, tar.gz, tar.bz2, tar.xz), from the file's content, not its name."""
    with open(path, "rb") as f:
        head = f.read(4)
    if head[:2] == b"PK" and zipfile.is_zipfile(path):
        return "zip"
    try:
        if tarfile.is_tarfile(path):
            return "tar"
    except (OSError, EOFError, tarfile.TarError):
        pass
    raise UploadError("the upload is not a zip or tar archive (.zip, .tar, .tar.gz, .tgz)", status=415)


class _Budget:
    """Counts what an upload writes and stops it at the limits."""

    def __init__(self, limits: Limits) -> None:
        self.limits = limits
        self.bytes = 0
        self.files = 0

    def add_file(self) -> None:
        self.files += 1
        if self.files > self.limits.max_files:
            raise UploadError(f"the upload holds more than {self.limits.max_files} files", status=413)

    def add_bytes(self, n: int) -> None:
        self.bytes += n
        if self.bytes > self.limits.max_unpacked_bytes:
            raise UploadError(f"the upload unpacks to more than {self.limits.max_unpacked_bytes} bytes", status=413)
        self.check_quota(self.bytes)

    def check_quota(self, total: int) -> None:
        left = self.limits.quota_left_bytes
        if left is not None and total > left:
            raise UploadError(
                f"the sessions folder is full: {max(left, 0)} bytes of its quota are left and the upload needs "
                "more; delete sessions first",
                status=413,
            )


def _copy_limited(src: IO[bytes], dest: Path, budget: _Budget) -> None:
    dest.parent.mkdir(parents=True, exist_ok=True)
    if dest.exists():
        raise UploadError(f"archive member {dest.name!r} appears twice")
    with open(dest, "xb") as out:
        while chunk := src.read(_CHUNK):
            budget.add_bytes(len(chunk))
            out.write(chunk)


def unpack_archive(archive: Path, dest: Path, *, limits: Limits) -> None:
    """Unpack a zip or tar archive into the empty folder ``dest``, refusing anything unsafe."""
    budget = _Budget(limits)
    if archive_kind(archive) == "zip":
        _unpack_zip(archive, dest, budget)
    else:
        _unpack_tar(archive, dest, budget)


def _unpack_zip(archive: Path, dest: Path, budget: _Budget) -> None:
    try:
        with zipfile.ZipFile(archive) as zf:
            infos = zf.infolist()
            # Declared sizes first: refuses an obvious bomb before writing anything. The counted copy below
            # catches one whose headers lie.
            declared = sum(i.file_size for i in infos)
            if declared > budget.limits.max_unpacked_bytes:
                raise UploadError(
                    f"the archive unpacks to {declared} bytes, more than the limit of "
                    f"{budget.limits.max_unpacked_bytes}",
                    status=413,
                )
            budget.check_quota(declared)
            for info in infos:
                mode = info.external_attr >> 16
                if stat.S_ISLNK(mode):
                    raise UploadError(f"archive member {info.filename!r} is a symbolic link")
                rel = member_path(info.filename)
                if rel is None or info.is_dir():
                    continue
                if stat.S_IFMT(mode) and not stat.S_ISREG(mode):  # no type bits: a plain file
                    raise UploadError(f"archive member {info.filename!r} is not a regular file")
                budget.add_file()
                with zf.open(info) as src:
                    _copy_limited(src, dest / rel, budget)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, NotImplementedError, OSError) as e:
        raise UploadError(f"the zip archive is damaged or unsupported: {_reason(e)}") from e


def _unpack_tar(archive: Path, dest: Path, budget: _Budget) -> None:
    try:
        with tarfile.open(archive, mode="r:*") as tf:
            for member in tf:
                if member.issym() or member.islnk():
                    raise UploadError(f"archive member {member.name!r} is a link")
                rel = member_path(member.name)
                if rel is None or member.isdir():
                    continue
                if not member.isfile():
                    raise UploadError(f"archive member {member.name!r} is not a regular file")
                budget.add_file()
                src = tf.extractfile(member)
                if src is None:
                    raise UploadError(f"archive member {member.name!r} cannot be read")
                with src:
                    _copy_limited(src, dest / rel, budget)
    except (tarfile.TarError, EOFError, OSError) as e:
        raise UploadError(f"the tar archive is damaged or unsupported: {_reason(e)}") from e


def _reason(e: BaseException) -> str:
    """Why unpacking failed, without the server's paths (an OSError names the file it was writing)."""
    if isinstance(e, OSError) and e.strerror:
        return e.strerror
    return str(e) or type(e).__name__


def place_files(files: Iterable[tuple[str, Path]], dest: Path, *, limits: Limits) -> None:
    """Move uploaded files (relative name as the client sent it, temporary file) into ``dest``."""
    budget = _Budget(limits)
    for name, tmp in files:
        rel = member_path(name)
        if rel is None:
            continue
        budget.add_file()
        budget.add_bytes(tmp.stat().st_size)
        target = dest / rel
        if target.exists():
            raise UploadError(f"file {name!r} was uploaded twice")
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(tmp, target)


def check_no_app_files(root: Path, name: str) -> None:
    """Refuse an upload that holds files the app writes itself (``APP_FILES``) at the session's top."""
    found = [f for f in APP_FILES if (root / f).exists() or (root / f).is_symlink()]
    if found:
        raise UploadError(
            f"{name}: the upload holds {', '.join(found)}, which the app writes itself; upload the session "
            "folder without them (a run makes results/ again)"
        )


def session_root(tree: Path) -> Path:
    """The folder inside an unpacked upload that is the session: the upload itself, or its only top folder
    (archives made with ``zip -r SESSION.zip SESSION/``)."""
    from voxeltrack.errors import VoxelTrackError
    from voxeltrack.io.session import find_calibration

    try:
        if find_calibration(tree) is not None:
            return tree
    except VoxelTrackError:  # several calibrations: this is the session, and loading it will say so
        return tree
    entries = [p for p in tree.iterdir()]
    if len(entries) == 1 and entries[0].is_dir() and not entries[0].is_symlink():
        return entries[0]
    return tree
