"""Where a tuned parameter file comes from, and the deploy gate that checks it.

``twin-cosim tune`` writes ``STUDY/best_params.toml`` with the parameter values (the
top-level keys ``run --params`` reads) and a ``[provenance]`` table (``Provenance``,
its one writer); a command reads the file once (``TunedFile``) and asks that what it
was tuned for::

    [provenance]
    study = "/abs/path/STUDY"       # the study folder
    trial = 7                       # the trial's index in STUDY/trials.jsonl
    fidelity = "high"               # the fidelity it ran at ...
    plant = "/abs/path/ur10e.fmu"   # ... on this plant
    J = 0.93                        # its objective (1 = the default parameters)
    written = "2025-05-01T12:00:00+00:00"
    theta = [...]                   # the 12 tuned values, as in the file above

    [provenance.twin.friction]      # the fidelity's twin: a twin file's tables
    [provenance.twin.delay]
    [provenance.task]               # the task: RunConfig without params, plant, twin
    [provenance.task.mpc]
    [provenance.metrics]            # the trial's twin run: status, outcome, reason,
                                    # error_mean_mm, error_max_mm, iterations,
                                    # saturated_fraction (saturated_from: trial / rerun),
                                    # margins (summary.json's)
    [provenance.versions]           # twin.versions.versions() at writing
    [provenance.constraints]        # the study's outcome constraints, if any
    [provenance.constraints.watchdogs]  # (controller.constraints): the bounds it held
                                    # every trial to, and max_tool_rotation_rad

A value that is None is absent (TOML has no null): absent reads as "not recorded".

``check_provenance`` is the deploy gate. What it refuses, and whether ``--force``
overrides it (``--force`` is for what *cannot be checked* or was tuned for other
conditions, a judgement the user may make; it never deploys a run the twin saw fail):

==========================================================  ================
refused                                                      --force
==========================================================  ================
no ``[provenance]`` (a hand-written file), or one that        overrides
cannot be read (a table or value missing or mistyped)
the trial ran on a twin without friction or without delay     overrides
(an ideal-twin optimum is the stiffest controller, which
diverges on the robot: bench/README.md)
the trial ran part of the task only (``task_fraction`` < 1)   overrides
the task differs in a field that matters (``TUNED_FOR``,      overrides
``MPC_FIELDS``), its record cannot be read, or the run goes
past the stop time the trial ran to (tune --stop-time)
the parameter values differ from the trial's (edited)         overrides
the trial's twin run went past deploy's watchdogs (its        overrides
recorded margins judged by the deploy's bounds)
the study did not hold its trials to deploy's watchdogs      overrides
(no ``constraints``: an unconstrained study, e.g. the
paper's method; or bounds looser than deploy's)
the twin run did not end ok (diverged, failed)                never
saturated_fraction above ``SATURATED_MAX``                    never
==========================================================  ================

A refusal raises ``InputError`` (one line, exit 2) naming the file and every reason
found; with ``--force`` the overridable reasons come back as warnings, for the caller
to log.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import NamedTuple

from twin_cosim.controller.constraints import OutcomeConstraints
from twin_cosim.controller.params import MpcParams, portable, read_params_file
from twin_cosim.controller.run_config import RunConfig, validate
from twin_cosim.controller.task import TASK_FIELDS
from twin_cosim.controller.watchdogs import Watchdogs
from twin_cosim.twin.config_files import is_number
from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.twin_config import TwinConfig

# Largest share of the control periods in which the torque command may have hit a limit:
# 1% (0.3 s of a 30 s run). A controller that leans on the limits tracks by luck of the
# twin's friction model; the robot's own limits stop it (a protective stop).
SATURATED_MAX = 0.01

# The fields that change what the parameters were tuned for: the task (its path and
# timing), the MPC's rate and reference, the load; and the MPC's own settings
# (``MPC_FIELDS``). (A stop time is checked apart: deploying less than was tuned is fine,
# more is not. The seed, the MPC's threads, the plant step and integrator do not count.)
TUNED_FOR = (*TASK_FIELDS, "mpc_rate", "plan_mode", "payload_mass")

MPC_FIELDS = ("horizon", "dt", "max_iter", "th_stop")

RETUNE = "tune with the same task, or --force"
NO_FORCE = (
    "--force does not deploy parameters the twin saw fail: tune again "
    "(twin-cosim tune), at the high fidelity"
)


@dataclass(frozen=True)
class Provenance:
    """The ``[provenance]`` table the tuner writes (the keys of the module's docstring):
    the one writer, ``table()``. Read back, a table is untrusted: ``TunedFile`` reads it
    and the gate checks it key by key."""

    study: str  # the study folder, absolute
    trial: int  # the trial's index in STUDY/trials.jsonl
    fidelity: str
    plant: str
    task_fraction: float
    J: float
    written: str  # ISO 8601, UTC
    theta: list[float]  # the 12 tuned values
    twin: dict  # the fidelity's twin, a twin file's tables
    task: dict  # RunConfig.to_dict() without params, plant, twin
    metrics: dict  # the trial's twin run (status ... saturated_fraction, saturated_from)
    versions: dict  # twin.versions.versions() at writing
    # the study's outcome constraints (controller.constraints: the watchdogs' bounds it held
    # every trial to, the tool's turn); None: an unconstrained study
    constraints: dict | None = None

    def table(self) -> dict:
        """As written to the file: None values left out (TOML has no null)."""
        return portable(asdict(self))


@dataclass(frozen=True)
class TunedFile:
    """A parameter file, read once per command: its path and text, the values, and its
    ``[provenance]`` table (None for a hand-written file), which the methods read."""

    path: Path
    text: str
    params: MpcParams
    provenance: dict | None

    @classmethod
    def read(cls, path: str | Path) -> TunedFile:
        """ParamsError (one line) for a file that is missing, a folder or unreadable."""
        params, provenance, text = read_params_file(path)
        return cls(Path(path), text, params, provenance)

    @classmethod
    def of(cls, given: str | Path | TunedFile) -> TunedFile:
        return given if isinstance(given, TunedFile) else cls.read(given)

    def task(self) -> RunConfig | None:
        """The task it was tuned for (``recorded_task``)."""
        return recorded_task(self.provenance)

    def unrecorded_task_fields(self) -> list[str]:
        return unrecorded_task_fields(self.provenance)

    def tuned_run(self) -> TunedRun | None:
        """The run it was tuned on (``tuned_run``)."""
        return tuned_run(self.path, self.provenance)

    def check(self, task: RunConfig, force: bool, watchdogs: Watchdogs | None = None) -> list[str]:
        """The deploy gate for ``task`` (``check_provenance``), the values included, the
        trial's margins judged by ``watchdogs`` (deploy's)."""
        return check_provenance(
            self.path, self.provenance, task, force, params=self.params, watchdogs=watchdogs
        )


def check_provenance(
    params_path: str | Path,
    provenance: dict | None,
    task: RunConfig,
    force: bool,
    params: MpcParams | None = None,
    watchdogs: Watchdogs | None = None,
) -> list[str]:
    """The deploy gate (the table in the module's docstring). ``provenance`` is what
    ``load_params_with_provenance`` read from ``params_path``; ``task`` the run to
    deploy; ``params``, if given, the file's values (checked against the trial's).
    Returns the reasons ``force`` overrode (empty without force); raises InputError."""
    where = f"params file {str(params_path)!r}"
    hard, soft = _problems(provenance, task, params, watchdogs)
    if hard:
        raise InputError(f"{where}: {'; '.join(hard)}; {NO_FORCE}")
    if soft and not force:
        raise InputError(f"{where}: {'; '.join(soft)}; {RETUNE}")
    return [f"{where}: {s} (deployed anyway: --force)" for s in soft]


def _problems(
    prov: dict | None, task: RunConfig, params: MpcParams | None, watchdogs: Watchdogs | None
) -> tuple[list[str], list[str]]:
    """(reasons never overridden, reasons --force overrides)."""
    if prov is None:
        return [], ["it has no [provenance]: it was not written by a study (twin-cosim tune)"]
    if not isinstance(prov, dict):
        return [], ["its provenance is not a table"]
    hard: list[str] = []
    soft: list[str] = []
    trial = f"trial {prov.get('trial', '?')} at fidelity {prov.get('fidelity', '?')!r}"

    metrics = prov.get("metrics")
    if not isinstance(metrics, dict):
        soft.append("its [provenance] has no metrics: the twin run cannot be checked")
    else:
        status = metrics.get("status")
        if status is None:
            soft.append("its [provenance.metrics] has no status: the twin run cannot be checked")
        elif status != "ok":
            outcome = metrics.get("outcome", status)
            reason = metrics.get("reason")
            hard.append(
                f"its twin run ({trial}) {'diverged' if outcome == 'diverged' else 'failed'}"
                + (f": {reason}" if reason else f" (status {status!r})")
            )
        sat = metrics.get("saturated_fraction")
        if sat is None:
            soft.append(
                "its [provenance.metrics] has no saturated_fraction: the saturation "
                "cannot be checked"
            )
        elif not is_number(sat):
            soft.append(f"its saturated_fraction {sat!r} is not a number")
        elif not (float(sat) <= SATURATED_MAX):  # NaN refused too
            hard.append(
                f"its twin run ({trial}) saturated the torque in {float(sat):.1%} of the "
                f"control periods (at most {SATURATED_MAX:.0%})"
            )
        if watchdogs is not None and status == "ok":
            soft += _watchdog_problems(metrics, watchdogs, trial)
    if watchdogs is not None:
        soft += _constraint_problems(prov.get("constraints"), watchdogs)

    twin = None  # the trial's, where it can be read
    try:
        if "twin" not in prov:
            raise InputError("its [provenance] has no twin: the fidelity cannot be checked")
        twin = TwinConfig.from_dict(prov["twin"], source="its [provenance.twin]")
    except InputError as e:
        soft.append(str(e))
    else:
        missing = [
            name
            for name, absent in (("friction", twin.friction is None), ("delay", not twin.delay > 0))
            if absent
        ]
        if missing:
            soft.append(
                f"{trial} ran on a twin without {' or '.join(missing)}: an ideal-twin "
                "result does not transfer to the robot"
            )
    fraction = prov.get("task_fraction", 1.0)
    if not is_number(fraction):
        soft.append(f"its task_fraction {_show(fraction)} is not a number")
    elif not float(fraction) >= 1.0:  # NaN refused too
        soft.append(
            f"{trial} ran the first {float(fraction):.0%} of the task only: how it does "
            "over the whole task is not known (tune with --fidelity low-high or high)"
        )
    soft += _payload_problems(prov, twin, task, trial)

    recorded = prov.get("task")
    if not isinstance(recorded, dict):
        soft.append("its [provenance] has no task: the task cannot be compared")
    else:
        soft += _task_problems(recorded, task, trial)

    if params is not None:
        theta = prov.get("theta")
        if theta is None:
            soft.append("its [provenance] has no theta: the values cannot be compared")
        elif not _same(theta, params.theta().tolist()):
            soft.append(f"its values are not those of {trial} (edited after the study?)")
    return hard, soft


def _watchdog_problems(metrics: dict, watchdogs: Watchdogs, trial: str) -> list[str]:
    """The bounds of deploy's watchdogs the trial's twin run went past, by its recorded
    margins (a study before they were recorded: nothing to judge; the dry run still
    runs)."""
    if "margins" not in metrics:
        return []
    try:
        excess = watchdogs.excess(metrics["margins"], metrics.get("error_max_mm"))
    except (TypeError, KeyError, AttributeError, ValueError):
        return ["its [provenance.metrics.margins] cannot be read"]
    over = [f"{k} by {excess[k]:.3g}" for k in Watchdogs.bounds_past(excess or {})]
    if not over:
        return []
    return [
        f"its twin run ({trial}) went past deploy's watchdogs ({', '.join(over)}): the "
        "loop would stop it (tune for gains within them, or --watchdogs with wider bounds)"
    ]


def _constraint_problems(recorded: object, watchdogs: Watchdogs) -> list[str]:
    """Whether the study held every trial to bounds at least as strict as deploy's
    watchdogs (``controller.constraints``)."""
    if recorded is None:
        return [
            "its study did not hold its trials to deploy's watchdogs (an unconstrained "
            "study: --constraints off, the paper's --method saasbo, or one from before "
            "constraints): tune with the default method"
        ]
    try:
        looser = OutcomeConstraints.from_dict(recorded).looser_than(watchdogs)
    except (TypeError, KeyError, AttributeError, ValueError):
        return ["its [provenance.constraints] cannot be read"]
    if not looser:
        return []
    return [
        f"its study held its trials to bounds looser than deploy's watchdogs "
        f"({', '.join(looser)}): tune with --watchdogs of this deploy"
    ]


def _task_problems(recorded: dict, task: RunConfig, trial: str) -> list[str]:
    """What keeps ``task`` from being the recorded one: an unreadable record, a field or
    MPC setting that differs, a longer run than the trial's."""
    _, unreadable = _read_task(recorded)
    if unreadable:  # what it would be compared with is the defaults: no more to say
        return [f"its [provenance.task] cannot be read ({unreadable})"]
    problems = []
    wanted = task.to_dict()
    mpc = recorded.get("mpc") if isinstance(recorded.get("mpc"), dict) else {}
    diffs = [
        f"{k} {_show(recorded.get(k))} there, {_show(wanted[k])} here"
        for k in TUNED_FOR
        if not _same(recorded.get(k), wanted[k])
    ] + [
        f"mpc.{k} {_show(mpc.get(k))} there, {_show(wanted['mpc'][k])} here"
        for k in MPC_FIELDS
        if not _same(mpc.get(k), wanted["mpc"][k])
    ]
    if diffs:
        problems.append(f"it was tuned for another task ({', '.join(diffs)})")
    # The trial ran to its stop time, else over the whole path (its duration).
    tuned_stop = recorded.get("stop_time")
    if tuned_stop is None:  # absent, or a YAML / JSON null
        tuned_stop = recorded.get("duration")
    stop = task.end_time
    if not is_number(tuned_stop):
        problems.append("its [provenance.task] records no stop time or duration")
    elif stop > float(tuned_stop) + 1e-9:
        problems.append(
            f"{trial} ran {float(tuned_stop):g} s of the task, this run {stop:g} s: how it "
            f"does after {float(tuned_stop):g} s is not known (give --stop-time "
            f"{float(tuned_stop):g}, or tune it for the time you need: tune --stop-time)"
        )
    return problems


