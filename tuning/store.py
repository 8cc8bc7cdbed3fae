"""Study storage: a folder with ``study.json`` (settings, seed, versions) and
``trials.jsonl``, one JSON line per finished trial, each written whole and fsync'd
before the next trial is recorded. A crash loses at most the trials that were running;
a torn last line (the crash hit mid-write) is dropped on resume, anything else that does
not parse is reported as corruption.

An archived study keeps its log as ``trials.jsonl.gz`` instead (``gzip -9 -n``): read as
the plain one is, by the same torn-line rule, but read-only (trials are appended to the
plain log only); a folder holding both logs is refused, as neither can be taken for the
study's."""

from __future__ import annotations

import gzip
import json
import os
import shlex
import zlib
from collections.abc import Iterator
from pathlib import Path

from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.outputs import ProcessLock, ResultFolder, write_atomic


class StudyError(InputError):
    """A study folder that cannot be created, opened or resumed as asked (exit 2)."""


# Settings that may change on resume: they do not change what is computed.
# Scheduling, not the study: a resumed study may change them.
RESUMABLE_CHANGES = frozenset({"workers", "executor", "propose_ahead"})


class StudyStore:
    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.settings_path = self.folder / "study.json"
        self.trials_path = self.folder / "trials.jsonl"
        self.archive_path = self.folder / "trials.jsonl.gz"
        self._lock: ProcessLock | None = None

    @property
    def archived(self) -> bool:
        """The trial log is stored compressed only: the study can be read, not resumed."""
        return self.archive_path.exists() and not self.trials_path.exists()

    def _check_one_log(self) -> None:
        if self.archive_path.exists() and self.trials_path.exists():
            raise StudyError(
                f"study {str(self.folder)!r} holds both trials.jsonl and trials.jsonl.gz: "
                "ambiguous; keep the one that is the study's log and delete the other"
            )

    def check_resumable(self) -> None:
        """StudyError in one line for a study whose log cannot be appended to: archived
        (``trials.jsonl.gz`` only) or holding both logs. Writes nothing."""
        self._check_one_log()
        if self.archived:
            raise StudyError(
                f"study {str(self.folder)!r} is archived (trials.jsonl.gz) and read-only; "
                f"gunzip {shlex.quote(str(self.archive_path))} to resume it"
            )

    def lock(self) -> StudyStore:
        """Hold the study for this process (until it exits): a second ``tune --resume``
        of the same study would append the same trials twice. Raises StudyError, also
        for an archived study (before the lock file is created)."""
        self.check_resumable()
        self._lock = ProcessLock.take(
            self.folder / ".lock",
            lambda holder: StudyError(
                f"study {str(self.folder)!r} is being run by {holder}; wait for it to end "
                "or stop it, then --resume"
            ),
            remove=False,
        )
        return self

    def unlock(self) -> None:
        """Release the study (also when a run ends on an exception, whose traceback may
        keep this object alive: a retry in the same process must not be refused)."""
        lock, self._lock = self._lock, None
        if lock is not None:
            lock.release()

    @classmethod
    def check_new(cls, folder: str | Path) -> Path:
        """A folder a new study can be created in; raises StudyError / InputError in
        one line (an existing study, a file, a non-empty folder, an unwritable place,
        a name too long). Creates nothing."""
        folder = Path(folder)
        if (folder / "study.json").exists():
            raise StudyError(
                f"study {str(folder)!r} already exists; continue it with --resume {folder} "
                "or choose another --study folder"
            )
        ResultFolder(folder, marker="study.json", what="study folder")  # checks only
        return folder

    @classmethod
    def create(cls, folder: str | Path, settings: dict) -> StudyStore:
        store = cls(cls.check_new(folder))
        try:
            store.folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise StudyError(
                f"study folder {str(folder)!r}: cannot be created ({e.strerror or e})"
            ) from None
        write_atomic(store.settings_path, json.dumps(settings, indent=2) + "\n", "study file")
        store.trials_path.touch()
        return store

    @classmethod
    def open(cls, folder: str | Path) -> StudyStore:
        store = cls(Path(folder))
        if store.folder.exists() and not store.folder.is_dir():
            raise StudyError(
                f"study {str(folder)!r} is a file; give a study folder (tune --study FOLDER)"
            )
        if not store.folder.is_dir():
            raise StudyError(f"study {str(folder)!r} not found")
        if not store.settings_path.is_file():
            raise StudyError(f"study {str(folder)!r} has no study.json: not a study folder")
        try:
            json.loads(store.settings_path.read_text())
        except ValueError as e:  # not JSON, or not UTF-8 text
            raise StudyError(f"study {str(folder)!r} is corrupt: study.json: {e}") from None
        store.trials()  # raises on corruption
        return store

    def settings(self) -> dict:
        return json.loads(self.settings_path.read_text())

    def check_resume(self, settings: dict, stored: dict | None = None) -> None:
        """Refuse to continue with settings other than the stored ones: one line naming
        each setting that differs and its two values."""
        stored = self.settings() if stored is None else stored
        diffs = [
            d
            for key in sorted(set(stored) | set(settings))
            if key not in RESUMABLE_CHANGES and key != "versions"
            for d in differences(stored.get(key), settings.get(key), key)
        ]
        if diffs:
            changes = "; ".join(f"{k} = {_short(a)}, not {_short(b)}" for k, a, b in diffs)
            raise StudyError(
                f"study {str(self.folder)!r} was started with {changes}; resume it with its "
                "own settings or start a new --study"
            )

    def trials(self) -> list[dict]:
        """The stored trials, from ``trials.jsonl`` or an archived study's
        ``trials.jsonl.gz``; StudyError naming the file and line that is corrupt."""
        self._check_one_log()
        path = self.archive_path if self.archived else self.trials_path
        if not path.exists():
            return []
        name = path.name
        try:
            raw = self._read_archive() if self.archived else path.read_text()
        except UnicodeDecodeError:
            raise StudyError(
                f"study {str(self.folder)!r} is corrupt: {name} is not UTF-8 text"
            ) from None
        out = []
        for number, line, torn in jsonl_lines(raw):
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                if torn:  # the trial was in flight
                    if self._lock is not None:  # only the study's runner repairs it;
                        self._truncate_to(raw.rfind("\n") + 1)  # a reader may see a
                    break  # line being written
                raise StudyError(
                    f"study {str(self.folder)!r} is corrupt: {name} line {number} is not JSON"
                ) from None
        return out

    def _read_archive(self) -> str:
        """The archive's text, decoded in text mode as ``read_text`` decodes the plain
        log (the same lines either way)."""
        try:
            with gzip.open(self.archive_path, "rt", encoding="utf-8") as f:
                return f.read()
        except (OSError, EOFError, zlib.error) as e:  # not gzip, cut short, bad checksum
            raise StudyError(
                f"study {str(self.folder)!r} is corrupt: {self.archive_path.name} is not a "
                f"whole gzip file ({e})"
            ) from None

    def _truncate_to(self, size: int) -> None:
        with open(self.trials_path, "r+b") as f:
            f.truncate(size)

    def append(self, trial: dict) -> None:
        self.check_resumable()  # a new trials.jsonl beside the archive: both, ambiguous
        line = json.dumps(trial, separators=(",", ":")) + "\n"
        with open(self.trials_path, "a") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())

    def write_json(self, name: str, obj: dict) -> Path:
        return write_atomic(self.folder / name, json.dumps(obj, indent=2) + "\n", "study file")


def jsonl_lines(raw: str) -> Iterator[tuple[int, str, bool]]:
    """(line number, text, torn) for each non-blank line of a JSON-lines file's text;
    torn: the text after its last newline, a write a kill cut short (each record is
    written whole with its newline, so only that one can be)."""
    lines = raw.split("\n")
    for i, line in enumerate(lines):
        if line.strip():
            yield i + 1, line, i == len(lines) - 1


def differences(a: object, b: object, key: str) -> list[tuple[str, object, object]]:
    """(dotted key, a's value, b's value) for every leaf where a and b differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [
            d
            for k in sorted(set(a) | set(b))
            for d in differences(a.get(k), b.get(k), f"{key}.{k}")
        ]
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{key}[{i}]")]
    return [] if a == b else [(key, a, b)]


def _short(value: object, limit: int = 60) -> str:
    text = json.dumps(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
