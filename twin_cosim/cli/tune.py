"""``twin-cosim tune``: parses, then calls ``tuning.run_study`` or ``tuning.resume_study``.

The task flags (``--trajectory``, ``--duration``, ...) describe the task every trial runs.
``--plant / --twin / --friction / --delay / --noise`` describe the twin the user means:
given any of them, ``low`` and ``high`` simulate the realistic twin they change (the
built FMU with friction and a 4 ms delay, as in ``deploy`` and ``robustness``: ``--delay
0.006`` keeps the friction and the FMU; ``--plant`` changes the plant, ``--twin FILE``
replaces the friction, delay and noise); given none, the default fidelities (``low`` and
``high`` that realistic twin, ``low`` over the first third of the task; ``ideal`` the
ideal Pinocchio twin). study.json records the
twin of every fidelity. A flag that would have no effect (``--bounds`` or task flags with
``--problem synthetic``, NUTS flags without ``--method saasbo`` or ``ax-saasbo``,
promotion flags without ``--fidelity low-high``, twin flags with ``--fidelity ideal``) is
refused.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import shlex
import sys
from contextlib import contextmanager
from pathlib import Path

from twin_cosim.cli import FLAG_OF
from twin_cosim.cli.task_args import add_task_arguments, flags_of, task_fields
from twin_cosim.controller.constraints import DEFAULT_MAX_TOOL_ROTATION_DEG
from twin_cosim.tuning.proposers import METHODS
from twin_cosim.tuning.study import (
    FIDELITY_POLICIES,
    PRESETS,
    StudySettings,
    check_applicable,
    preset_settings,
)
from twin_cosim.tuning.surrogates import AUTO_EVERY, AUTO_FROM, AUTO_REFIT
from twin_cosim.twin.outcome import InputError

# what a study keeps from its start: a resume refuses them
STUDY_FIXED = ("constraints", "max_tool_rotation", "watchdogs", "uncertainty", "risk_alpha")
# argparse dest -> StudySettings field
SETTING_FLAGS = {
    FLAG_OF[f.name][2:].replace("-", "_"): f.name for f in dataclasses.fields(StudySettings)
}


def add_tune_command(sub: argparse._SubParsersAction) -> None:
    d = StudySettings()
    p = sub.add_parser(
        "tune",
        help="tune the MPC weights and feedback gains on the twin (Bayesian optimisation)",
        description=(
            "Bayesian optimisation of the 12 controller parameters on the twin: n0 Latin-"
            "hypercube trials, then BO trials with log expected improvement, in parallel "
            "workers. Every trial is stored as it finishes in STUDY/trials.jsonl; "
            "--resume STUDY continues a study that was stopped or killed. Writes "
            "STUDY/best_params.toml, the file `run --params` and deploy read. "
            "--plant/--twin/--friction/--delay/--noise change the realistic twin (the "
            "built FMU with friction and a 4 ms delay; a --twin file replaces its "
            "friction, delay and noise): given any, the low and high fidelities simulate "
            "what they describe (not with --fidelity ideal). Exit codes: 0 "
            "done, 2 bad input (nothing written), 3 / 4 the reference trial (default "
            "parameters) diverged / failed (the study folder keeps the trials that ran), "
            "5 no trial held the constraints (no best_params.toml), 130 / 143 interrupted."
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
        "--preset",
        choices=sorted(PRESETS),
        default=None,
        help="paper: the paper's settings in one flag (saasbo, NUTS 1024 / 1024 / 16, the "
        "sum of MPC costs as L, the ideal twin, one worker, 100 + 200 trials; a flag that "
        "contradicts them, the budget included, is refused)",
    )
    p.add_argument(
        "--method",
        choices=METHODS,
        default=None,
        help="surrogate: SAAS GP by NUTS (saasbo), MAP-SAAS ensemble (saasbo-map), the "
        "paper's standard GP (vanilla), BoTorch's standard GP with dimension-scaled priors "
        "(gp), or Ax's own SAASBO generation strategy (ax-saasbo; one fidelity) "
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
        choices=("tracking", "mpc", "tracking-max"),
        default=None,
        help="L: integral of the squared tracking error (default), that and the maximum "
        "error half each (tracking-max), or the paper's sum of MPC costs (mpc)",
    )
    p.add_argument(
        "--robust",
        type=int,
        default=None,
        metavar="N",
        help="optimise for the robot you may have: every trial on N perturbed twins "
        "(payload 0-5 kg, friction and armature x0.5-x2, delay 2-8 ms; drawn once from "
        "--seed, as `robustness` draws them), J from their mean (--robust-stat); one "
        "divergence fails the trial; N times the cost; at most 100 (default 0: the nominal "
        "twin)",
    )
    p.add_argument(
        "--robust-stat",
        choices=("mean", "worst"),
        default=None,
        help="--robust: the perturbed twins' mean metrics (default) or their worst",
    )
    p.add_argument(
        "--time-term",
        choices=("iterations", "cpu"),
        default=None,
        help="S: FDDP iterations per MPC call (default; ~1 for any parameters, so alpha "
        "hardly matters) or the solve's CPU time on its thread (moves, not reproducible)",
    )
    p.add_argument(
        "--fidelity",
        choices=sorted(FIDELITY_POLICIES),
        default=None,
        help="low: the realistic twin (the FMU with friction and a 4 ms delay, as the "
        "twin flags change it) over the first third of the task; high: the same "
        "twin over all of it; low-high: low until it stalls, then high, reporting a "
        "high-fidelity best; ideal: the twin without friction, delay or noise, for "
        f"studies of the controller itself (default {d.fidelity})",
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
        type=_refit,
        default=None,
        metavar="auto|K",
        help="infer the GP hyperparameters on every K-th fit only (NUTS samples or MAP "
        f"values), holding them in between while the GP takes the new data; {AUTO_REFIT}: "
        f"every fit below {AUTO_FROM} points, every {AUTO_EVERY}th from there (default "
        f"{d.refit_every}; 1: every fit, as the paper)",
    )
    p.add_argument(
        "--propose-ahead",
        type=_on_off,
        default=None,
        metavar="on|off",
        help="on (default): fit and propose the next BO point while every worker is busy, "
        "so a worker that frees up starts at once; off: propose when a worker is free, "
        "from every finished trial",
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
    p.add_argument(
        "--uncertainty",
        default=None,
        metavar="on|off|ranges|FILE",
        help="on: tune for the robot you may have at the cost of one simulation per "
        "trial: each trial runs on one twin drawn from the twin file's [uncertainty] "
        "table, else from robustness's ranges (payload 0-5 kg, friction and armature "
        "x0.5-x2, delay 2-8 ms in whole periods; ranges: those even with a table; FILE: a "
        "ranges file as robustness --ranges reads), the GPs take the twin's factors as "
        "inputs, the acquisition maximises the CVaR (--risk-alpha) over a set of 8 twins, "
        "and each BO trial runs on the twin of the set where its parameters likely do worst; "
        "the best is the trial whose parameters have the best "
        "CVaR, re-run on the nominal twin and on the 3 twins where it likely does worst "
        "(else the next best, 8 at most). "
        "off: every trial on the nominal twin. Default: on where the --twin file has an "
        "[uncertainty] table, else off",
    )
    p.add_argument(
        "--risk-alpha",
        type=float,
        default=None,
        metavar="ALPHA",
        help="--uncertainty: the CVaR's level, the mean over the worst 1 - ALPHA of the "
        "twins (default 0.75: the worst quarter)",
    )
    p.add_argument(
        "--constraints",
        type=_on_off,
        default=None,
        metavar="on|off",
        help="on (the default with --method gp or vanilla): every trial is judged by "
        "deploy's watchdogs (speed, saturation, position margin, tracking; --watchdogs) and "
        "the tool's turn (--max-tool-rotation) as outcome constraints the tuner models, and "
        "the best reported and written is the best trial within them; off (the default, "
        "and the only choice, with the paper's saasbo, saasbo-map and ax-saasbo): the "
        "unconstrained objective",
    )
    p.add_argument(
        "--max-tool-rotation",
        type=float,
        default=None,
        metavar="DEG",
        help="constraints: the tool's largest turn from its start orientation, degrees "
        f"(plus the task's own --tilt; default {DEFAULT_MAX_TOOL_ROTATION_DEG:g})",
    )
    p.add_argument(
        "--watchdogs",
        type=Path,
        default=None,
        metavar="FILE",
        help="constraints: the watchdogs file deploy will use (TOML/YAML/JSON; default: "
        "deploy's default bounds)",
    )
    add_task_arguments(p, defaults=False)
    p.add_argument(
        "--mpc-latency",
        default=None,
        metavar="measured|SECONDS",
        help="the MPC's computation latency in every trial (run --mpc-latency): the plan "
        "from x(t) acts from t + latency (default for a new study: measured on this "
        "machine, recorded in study.json; a resumed study keeps its own)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_tune)


def _refit(text: str) -> int | str:
    if text == AUTO_REFIT:
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected auto or an integer, got {text!r}") from None


def _on_off(text: str) -> bool:
    if text not in ("on", "off"):
        raise argparse.ArgumentTypeError(f"expected on or off, got {text!r}")
    return text == "on"


def _given_settings(a: argparse.Namespace) -> dict:
    """The StudySettings fields the flags give; with --preset, the preset's too (a flag
    that contradicts it is refused by ``tuning.study.preset_settings``), and ``a.cost``
    the preset's."""
    given = {
        field: getattr(a, flag)
        for flag, field in SETTING_FLAGS.items()
        if getattr(a, flag) is not None
    }
    if getattr(a, "preset", None) is None:
        return given
    given, problem = preset_settings(a.preset, given, {"cost": a.cost})
    a.cost = problem["cost"]
    return given


