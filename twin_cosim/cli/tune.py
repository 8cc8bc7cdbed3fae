"""``twin-cosim tune`` and ``twin-cosim report``: thin shells over ``tuning.study`` and
``tuning.report``."""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import fields
from pathlib import Path

from tuning.study import FIDELITY_POLICIES, StudySettings
from tuning.surrogates import METHODS

# tune flag -> StudySettings field
SETTING_FLAGS = {
    "method": "method",
    "init": "n_init",
    "iterations": "iterations",
    "patience": "patience",
    "alpha": "alpha",
    "seed": "seed",
    "fidelity": "fidelity",
    "promote_after": "promote_after",
    "promote_top": "promote_top",
    "high_share": "high_share",
    "nuts_warmup": "nuts_warmup",
    "nuts_samples": "nuts_samples",
    "nuts_thinning": "nuts_thinning",
    "refit_every": "refit_every",
    "workers": "workers",
    "executor": "executor",
}


def add_tune_commands(sub: argparse._SubParsersAction) -> None:
    from twin.cli import add_task_arguments

    d = StudySettings()
    p = sub.add_parser(
        "tune",
        help="tune the MPC weights and feedback gains on the twin (SAASBO / vanilla BO)",
        description=(
            "Bayesian optimisation of the 12 controller parameters on the twin: n0 Latin-"
            "hypercube trials, then BO trials with log expected improvement, in parallel "
            "workers. Every trial is stored as it finishes in STUDY/trials.jsonl; "
            "--resume STUDY continues a study that was stopped or killed. Writes "
            "STUDY/best_params.toml, the file `run --params` and deploy read."
        ),
    )
    p.add_argument(
        "--study",
        type=Path,
        default=None,
        help="new study folder (default: studies/<method>-seed<seed>)",
    )
    p.add_argument(
        "--resume",
        type=Path,
        default=None,
        metavar="STUDY",
        help="continue this study with its stored settings",
    )
    p.add_argument(
        "--method",
        choices=METHODS,
        default=None,
        help=f"surrogate: SAAS GP by NUTS, MAP-SAAS ensemble, or a standard GP "
        f"(default {d.method})",
    )
    p.add_argument(
        "--init", type=int, default=None, help=f"Latin-hypercube trials (default {d.n_init})"
    )
    p.add_argument(
        "--iterations",
        type=int,
        default=None,
        help=f"BO trials after the design (default {d.iterations})",
    )
    p.add_argument(
        "--patience",
        type=int,
        default=None,
        help=f"stop after this many BO trials without improvement (default {d.patience})",
    )
    p.add_argument(
        "--alpha",
        type=float,
        default=None,
        help=f"weight of the cost term in J, in [0, 1] (default {d.alpha})",
    )
    p.add_argument(
        "--bounds",
        type=Path,
        default=None,
        metavar="FILE",
        help="search bounds, TOML: name = [low, high] (defaults: tuning/space.py)",
    )
    p.add_argument(
        "--cost",
        choices=("tracking", "mpc"),
        default=None,
        help="L: integral of the squared tracking error (default) or the paper's sum of MPC costs",
    )
    p.add_argument(
        "--fidelity",
        choices=sorted(FIDELITY_POLICIES),
        default=None,
        help="low: ideal Pinocchio twin; high: FMU with friction and delay; "
        "low-high: low until it stalls, then high, reporting a high-fidelity best "
        f"(default {d.fidelity})",
    )
    p.add_argument(
        "--promote-after",
        type=int,
        default=None,
        help=f"low-high: BO trials without improvement before moving up "
        f"(default {d.promote_after})",
    )
    p.add_argument(
        "--promote-top",
        type=int,
        default=None,
        help=f"low-high: best low-fidelity points re-run at high (default {d.promote_top})",
    )
    p.add_argument(
        "--high-share",
        type=float,
        default=None,
        help="low-high: share of the BO iterations kept for the high fidelity "
        f"(default {d.high_share})",
    )
    p.add_argument(
        "--nuts-warmup",
        type=int,
        default=None,
        help=f"saasbo: NUTS warm-up steps (default {d.nuts_warmup}; paper 1024)",
    )
    p.add_argument(
        "--nuts-samples",
        type=int,
        default=None,
        help=f"saasbo: NUTS samples (default {d.nuts_samples}; paper 1024)",
    )
    p.add_argument(
        "--nuts-thinning",
        type=int,
        default=None,
        help=f"saasbo: keep every n-th sample (default {d.nuts_thinning}; paper 16)",
    )
    p.add_argument(
        "--refit-every",
        type=int,
        default=None,
        help="infer the GP hyperparameters on every k-th fit only (NUTS samples or MAP "
        "values), holding them in between while the GP takes the new data "
        f"(default {d.refit_every}: every fit, as the paper)",
    )
    p.add_argument(
        "--workers", type=int, default=None, help="parallel evaluations (default: all cores)"
    )
    p.add_argument(
        "--executor",
        default=None,
        help="local (default), ray (a local Ray instance) or ray://HOST:PORT",
    )
    p.add_argument(
        "--problem",
        choices=("twin", "synthetic"),
        default=None,
        help="what a trial evaluates: the twin (default), or a cheap synthetic "
        "function with 2 active dimensions to try the tuner",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help="seed of the design, the fits and the acquisition (default 0)",
    )
    add_task_arguments(p, defaults=False)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_tune)

    r = sub.add_parser(
        "report",
        help="plots and the paper's table from one or more studies",
        description="Plots (best cost, methods compared, parameter importance, tracking "
        "error default against tuned) and a table of average / maximum tracking error.",
    )
    r.add_argument("studies", type=Path, nargs="+", help="study folders")
    r.add_argument(
        "--out", type=Path, default=None, help="output folder (default: the first study)"
    )
    r.add_argument(
        "--no-runs",
        action="store_true",
        help="do not re-simulate default and tuned for the tracking plot",
    )
    r.set_defaults(func=cmd_report)