def _payload_problems(
    prov: dict, tuned_twin: TwinConfig | None, task: RunConfig, trial: str
) -> list[str]:
    """The payload the trial ran with (its twin's [payload], else the task's) against
    this run's, where the task fields alone cannot tell (a --twin file's [payload])."""
    recorded = prov.get("task") if isinstance(prov.get("task"), dict) else {}
    if tuned_twin is None or not _same(recorded.get("payload_mass"), task.payload_mass):
        return []  # said already: the twin unreadable, or payload_mass differs
    there = tuned_twin.payload.mass if tuned_twin.payload else task.payload_mass
    here = task.twin.payload.mass if task.twin.payload else task.payload_mass
    if _same(there, here):
        return []
    return [
        f"{trial} ran with a {there:g} kg payload, this run with {here:g} kg (a twin file's "
        "[payload]): give the twin file it was tuned with, or tune with this one"
    ]


def _read_task(recorded: dict) -> tuple[RunConfig | None, str | None]:
    """(the recorded task on a default RunConfig, None) or (None, why it cannot be)."""
    kept = {k: v for k, v in recorded.items() if k in (*TUNED_FOR, "stop_time")}
    mpc = recorded.get("mpc", {})
    if not isinstance(mpc, dict):
        return None, f"mpc is {_show(mpc, 'null')}, not a table"
    # the MPC's threads are the deploying machine's (one), not the study's
    kept["mpc"] = {k: v for k, v in mpc.items() if k != "nthreads"}
    try:
        task = RunConfig.from_dict(kept)
        validate(task)
    except InputError as e:
        return None, _clip(str(e))
    except (TypeError, ValueError, AttributeError, ArithmeticError) as e:
        return None, _clip(f"{type(e).__name__}: {e}")
    return task, None


