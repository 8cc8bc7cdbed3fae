"""Result folders and files that are written whole or not at all.

A ``ResultFolder`` is filled in a staging folder beside its final place
(``NAME.partial-PID``) and renamed into place by ``commit()``: a reader never sees a
folder that mixes two runs, and a failure before the commit (``discard()``) leaves the
destination untouched. An existing folder is replaced only if it holds an earlier result
of the same command (its marker file, and the command named in its ``.twin-cosim``
stamp) and ``overwrite`` is given; a non-empty folder of anything else is never touched.
One writer at a time: ``open()`` locks the destination until the commit, and the commit
judges the destination again, so a folder that appeared there meanwhile is kept. A
process killed with SIGKILL leaves its staging folder, with everything flushed so far,
beside the destination.

``check_output_file`` and ``write_atomic`` do the same for single files (``fmu build
--output``, a report's files): every unwritable path is an ``InputError`` in one line.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
from collections.abc import Callable
from pathlib import Path

from twin_cosim.twin.outcome import InputError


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
                tmp.write_text(data, encoding="utf-8")  # what every reader expects
            else:
                tmp.write_bytes(data)
            tmp.replace(path)
        finally:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
    except OSError as e:
        raise _oserror(e, path, what) from None
    return path


# The command that writes a result folder, by the marker its caller names:
# ``--overwrite`` replaces only a result of the same command.
KIND_BY_MARKER = {
    "config.json": "run",
    "summary.json": "deploy",
    "validation.json": "validate",
    "robustness.json": "robustness",
    "study.json": "tune",
}
STAMP = ".twin-cosim"  # in every committed result folder: the command that wrote it


def _stamped_kind(stamp: Path, default: str) -> str | None:
    """The command a result folder's stamp names (``default`` where there is none: a
    result older than stamps), or None when the stamp does not read as one."""
    if not stamp.exists():
        return default
    try:
        kind = stamp.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError):
        return None
    return kind if kind.isidentifier() else None


class DestinationTakenError(InputError):
    """The destination changed while the result was staged; the result stays staged."""


class ResultFolder:
    """A folder of results, staged and committed whole, by one writer at a time."""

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
        self.kind = KIND_BY_MARKER.get(marker, marker)
        self.overwrite = overwrite
        self.staging: Path | None = None
        self._created: list[Path] = []
        self._lock: ProcessLock | None = None
        _check_place(self.final, what)
        self._check_destination()

    def _check_destination(self) -> None:
        f, what = self.final, self.what
        if f.exists() and not f.is_dir():
            raise InputError(f"{what} {str(f)!r} is a file; give a folder")
        if not (f.is_dir() and any(f.iterdir())):
            return
        if not (f / self.marker).exists():
            raise InputError(
                f"{what} {str(f)!r} is not empty and holds no earlier result; "
                "give a new or empty folder"
            )
        other = _stamped_kind(f / STAMP, self.kind)
        if other is None:
            raise InputError(
                f"{what} {str(f)!r} holds a {STAMP} file that does not read as the name of "
                "a command; give another folder"
            )
        if other != self.kind:
            raise InputError(
                f"{what} {str(f)!r} holds a result of {other!r}, not of {self.kind!r}; "
                "give another folder (--overwrite replaces only a result of the same command)"
            )
        if not self.overwrite:
            raise InputError(
                f"{what} {str(f)!r} holds an earlier result; pass --overwrite to replace "
                "it, or give another folder"
            )

    def open(self) -> Path:
        """Take the destination for this process and create the staging folder (the
        first write); returns it. Another writer of the same destination is refused."""
        missing = []
        p = self.final.parent
        while not p.exists():
            missing.append(p)
            p = p.parent
        try:
            for d in reversed(missing):
                d.mkdir()
                self._created.append(d)
            self._lock = lock_destination(self.final, self.what)
            # Another writer may have committed here since the checks: judge it again.
            self._check_destination()
            self.staging = self.final.with_name(f"{self.final.name}.partial-{os.getpid()}")
            if self.staging.exists():
                shutil.rmtree(self.staging)
            self.staging.mkdir()
        except InputError:
            self.discard()
            raise
        except OSError as e:
            self.discard()
            raise _oserror(e, self.final, self.what) from None
        return self.staging

    def commit(self) -> Path:
        """Move the staged folder into place, replacing an earlier result. Raises
        ``DestinationTakenError`` (the result left staged, named) when something that is not
        a result to replace appeared at the destination meanwhile."""
        assert self.staging is not None, "open() first"
        try:
            self._check_destination()
        except InputError as e:
            kept = self.staging
            self.staging = None
            self._release()
            raise DestinationTakenError(f"{e}; this result is kept in {str(kept)!r}") from None
        (self.staging / STAMP).write_text(self.kind + "\n")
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
        self._release()
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return self.final

    def discard(self) -> None:
        """Remove the staging folder and the parents it created."""
        if self.staging is not None:
            shutil.rmtree(self.staging, ignore_errors=True)
            self.staging = None
        self._release()
        for d in reversed(self._created):
            with contextlib.suppress(OSError):
                d.rmdir()
        self._created = []

    def _release(self) -> None:
        lock, self._lock = self._lock, None
        if lock is not None:
            lock.release()


class ProcessLock:
    """An exclusive lock of this process on a lock file (``flock``), which names its
    holder. ``take`` raises ``busy(holder)`` while another process holds it; with
    ``remove`` the file goes on release (a destination's, beside it), else it stays (a
    study's, inside its folder)."""

    def __init__(self, path: Path, file, remove: bool) -> None:
        self.path, self._file, self._remove = path, file, remove

    @classmethod
    def take(cls, path: Path, busy: Callable[[str], Exception], remove: bool) -> ProcessLock:
        import fcntl

        while True:
            f = open(path, "a+")  # noqa: SIM115 - held until release
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                f.seek(0)
                holder = f.read().strip() or "another process"
                f.close()
                raise busy(holder) from None
            # The holder before us may have removed the file after we opened it: then
            # our lock is on a file nobody else sees; take the one at the path again.
            try:
                same = os.fstat(f.fileno()).st_ino == os.stat(path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            f.close()
        f.seek(0)
        f.truncate()
        f.write(f"process {os.getpid()}\n")
        f.flush()
        return cls(path, f, remove)

    def release(self) -> None:
        if self._remove:
            with contextlib.suppress(OSError):
                self.path.unlink()
        self._file.close()


def lock_destination(destination: Path, what: str) -> ProcessLock:
    """The lock of a result's destination (``.NAME.lock`` beside it): two commands writing
    one folder would replace each other's result."""
    return ProcessLock.take(
        destination.with_name(f".{destination.name}.lock"),
        lambda holder: InputError(
            f"{what} {str(destination)!r} is being written by {holder}; wait for it to "
            "end, or give another folder"
        ),
        remove=True,
    )