def cmd_tune(a: argparse.Namespace) -> int:
    from twin_cosim import tuning

    given = _given_settings(a)
    if a.resume is not None:
        if a.study is not None and a.study != a.resume:
            raise InputError("give either --study (new) or --resume (existing), not both")
        store = tuning.StudyStore.open(a.resume)
        store.check_resumable()  # an archived study: refused before a latency is measured
        stored = store.settings()
        check_applicable(given, {**stored, **given})
        _refuse_twin_flags_at_ideal(a, {**stored, **given}.get("fidelity"))
        stored_problem = tuning.problem_from_description(stored["problem"])
        if a.problem is not None and a.problem != stored["problem"]["kind"]:
            raise tuning.StudyError(
                f"study {str(a.resume)!r} was started with --problem "
                f"{stored['problem']['kind']}, not {a.problem}; start a new --study"
            )
        given_constraints = [
            f"--{k.replace('_', '-')}" for k in STUDY_FIXED if getattr(a, k) is not None
        ]
        if given_constraints:
            raise InputError(
                f"{', '.join(given_constraints)}: a study keeps the constraints and the "
                "twin's uncertainty it began with (study.json); drop them, or start a new "
                "--study"
            )
        problem = with_flags(stored_problem, a)
        if a.mpc_latency is not None and a.problem != "synthetic":
            problem = _with_latency(problem, a.mpc_latency)
        folder = a.resume
        with _resume_hint(folder):
            result = tuning.resume_study(a.resume, problem, progress=not a.quiet, **given)
    else:
        given.setdefault("workers", os.cpu_count() or 1)
        settings = StudySettings(**given)
        check_applicable(given, settings.to_dict())
        _refuse_twin_flags_at_ideal(a, settings.fidelity)
        folder = a.study or Path("studies") / f"{settings.method}-seed{settings.seed}"
        tuning.StudyStore.check_new(folder)  # before the latency is measured (seconds)
        problem = new_problem(a, settings.seed, settings.method)
        if a.problem != "synthetic":
            _check_fidelity_fmus(problem, FIDELITY_POLICIES[settings.fidelity])
            problem.check(FIDELITY_POLICIES[settings.fidelity])  # before the measurement
            problem = _with_latency(problem, a.mpc_latency or "measured")
        with _resume_hint(folder):
            result = tuning.run_study(settings, problem, folder, progress=not a.quiet)
    _print_result(result, Path(folder), problem)
    if result.get("best") is None and result.get("constraints"):
        from twin_cosim.twin.outcome import ExitCode

        return ExitCode.OUTSIDE_THRESHOLDS
    return 0


