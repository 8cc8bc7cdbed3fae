"""What one closed-loop run is given (``RunConfig``), and the check of it.

``validate`` raises ``InputError`` (one line, exit 2) for anything a run cannot use; it
runs before anything is built or written.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING

from twin_cosim.controller.mpc_config import MpcConfig
from twin_cosim.controller.params import MpcParams
from twin_cosim.controller.task import TASK_FIELDS, Task
from twin_cosim.controller.trajectories import Trajectory
from twin_cosim.twin.config_files import is_number
from twin_cosim.twin.friction import FrictionParams
from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.plants import check_plant_spec
from twin_cosim.twin.timebase import MAX_STOP_TIME, period_steps, to_ns
from twin_cosim.twin.twin_config import TwinConfig
from twin_cosim.twin.ur10e_params import CONTROL_PERIOD

if TYPE_CHECKING:  # pinocchio is loaded where a robot is built, not with a configuration
    from twin_cosim.twin.model import Ur10eDescription

MPC_RATES = (125.0, 250.0, 500.0)
# The realistic twin the tuner's high fidelity and deploy's dry run use by default:
# joint friction (UR-compensated) and a 4 ms actuation delay, on the built FMU.
REALISTIC_TWIN = TwinConfig(friction=FrictionParams(), delay=0.004)


def realistic_twin() -> tuple[str, TwinConfig]:
    """The realistic twin's plant and twin (tune's fidelities, deploy's dry run,
    robustness's nominal twin): the built FMU (``twin-cosim fmu build``), else Pinocchio,
    whose dynamics it equals (tests/test_plants_agree.py), with ``REALISTIC_TWIN``."""
    from twin_cosim.twin.fmu.locations import DEFAULT_OUTPUT

    plant = str(DEFAULT_OUTPUT) if DEFAULT_OUTPUT.is_file() else "pinocchio"
    return plant, REALISTIC_TWIN


# The master's base step and the feedback's rate: the robot's control period (500 Hz).
BASE_STEP = CONTROL_PERIOD
FEEDBACK_RATE = 1.0 / CONTROL_PERIOD
MAX_MPC_LATENCY = 0.1  # s: a plan older than this is not a controller any more


@dataclass(frozen=True)
class RunConfig:
    plant: str = "pinocchio"
    task: Task = field(default_factory=Task)
    # Simulated time [s]; None: the whole task (= its duration).
    stop_time: float | None = None
    mpc_rate: float = 250.0
    plan_mode: str = "interpolate"
    params: MpcParams = field(default_factory=MpcParams)
    mpc: MpcConfig = field(default_factory=MpcConfig)
    plant_step: float = 0.001
    integrator: str | None = None  # None: the plant's default
    start_values: tuple[tuple[str, float], ...] = ()
    payload_mass: float = 0.0
    twin: TwinConfig = field(default_factory=TwinConfig)
    seed: int = 0
    # The MPC's computation latency [s]: its plan acts from t + mpc_latency (run's
    # --mpc-latency; ``measure_mpc_latency`` gives this machine's).
    mpc_latency: float = 0.0

    @property
    def end_time(self) -> float:
        """Where the run stops: ``stop_time``, else the task's whole ``duration``."""
        return self.stop_time if self.stop_time is not None else self.task.duration

    def with_fields(self, **changes: object) -> RunConfig:
        """This configuration with fields changed by their names in files and in the
        task flags: a task's (``TASK_FIELDS``: trajectory, size, center, ...) change
        ``task``, the others this configuration's own."""
        task = {k: changes.pop(k) for k in TASK_FIELDS if k in changes}
        return replace(self, task=Task.from_dict({**asdict(self.task), **task}), **changes)

    def robot_description(self) -> Ur10eDescription:
        """The robot the plant simulates and the controller's model carries: the
        published UR10e with the payload and the twin file's payload and armature."""
        from twin_cosim.twin.model import Ur10eDescription

        return self.twin.robot_description(Ur10eDescription(payload_mass=self.payload_mass))

    def to_dict(self) -> dict:
        """One flat table: the task's fields at the top level, in the order files have
        always had (plant, trajectory, size, center, duration, stop_time, plane, ...)."""
        d = asdict(self)
        task = self.task.to_dict()
        head = {"plant": d.pop("plant"), **{k: task.pop(k) for k in TASK_FIELDS[:4]}}
        head["stop_time"] = d.pop("stop_time")
        del d["task"]
        d = {**head, **task, **d}
        d["params"] = self.params.to_dict()
        d["start_values"] = dict(self.start_values)
        d["twin"] = self.twin.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> RunConfig:
        """Inverse of ``to_dict`` (a run's config.json, a study's study.json); absent
        fields take the defaults."""
        d = dict(d)
        task = Task.from_dict({k: d.pop(k) for k in TASK_FIELDS if k in d})
        if "params" in d:
            d["params"] = MpcParams.from_dict(d["params"])
        if "mpc" in d:
            d["mpc"] = MpcConfig(**d["mpc"])
        if "start_values" in d:
            d["start_values"] = tuple(d["start_values"].items())
        if "twin" in d:
            d["twin"] = TwinConfig.from_dict(d["twin"])
        return cls(task=task, **d)


