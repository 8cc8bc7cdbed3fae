"""Result folders and files that are written whole or not at all.

A ``ResultFolder`` is filled in a staging folder beside its final place
(``NAME.partial-PID``) and renamed into place by ``commit()``: a reader never sees a
folder that mixes two runs, and a failure before the commit (``discard()``) leaves the
destination untouched. An existing folder is replaced only if it holds an earlier result
(its marker file) and ``overwrite`` is given; a non-empty folder of anything else is
never touched. A process killed with SIGKILL leaves its staging folder, with everything
flushed so far, beside the destination.

``check_output_file`` and ``write_atomic`` do the same for single files (``fmu build
--output``, a report's files): every unwritable path is an ``InputError`` in one line.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
from pathlib import Path

from twin.outcome import InputError


def _name_max(folder: Path) -> int:
    try:
        return os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError):
        return 255


def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _check_place(path: Path, what: str) -> None:
    """The parent chain of ``path`` can hold it: names short enough, no file where a
    folder is needed, the nearest existing folder writable."""
    for part in path.parts:
        if len(part.encode()) > 255:
            raise InputError(f"{what} {str(path)!r}: a name is longer than 255 bytes; shorten it")
    anchor = _nearest_existing(path.parent)
    if not anchor.is_dir():
        raise InputError(f"{what} {str(path)!r}: {str(anchor)!r} is a file, not a folder")
    if not os.access(anchor, os.W_OK | os.X_OK):
        raise InputError(f"{what} {str(path)!r}: {str(anchor)!r} is not writable")
    if len(path.name.encode()) + 20 > _name_max(anchor):
        raise InputError(f"{what} {str(path)!r}: the name is too long for this file system")


def _oserror(e: OSError, path: Path, what: str) -> InputError:
    reason = e.strerror or str(e)
    if e.errno == errno.ENAMETOOLONG:
        reason = "a name is too long"
    return InputError(f"{what} {str(path)!r}: cannot be written ({reason})")


def check_output_file(path: str | Path, what: str = "output file") -> Path:
    """A file that can be (over)written: not a folder, in a writable place."""
    path = Path(path)
    _check_place(path, what)
    if path.is_dir():
        raise InputError(f"{what} {str(path)!r} is a folder; give a file name")
    if path.exists() and not os.access(path, os.W_OK):
        raise InputError(f"{what} {str(path)!r} is not writable")
    return path


def write_atomic(path: str | Path, data: bytes | str, what: str = "output file") -> Path:
    """Write through a temporary file in the same folder and rename it into place."""
    path = check_output_file(path, what)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        try:
            if isinstance(data, str):
                tmp.write_text(data)
            else:
                tmp.write_bytes(data)
            tmp.replace(path)
        finally:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
    except OSError as e:
        raise _oserror(e, path, what) from None
    return path


class ResultFolder:
    """A folder of results, staged and committed whole."""

    def __init__(
        self,
        path: str | Path,
        overwrite: bool = False,
        marker: str = "config.json",
        what: str = "output folder",
    ) -> None:
        """Checks the destination (nothing is created yet)."""
        self.final = Path(path)
        self.marker = marker
        self.what = what
        self.overwrite = overwrite
        self.staging: Path | None = None
        self._created: list[Path] = []
        f = self.final
        _check_place(f, what)
        if f.exists() and not f.is_dir():
            raise InputError(f"{what} {str(f)!r} is a file; give a folder")
        if f.is_dir() and any(f.iterdir()):
            if not (f / marker).exists():
                raise InputError(
                    f"{what} {str(f)!r} is not empty and holds no earlier result; "
                    "give a new or empty folder"
                )
            if not overwrite:
                raise InputError(
                    f"{what} {str(f)!r} holds an earlier result; pass --overwrite to replace "
                    "it, or give another folder"
                )

    def open(self) -> Path:
        """Create the staging folder (the first write); returns it."""
        missing = []
        p = self.final.parent
        while not p.exists():
            missing.append(p)
            p = p.parent
        try:
            for d in reversed(missing):
                d.mkdir()
                self._created.append(d)
            self.staging = self.final.with_name(f"{self.final.name}.partial-{os.getpid()}")
            if self.staging.exists():
                shutil.rmtree(self.staging)
            self.staging.mkdir()
        except OSError as e:
            self.discard()
            raise _oserror(e, self.final, self.what) from None
        return self.staging

    def commit(self) -> Path:
        """Move the staged folder into place, replacing an earlier result."""
        assert self.staging is not None, "open() first"
        old = None
        if self.final.exists():
            old = self.final.with_name(f"{self.final.name}.old-{os.getpid()}")
            self.final.replace(old)
        try:
            self.staging.replace(self.final)
        except OSError:
            if old is not None:
                old.replace(self.final)  # the earlier result stays where it was
            raise
        self.staging = None
        self._created = []
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return self.final

    def discard(self) -> None:
        """Remove the staging folder and the parents it created."""
        if self.staging is not None:
            shutil.rmtree(self.staging, ignore_errors=True)
            self.staging = None
        for d in reversed(self._created):
            with contextlib.suppress(OSError):
                d.rmdir()
        self._created = []