@contextmanager
def _resume_hint(folder: Path):
    """On Ctrl-C or SIGTERM: how many trials the study kept and how to go on."""
    try:
        yield
    except KeyboardInterrupt:
        from twin_cosim.tuning import StudyStore

        try:
            n = len(StudyStore.open(folder).trials())
        except Exception:  # no study yet (stopped before it was stored), or unreadable
            n = None
        if n is not None:
            print(
                f"{n} trials kept in {folder}; go on with: twin-cosim tune --resume "
                f"{shlex.quote(str(folder))}",
                file=sys.stderr,
            )
        raise


def _with_latency(problem, text: str):
    from dataclasses import replace

    from twin_cosim.controller.closed_loop import resolve_mpc_latency

    if not hasattr(problem, "task"):
        raise InputError("--mpc-latency: no effect with --problem synthetic (no MPC); drop it")
    config = problem.config(problem.task.params, "high")
    latency = resolve_mpc_latency(config, text, where="--mpc-latency")
    return replace(problem, task=replace(problem.task, mpc_latency=latency))


def _refuse_twin_flags_at_ideal(a: argparse.Namespace, fidelity: str | None) -> None:
    """The twin flags set the low and high fidelities' twin; ``ideal`` keeps its own."""
    if fidelity != "ideal" or a.problem == "synthetic":
        return  # (the synthetic problem refuses every task flag itself)
    twin_flags = {"--plant": a.plant, "--twin": a.twin, "--friction": a.friction,
                  "--delay": a.delay, "--noise": a.noise,
                  "--start-value": a.start_value or None}  # fmt: skip
    flags = [flag for flag, value in twin_flags.items() if value is not None]
    if flags:
        by = " (--preset paper's)" if getattr(a, "preset", None) else ""
        raise InputError(
            f"{', '.join(flags)}: no effect with --fidelity ideal{by}, which runs the ideal "
            "Pinocchio twin; drop them, or tune on the twin they describe (--fidelity high "
            "or low-high)"
        )