def describe_task(t: RunConfig) -> str:
    """The task in one line (deploy's gate and prompt, robustness's record): the path,
    where, its timing, the MPC's rate and settings, and the payload."""
    load = f", payload {t.payload_mass:g} kg" if t.payload_mass else ""
    stop = f", stop at {t.stop_time:g} s" if t.stop_time is not None else ""
    m = t.mpc
    return (
        f"{t.task.describe()}{stop}, MPC {t.mpc_rate:g} Hz ({t.plan_mode}; {m.horizon} nodes "
        f"x {1e3 * m.dt:g} ms, at most {m.max_iter} iterations, th_stop {m.th_stop:g}){load}"
    )


def validate(config: RunConfig) -> Trajectory:
    """Check everything a run needs; raise InputError with a one-line reason."""
    try:
        return _validate(config)
    except InputError:
        raise
    except ValueError as e:  # the checks of trajectories, plants, time base
        raise InputError(str(e)) from None


_NUMBERS = ("mpc_rate", "plant_step", "payload_mass", "mpc_latency")
_NAMES = ("plant", "plan_mode")
MAX_HORIZON = 1000  # nodes; the paper's is 20: more is a typo that would exhaust memory
MAX_ITERATIONS = 1000


def _check_types(config: RunConfig) -> None:
    """Every field of the type it needs: a config read back from a file (a study's
    study.json, a parameter file's provenance) is untrusted, and a string where a number
    belongs would otherwise fail deep in a library (a TypeError, or Crocoddyl crashing
    the process on a horizon of 0)."""
    if not isinstance(config.task, Task):  # its own fields: Task.trajectory_of checks them
        raise ValueError(f"task must be a Task, got {config.task!r}")
    for name in _NUMBERS:
        value = getattr(config, name)
        if not (is_number(value) and math.isfinite(value)):
            raise ValueError(f"{name} must be a number, got {value!r}")
    for name in _NAMES:
        if not isinstance(getattr(config, name), str):
            raise ValueError(f"{name} must be a name, got {getattr(config, name)!r}")
    if config.integrator is not None and not isinstance(config.integrator, str):
        raise ValueError(f"integrator must be a name, got {config.integrator!r}")
    if config.stop_time is not None and not (
        is_number(config.stop_time) and math.isfinite(config.stop_time)
    ):
        raise ValueError(f"stop_time must be a number of seconds, got {config.stop_time!r}")
    if isinstance(config.seed, bool) or not isinstance(config.seed, int) or config.seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {config.seed!r}")
    if config.payload_mass < 0:
        raise ValueError(f"payload_mass must be >= 0 kg, got {config.payload_mass!r}")
    mpc = config.mpc
    if not isinstance(mpc, MpcConfig):
        raise ValueError(f"mpc must be the MPC's settings, got {mpc!r}")
    for name, top in (("horizon", MAX_HORIZON), ("max_iter", MAX_ITERATIONS)):
        value = getattr(mpc, name)
        if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= top:
            raise ValueError(f"mpc {name} must be an integer in [1, {top}], got {value!r}")
    threads = mpc.nthreads
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise InputError(
            f"nthreads (the MPC's threads) must be an integer >= 1, got {threads!r}",
            names=("nthreads",),
        )
    if not (is_number(mpc.dt) and math.isfinite(mpc.dt) and 0.0 < mpc.dt <= 1.0):
        raise ValueError(f"mpc dt must be in (0, 1] s, got {mpc.dt!r}")
    if not (is_number(mpc.th_stop) and math.isfinite(mpc.th_stop) and mpc.th_stop >= 0.0):
        raise ValueError(f"mpc th_stop must be a number >= 0, got {mpc.th_stop!r}")


def _validate(config: RunConfig) -> Trajectory:
    from twin_cosim.controller.feedback import PLAN_MODES
    from twin_cosim.twin.integrators import find_integrator

    _check_types(config)
    if config.plan_mode not in PLAN_MODES:
        raise ValueError(f"unknown plan mode {config.plan_mode!r}; choose one of {PLAN_MODES}")
    if config.integrator is not None:
        kind = config.plant if config.plant in ("pinocchio", "exudyn") else "fmu"
        find_integrator(config.integrator, kind)
    if config.mpc_rate not in MPC_RATES:
        raise ValueError(
            f"MPC rate {config.mpc_rate:g} Hz is not supported; choose 125, 250 or 500"
        )
    check_plant_spec(config.plant)
    traj = config.task.trajectory_of()
    period_steps(config.mpc_rate, to_ns(BASE_STEP))
    if config.payload_mass and config.twin.payload is not None:
        raise InputError(
            "the payload is given twice: by --payload and by the twin file's [payload]; "
            "give it once"
        )
    if config.stop_time is not None and not (0.0 < config.stop_time < MAX_STOP_TIME):
        raise ValueError(
            f"stop time must be > 0 and < {MAX_STOP_TIME:g} s, got {config.stop_time:g}"
        )
    if not (math.isfinite(config.mpc_latency) and 0.0 <= config.mpc_latency <= MAX_MPC_LATENCY):
        raise ValueError(
            f"MPC latency must be between 0 and {MAX_MPC_LATENCY:g} s, got {config.mpc_latency}"
        )
    if not (0.0 < config.plant_step <= BASE_STEP):
        raise ValueError(f"plant step must be in (0, {BASE_STEP}] s, got {config.plant_step}")
    return traj
