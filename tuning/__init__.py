"""Automatic tuning of the MPC parameters on the twin.

Every ``twin-cosim tune`` run is one call of ``run_study`` (a new study) or
``resume_study`` (continue one); the CLI only parses. A study in ten lines::

    from twin_cosim.controller.closed_loop import RunConfig
    from twin_cosim.tuning import StudySettings, TwinProblem, resume_study, run_study

    settings = StudySettings(method="vanilla", n_init=20, iterations=30, workers=2, seed=1)
    problem = TwinProblem(task=RunConfig(stop_time=5.0))  # the default fidelities
    result = run_study(settings, problem, "studies/mine", progress=True)
    print(result["best"]["J"], result["best"]["theta"])
    # after Ctrl-C or a crash, or with more workers:
    result = resume_study("studies/mine", workers=4)

``SyntheticProblem()`` instead of ``TwinProblem`` tries the tuner in seconds. The twin
of every fidelity: ``TwinProblem(task, fidelities=twin_fidelities(plant, TwinConfig(...)))``.
Errors: ``InputError`` (bad input, nothing written), ``StudyError`` (a folder that holds
a study already, or settings a resume refuses), ``ReferenceFailed`` (the default
parameters fail: the folder keeps the trials that ran).
"""

from twin_cosim.tuning.api import resume_study, run_study, study_record
from twin_cosim.tuning.objective import (
    Fidelity,
    SyntheticProblem,
    TwinProblem,
    problem_from_description,
    twin_fidelities,
)
from twin_cosim.tuning.store import StudyError, StudyStore
from twin_cosim.tuning.study import ReferenceFailed, StudySettings

__all__ = [
    "Fidelity",
    "ReferenceFailed",
    "StudyError",
    "StudySettings",
    "StudyStore",
    "SyntheticProblem",
    "TwinProblem",
    "problem_from_description",
    "resume_study",
    "run_study",
    "study_record",
    "twin_fidelities",
]