def new_problem(a: argparse.Namespace, seed: int, method: str = "gp"):
    """The problem a new study's flags describe."""
    from dataclasses import replace

    from twin_cosim.controller.closed_loop import RunConfig
    from twin_cosim.tuning.objective import SyntheticProblem, TwinProblem

    if a.problem == "synthetic":
        _refuse_with_synthetic(a)
        return SyntheticProblem(delay=0.05)
    # --robust's twins are drawn from the study's seed
    problem = TwinProblem(task=RunConfig(seed=seed), robust_seed=seed)
    problem = with_flags(replace(problem, constraints=_constraints(a, method)), a)
    return replace(problem, uncertainty=_uncertainty(a, problem.fidelity("high").twin, method))


def _uncertainty(a: argparse.Namespace, twin, method: str):
    """The twin's uncertainty of a new study (None: the nominal twin): --uncertainty's,
    by default the twin file's ``[uncertainty]`` where it has one."""
    from twin_cosim.tuning.environment import TwinUncertainty
    from twin_cosim.tuning.proposers import CONSTRAINED_METHODS
    from twin_cosim.twin.uncertainty import DEFAULT_RANGES, load_ranges

    given = a.uncertainty
    if given is None and twin.uncertainty is not None:
        if method not in CONSTRAINED_METHODS:
            raise InputError(
                f"the twin file's [uncertainty] is tuned over by --method "
                f"{' or '.join(CONSTRAINED_METHODS)}; give --uncertainty off to tune "
                f"--method {method} on the nominal twin"
            )
        given = "on"
    if given in (None, "off"):
        if a.risk_alpha is not None:
            raise InputError("--risk-alpha acts only with --uncertainty; drop it or add it")
        return None
    if given == "on":
        ranges = twin.uncertainty if twin.uncertainty is not None else DEFAULT_RANGES
    else:
        ranges = DEFAULT_RANGES if given == "ranges" else load_ranges(given)
    alpha = 0.75 if a.risk_alpha is None else a.risk_alpha
    return TwinUncertainty(alpha=alpha, ranges=ranges)