def _given_settings(a: argparse.Namespace) -> dict:
    return {
        field: getattr(a, flag)
        for flag, field in SETTING_FLAGS.items()
        if getattr(a, flag) is not None
    }


def problem_from_description(desc: dict):
    """The problem a study.json describes (what ``describe()`` wrote)."""
    from controller.closed_loop import RunConfig, validate
    from tuning.objective import Fidelity, SyntheticProblem, TwinProblem
    from tuning.space import ParameterSpace

    if desc["kind"] == "synthetic":
        return SyntheticProblem(
            active=tuple(desc["active"]),
            high_shift=desc["high_shift"],
            delay=desc["delay"],
            fail_above=desc["fail_above"],
        )
    task = RunConfig.from_dict(desc["task"])
    validate(task)
    return TwinProblem(
        task=task,
        space=ParameterSpace.from_dict(desc["space"]),
        fidelities=tuple(Fidelity.from_dict(f) for f in desc["fidelities"]),
        cost=desc["cost"],
    )


def cmd_tune(a: argparse.Namespace) -> int:
    from controller.closed_loop import versions
    from tuning.executors import make_executor
    from tuning.store import StudyStore
    from tuning.study import Study
    from twin.cli import task_fields

    given = _given_settings(a)
    task_given = task_fields(a)
    if a.resume is not None:
        if a.study is not None and a.study != a.resume:
            raise ValueError("give either --study (new) or --resume (existing), not both")
        store = StudyStore.open(a.resume)
        stored = store.settings()
        wanted = {**stored, **given}
        if a.cost is not None:
            wanted["problem"] = {**stored["problem"], "cost": a.cost}
        if a.problem is not None and a.problem != stored["problem"]["kind"]:
            wanted["problem"] = {**stored["problem"], "kind": a.problem}
        if task_given:
            task = {**stored["problem"].get("task", {}), **_jsonable(task_given)}
            wanted["problem"] = {**wanted.get("problem", stored["problem"]), "task": task}
        store.check_resume(wanted)
        settings = StudySettings(**{f.name: wanted[f.name] for f in fields(StudySettings)})
        problem = problem_from_description(stored["problem"])
    else:
        given.setdefault("workers", os.cpu_count() or 1)
        settings = StudySettings(**given)
        problem = new_problem(a, task_given)
        if settings.fidelity != "low" and a.problem != "synthetic":
            _check_high_fidelity(problem)
        folder = a.study or Path("studies") / f"{settings.method}-seed{settings.seed}"
        store = StudyStore.create(
            folder, {**settings.to_dict(), "problem": problem.describe(), "versions": versions()}
        )
    executor = make_executor(settings.executor, settings.workers)
    try:
        result = Study(settings, problem, store, executor).run(progress=not a.quiet)
    finally:
        executor.shutdown()
    _print_result(result, store.folder)
    return 0


def new_problem(a: argparse.Namespace, task_given: dict):
    from controller.closed_loop import RunConfig, validate
    from tuning.objective import SyntheticProblem, TwinProblem
    from tuning.space import ParameterSpace, load_space

    if a.problem == "synthetic":
        return SyntheticProblem(delay=0.05)
    space = load_space(a.bounds) if a.bounds is not None else ParameterSpace()
    task = RunConfig(**task_given)
    validate(task)
    if not space.contains(task.params.theta()):
        raise ValueError("the default parameters lie outside the bounds; widen them")
    return TwinProblem(task=task, space=space, cost=a.cost or "tracking")


def _jsonable(task_given: dict) -> dict:
    """The given task fields as study.json stores them."""
    from controller.closed_loop import RunConfig

    full = RunConfig(**task_given).to_dict()
    return {k: full[k] for k in task_given}


def _check_high_fidelity(problem) -> None:
    plant = problem.fidelity("high").plant
    if plant.endswith(".fmu") and not Path(plant).is_file():
        raise ValueError(
            f"high fidelity needs the FMU {plant!r}; build it with `twin-cosim fmu build` "
            "or `make fmu`, or tune with --fidelity low"
        )


def _print_result(result: dict, folder: Path) -> None:
    best = result.get("best")
    print(
        f"study: {folder} ({result['trials']} trials, {result['failed']} failed"
        f"{', stopped early' if result['stopped_early'] else ''})"
    )
    if best:
        m = best["metrics"]
        line = f"best J = {best['J']:.4f} at {best['fidelity']} fidelity (default = 1)"
        if m.get("error_mean_mm") is not None:
            ref = result["reference"]["metrics"]
            line += (
                f"; tracking {m['error_mean_mm']:.2f} mm avg / {m['error_max_mm']:.2f} mm max"
                f" (default {ref['error_mean_mm']:.2f} / {ref['error_max_mm']:.2f})"
            )
        print(line)
        if (folder / "best_params.toml").exists():
            print(f"parameters: {folder / 'best_params.toml'}")


def cmd_report(a: argparse.Namespace) -> int:
    from tuning.report import make_report

    out = a.out or a.studies[0]
    make_report(a.studies, out, runs=not a.no_runs)
    print(f"report: {Path(out) / 'report.md'}", file=sys.stderr)
    return 0