def recorded_task(provenance: object) -> RunConfig | None:
    """The task a parameter file was tuned for, as its provenance records it: the fields
    the gate compares (``TUNED_FOR``), the stop time and the MPC's settings, on a
    default RunConfig (the plant, twin, latency and the MPC's threads are the deploy's
    own). None where the provenance records no task, or one that cannot be read or used:
    the gate then refuses (unless --force) and says why."""
    if not isinstance(provenance, dict) or not isinstance(provenance.get("task"), dict):
        return None
    if not any(k in provenance["task"] for k in TUNED_FOR):
        return None  # a task table that records nothing of the task
    return _read_task(provenance["task"])[0]


def unrecorded_task_fields(provenance: object) -> list[str]:
    """The fields of ``recorded_task`` its provenance does not hold (the defaults')."""
    recorded = provenance.get("task") if isinstance(provenance, dict) else None
    if not isinstance(recorded, dict):
        return []
    mpc = recorded.get("mpc") if isinstance(recorded.get("mpc"), dict) else {}
    return [k for k in TUNED_FOR if k not in recorded] + [
        f"mpc.{k}" for k in MPC_FIELDS if k not in mpc
    ]


UNREADABLE = (
    "give the best_params.toml a study wrote, or delete its [provenance] table to check "
    "the values on the task and twin the flags give"
)