def _constraints(a: argparse.Namespace, method: str):
    """The outcome constraints of a new study (None: unconstrained): on by default with
    the methods that model them, off with the paper's."""
    from twin_cosim.controller.constraints import OutcomeConstraints
    from twin_cosim.controller.watchdogs import Watchdogs
    from twin_cosim.tuning.proposers import CONSTRAINED_METHODS

    on = a.constraints if a.constraints is not None else method in CONSTRAINED_METHODS
    given = [f for f, v in (("--max-tool-rotation", a.max_tool_rotation),
                            ("--watchdogs", a.watchdogs)) if v is not None]  # fmt: skip
    if not on:
        if a.constraints is None and given:
            raise InputError(
                f"{', '.join(given)}: no effect with --method {method}, which tunes the "
                "paper's unconstrained objective; drop them, or use --method gp"
            )
        if given:
            raise InputError(f"{', '.join(given)}: no effect with --constraints off; drop them")
        return None
    if method not in CONSTRAINED_METHODS:
        raise InputError(
            f"--constraints on: --method {method} models no constraints (the paper's "
            f"unconstrained objective); use --method {' or '.join(CONSTRAINED_METHODS)}"
        )
    rotation = a.max_tool_rotation
    if rotation is not None and not (0.0 < rotation <= 180.0):
        raise InputError(f"--max-tool-rotation must be in (0, 180] degrees, got {rotation:g}")
    return OutcomeConstraints(
        Watchdogs.load(a.watchdogs),
        math.radians(DEFAULT_MAX_TOOL_ROTATION_DEG if rotation is None else rotation),
    )


def with_flags(problem, a: argparse.Namespace):
    """``problem`` with what the task flags, --bounds and --cost give replacing its own
    (a twin problem; ``run_study`` / ``resume_study`` check it)."""
    from dataclasses import replace

    from twin_cosim.controller.run_config import realistic_twin
    from twin_cosim.tuning.objective import SyntheticProblem
    from twin_cosim.tuning.space import load_space

    if isinstance(problem, SyntheticProblem):
        _refuse_with_synthetic(a)
        return problem
    # the twin flags change the realistic twin, as deploy's and robustness's do: a
    # --delay must not lose the friction and the FMU that make the fidelities realistic
    problem = problem.given(_task_fields(a, base_twin=realistic_twin()[1]))
    changes = {}
    if a.bounds is not None:
        changes["space"] = load_space(a.bounds)
    if a.cost is not None:
        changes["cost"] = a.cost
    if a.time_term is not None:
        changes["time_term"] = a.time_term
    if a.robust is not None:
        changes["robust"] = a.robust  # TwinProblem checks the number
    if a.robust_stat is not None:
        if not (a.robust or problem.robust):
            raise InputError("--robust-stat acts only with --robust N; drop it or give N")
        changes["robust_stat"] = a.robust_stat
    return replace(problem, **changes)


def _task_fields(a: argparse.Namespace, base_twin=None) -> dict:
    try:
        return task_fields(a, base_twin)
    except InputError:
        raise
    except ValueError as e:  # a twin file's or a field's own check
        raise InputError(str(e)) from None


def _refuse_with_synthetic(a: argparse.Namespace) -> None:
    given = [f"--{k}" for k in ("bounds", "cost") if getattr(a, k) is not None]
    for flag in ("time_term", "robust", "robust_stat", "constraints", "max_tool_rotation",
                 "watchdogs", "uncertainty", "risk_alpha"):  # fmt: skip
        if getattr(a, flag, None) is not None:
            given.append("--" + flag.replace("_", "-"))
    if getattr(a, "mpc_latency", None) is not None:
        given.append("--mpc-latency")
    given += flags_of(_task_fields(a))
    if given:
        raise InputError(
            f"{', '.join(given)}: no effect with --problem synthetic (a fixed test "
            "function on the unit cube, no twin, no task); drop them or tune the twin"
        )


