"""Study storage: a folder with ``study.json`` (settings, seed, versions) and
``trials.jsonl``, one JSON line per finished trial, each written whole and fsync'd
before the next trial is recorded. A crash loses at most the trials that were running;
a torn last line (the crash hit mid-write) is dropped on resume, anything else that does
not parse is reported as corruption."""

from __future__ import annotations

import json
import os
from pathlib import Path


class StudyError(ValueError):
    pass


# Settings that may change on resume: they do not change what is computed.
RESUMABLE_CHANGES = frozenset({"workers", "executor"})


class StudyStore:
    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.settings_path = self.folder / "study.json"
        self.trials_path = self.folder / "trials.jsonl"

    @classmethod
    def create(cls, folder: str | Path, settings: dict) -> StudyStore:
        store = cls(Path(folder))
        if store.settings_path.exists():
            raise StudyError(
                f"study {str(folder)!r} already exists; continue it with --resume {folder} "
                "or choose another --study folder"
            )
        store.folder.mkdir(parents=True, exist_ok=True)
        tmp = store.settings_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(settings, indent=2) + "\n")
        tmp.replace(store.settings_path)
        store.trials_path.touch()
        return store

    @classmethod
    def open(cls, folder: str | Path) -> StudyStore:
        store = cls(Path(folder))
        if not store.folder.is_dir():
            raise StudyError(f"study {str(folder)!r} not found")
        if not store.settings_path.is_file():
            raise StudyError(f"study {str(folder)!r} has no study.json: not a study folder")
        try:
            json.loads(store.settings_path.read_text())
        except json.JSONDecodeError as e:
            raise StudyError(f"study {str(folder)!r} is corrupt: study.json: {e}") from None
        store.trials()  # raises on corruption
        return store

    def settings(self) -> dict:
        return json.loads(self.settings_path.read_text())

    def check_resume(self, settings: dict) -> None:
        """Refuse to continue with settings other than the stored ones."""
        stored = self.settings()
        for key in sorted(set(stored) | set(settings)):
            if key in RESUMABLE_CHANGES or key == "versions":
                continue
            if stored.get(key) != settings.get(key):
                raise StudyError(
                    f"study {str(self.folder)!r} was started with {key} = "
                    f"{json.dumps(stored.get(key))}, not {json.dumps(settings.get(key))}; "
                    "resume it with its own settings or start a new --study"
                )

    def trials(self) -> list[dict]:
        if not self.trials_path.exists():
            return []
        raw = self.trials_path.read_text()
        lines = raw.split("\n")
        out = []
        for i, line in enumerate(lines):
            if not line.strip():
                continue
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                if i == len(lines) - 1:  # torn last write: the trial was in flight
                    self._truncate_to(raw.rfind("\n") + 1)
                    break
                raise StudyError(
                    f"study {str(self.folder)!r} is corrupt: trials.jsonl line {i + 1} is not JSON"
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
        path = self.folder / name
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(obj, indent=2) + "\n")
        tmp.replace(path)
        return path