class TunedRun(NamedTuple):
    config: RunConfig  # task, plant, twin, MPC latency (0 where not recorded)
    latency_recorded: bool  # False for a study older than --mpc-latency


def tuned_run(params_path: str | Path, provenance: dict | None) -> TunedRun | None:
    """The run the parameters were tuned on, as their provenance records it: the task
    (the whole task, also for a trial that ran a part of it), the plant, the twin and
    the MPC latency (``latency_recorded`` False where the study predates it); None for a file
    without ``[provenance]``. A provenance that lacks one of them or holds one that
    cannot be read is an InputError, one line naming the file (it is untrusted)."""
    if provenance is None:
        return None
    where = f"params file {str(params_path)!r}"
    if not isinstance(provenance, dict):
        raise InputError(f"{where}: its provenance is not a table; {UNREADABLE}")
    missing = [k for k in ("plant", "twin", "task") if k not in provenance]
    if missing:
        raise InputError(f"{where}: its [provenance] has no {' or '.join(missing)}; {UNREADABLE}")
    plant, task = provenance["plant"], provenance["task"]
    if not isinstance(plant, str) or not isinstance(task, dict):
        raise InputError(f"{where}: its [provenance] plant or task is mistyped; {UNREADABLE}")
    try:
        twin = TwinConfig.from_dict(provenance["twin"], source="its [provenance.twin]")
        config = RunConfig.from_dict({k: v for k, v in task.items() if k != "twin"})
    except InputError as e:
        raise InputError(f"{where}: {e}; {UNREADABLE}") from None
    except (TypeError, ValueError, AttributeError) as e:
        raise InputError(
            f"{where}: its [provenance.task] cannot be read ({e}); {UNREADABLE}"
        ) from None
    # the values, checked as a run's are (the plant's file is the caller's: --plant may
    # replace one that is not here)
    try:
        validate(replace(config, plant="exudyn" if plant == "exudyn" else "pinocchio", twin=twin))
    except InputError as e:
        raise InputError(f"{where}: its [provenance] {e}; {UNREADABLE}") from None
    return TunedRun(replace(config, plant=plant, twin=twin), "mpc_latency" in task)


def _same(a: object, b: object) -> bool:
    """Equal, numbers to 1e-9 relative (a value read back from a file is exact; this
    only forgives a 0.1 written as 0.1000000000000001 by another tool)."""
    if is_number(a) and is_number(b):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def _show(v: object, none: str = "not recorded") -> str:
    return none if v is None else _clip(repr(v))


def _clip(text: str, most: int = 120) -> str:
    """A value from an untrusted file, short enough for a one-line message."""
    return text if len(text) <= most else text[: most - 5] + " ...)"