def _check_fidelity_fmus(problem, names: tuple[str, ...]) -> None:
    from twin_cosim.twin.plants.fmu_plant import BUILD_HINT, require_fmu

    for name in names:
        plant = problem.fidelity(name).plant
        if plant.endswith(".fmu"):
            require_fmu(plant, f"{name}-fidelity FMU", f"{BUILD_HINT}, or give --plant")


def _errors(full: dict) -> str:
    def one(m: dict) -> str:
        if m["status"] != "ok":
            return f"{m['status']} ({m['reason']})"
        return f"{m['error_mean_mm']:.2f} mm avg / {m['error_max_mm']:.2f} mm max"

    return f"tracking {one(full['best'])} (default {one(full['default'])})"


def _print_result(result: dict, folder: Path, problem) -> None:
    from twin_cosim.tuning.study import CHECKED_CANDIDATES, CHECKED_TWINS

    best = result.get("best")
    print(
        f"study: {folder} ({result['trials']} trials, {result['failed']} failed"
        f"{', stopped early' if result['stopped_early'] else ''})"
    )
    c = result.get("constraints")
    if c:
        turn = math.degrees(c["bounds"]["max_tool_rotation_rad"]) if c["bounds"] else None
        broke = c["reference_broke"]
        print(
            "constraints (deploy's watchdogs"
            + (f", the tool's turn <= {turn:.3g} deg" if turn is not None else "")
            + f"): {c['feasible']} of {c['trials']} trials at {result['best_fidelity']} "
            "fidelity held them" + (f"; the defaults broke {', '.join(broke)}" if broke else "")
        )
        if not best:
            what = (
                "no trial held every constraint"
                if getattr(problem, "uncertainty", None) is None
                else f"no parameters of the best {CHECKED_CANDIDATES} by CVaR held every "
                f"constraint on the nominal twin and on their {CHECKED_TWINS} likely worst "
                "twins (narrow the ranges, --uncertainty)"
            )
            print(
                f"{what}: nothing was written to best_params.toml "
                "(widen --bounds or the constraints, or give the study more --iterations)"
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
        if "risk" in best:
            print(
                f"  (trial {best['index']}: the best CVaR over the twins' uncertainty, "
                f"{best['risk']:.3f} in the GP's units, re-run on the nominal twin)"
            )
        deployable = result.get("deployable")
        if deployable is not None:
            d = deployable["best"]
            print(
                f"within deploy's default watchdogs: {deployable['trials']} "
                f"trial{'' if deployable['trials'] == 1 else 's'}"
                + (
                    f"; the best J = {d['J']:.4f} (trial {d['index']})"
                    if d is not None
                    else " (deploy's dry run would stop every one)"
                )
                # (the best of a study of the uncertainty is judged by its nominal re-run)
                + ("" if "risk" in best or (d is not None and d["index"] == best["index"])
                   else "; the best above is not among them")
            )  # fmt: skip
        full = result.get("full_task")
        if full:
            print("over the whole task (the study ran its first part): " + _errors(full))
        if (folder / "best_params.toml").exists():
            params = folder / "best_params.toml"
            print(f"parameters: {params}")
            # gains tuned on one twin can diverge on a slower or lighter one (bench/README);
            # robustness draws the payload itself, so it cannot take a study's --payload
            task = getattr(problem, "task", None)  # None: the synthetic problem
            if task is not None and not task.payload_mass:
                command = f"twin-cosim robustness --params {shlex.quote(str(params))}"
                if getattr(problem, "robust", 0):  # twins it was not tuned on
                    command += f" --seed {100 if problem.robust_seed != 100 else 101}"
                print(f"before deploy, on perturbed twins: {command}")
    tm = result.get("timing")
    if tm and tm.get("trials") == 0:
        print("time: nothing was left to run (the study had finished)")
    elif tm:
        print(
            f"time: {tm['wall_s']:.1f} s wall; workers simulated {tm['simulate_s']:.1f} s and "
            f"were idle {100 * tm['worker_idle_fraction']:.0f}% of the time; the surrogate "
            f"took {tm['fit_s']:.1f} s to fit and {tm['propose_s']:.1f} s to propose"
        )
