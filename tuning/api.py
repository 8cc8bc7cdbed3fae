"""The study commands as Python functions: ``run_study`` and ``resume_study``.

Both check everything first (settings, problem, executor spec, the study folder) and
create the folder only then, so a call that fails its checks leaves nothing behind; a
Ray cluster that cannot be joined is found before the folder is created too.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

from twin_cosim.tuning.executors import make_executor
from twin_cosim.tuning.objective import problem_from_description
from twin_cosim.tuning.store import StudyError, StudyStore
from twin_cosim.tuning.study import (
    FIDELITY_POLICIES,
    Study,
    StudySettings,
    check_constrainable,
)
from twin_cosim.twin.outcome import InputError

# Settings added after studies were stored: the value a study without them ran with.
BEFORE_THE_SETTING = {"propose_ahead": False}
FIELDS = frozenset(f.name for f in fields(StudySettings))


def study_record(settings: StudySettings, problem) -> dict:
    """What study.json holds: the settings, the problem as really run, the versions."""
    from twin_cosim.twin.versions import versions

    return {**settings.to_dict(), "problem": problem.describe(), "versions": versions()}


def run_study(settings: StudySettings, problem, folder: str | Path, progress: bool = False) -> dict:
    """Run a new study in ``folder`` (which must not hold one); returns result.json's
    summary. ``problem``: a ``TwinProblem`` or a ``SyntheticProblem``."""
    problem.check(FIDELITY_POLICIES[settings.fidelity])
    check_constrainable(settings, problem)
    StudyStore.check_new(folder)
    with make_executor(settings.executor, settings.workers) as executor:
        store = StudyStore.create(folder, study_record(settings, problem)).lock()
        try:
            return Study(settings, problem, store, executor).run(progress=progress)
        finally:
            store.unlock()


def resume_study(
    folder: str | Path, problem=None, progress: bool = False, **overrides: object
) -> dict:
    """Continue the study in ``folder`` with its stored settings. ``overrides`` (any
    StudySettings field) and ``problem`` may repeat the stored values; ``workers`` and
    ``executor`` may change; anything else that differs is refused (StudyError naming
    each setting that differs, with both values)."""
    store = StudyStore.open(folder).lock()
    try:
        return _resume(store, problem, progress, overrides)
    finally:
        store.unlock()


def stored_settings(stored: dict, overrides: dict | None = None) -> StudySettings:
    """The settings a study.json holds (``overrides`` in their place), checked as given
    ones are: InputError naming the setting that is missing or wrong. A setting added
    after the study was made takes its value from before it existed."""
    overrides = overrides or {}
    return StudySettings(
        **{
            f.name: overrides.get(f.name, stored.get(f.name, BEFORE_THE_SETTING.get(f.name)))
            for f in fields(StudySettings)
        }
    )


def _resume(store: StudyStore, problem, progress: bool, overrides: dict) -> dict:
    stored = store.settings()
    try:
        settings = stored_settings(stored, {k: v for k, v in overrides.items() if k in FIELDS})
    except InputError as e:
        if getattr(e, "setting", None) in (None, *overrides):
            raise  # a value given now
        # the study's own, stored before its settings were checked as they are now
        raise StudyError(
            f"study {str(store.folder)!r} cannot be resumed: its study.json's "
            f"{str(e).split('; e.g.')[0]}; "
            "start a new --study"
        ) from None
    stored_problem = problem_from_description(stored["problem"])
    unknown = sorted(set(overrides) - {f.name for f in fields(StudySettings)})
    if unknown:
        raise TypeError(f"resume_study() got an unknown setting {unknown[0]!r}")
    wanted = {**stored, **settings.to_dict(), "problem": (problem or stored_problem).describe()}
    store.check_resume(wanted, stored={**stored, "problem": stored_problem.describe()})
    stored_problem.check(FIDELITY_POLICIES[settings.fidelity])
    with make_executor(settings.executor, settings.workers) as executor:
        return Study(settings, stored_problem, store, executor).run(progress=progress)
