"""Study storage: a folder with ``study.json`` (settings, seed, versions) and
``trials.jsonl``, one JSON line per finished trial, each written whole and fsync'd
before the next trial is recorded. A crash loses at most the trials that were running;
a torn last line (the crash hit mid-write) is dropped on resume, anything else that does
not parse is reported as corruption."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path

from twin.outcome import InputError
from twin.outputs import ResultFolder, write_atomic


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
        self._lock_file = None

    def lock(self) -> StudyStore:
        """Hold the study for this process (until it exits): a second ``tune --resume``
        of the same study would append the same trials twice. Raises StudyError."""
        import fcntl

        f = open(self.folder / ".lock", "a+")  # noqa: SIM115 - held for the process
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            f.close()
            raise StudyError(
                f"study {str(self.folder)!r} is being run by {holder}; wait for it to end "
                "or stop it, then --resume"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(f"process {os.getpid()}\n")
        f.flush()
        self._lock_file = f
        return self

    def unlock(self) -> None:
        """Release the study (also when a run ends on an exception, whose traceback may
        keep this object alive: a retry in the same process must not be refused)."""
        f, self._lock_file = self._lock_file, None
        if f is not None:
            f.close()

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
        if not self.trials_path.exists():
            return []
        try:
            raw = self.trials_path.read_text()
        except UnicodeDecodeError:
            raise StudyError(
                f"study {str(self.folder)!r} is corrupt: trials.jsonl is not UTF-8 text"
            ) from None
        out = []
        for number, line, torn in jsonl_lines(raw):
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                if torn:  # the trial was in flight
                    if self._lock_file is not None:  # only the study's runner repairs it;
                        self._truncate_to(raw.rfind("\n") + 1)  # a reader may see a
                    break  # line being written
                raise StudyError(
                    f"study {str(self.folder)!r} is corrupt: trials.jsonl line {number} is not JSON"
                ) from None
        return out

    def _truncate_to(self, size: int) -> None:
        with open(self.trials_path, "r+b") as f:
            f.truncate(size)

    def append(self, trial: dict) -> None:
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
