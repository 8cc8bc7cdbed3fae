"""What one closed-loop run is given (``RunConfig``), and the check of it.

``validate`` raises ``InputError`` (one line, exit 2) for anything a run cannot use; it
runs before anything is built or written.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from controller.mpc import MpcConfig
from controller.params import MpcParams
from controller.trajectories import DEFAULT_CENTER, Trajectory, make_trajectory
from twin.friction import FrictionParams
from twin.model import Ur10eDescription
from twin.outcome import InputError
from twin.plants.factory import check_plant_spec
from twin.timebase import period_steps, to_ns
from twin.twin_config import TwinConfig

MPC_RATES = (125.0, 250.0, 500.0)
# The realistic twin the tuner's high fidelity and deploy's dry run use by default:
# joint friction (UR-compensated) and a 4 ms actuation delay, on the built FMU.
REALISTIC_TWIN = TwinConfig(friction=FrictionParams(), delay=0.004)
FEEDBACK_RATE = 500.0
BASE_STEP = 0.002
MAX_MPC_LATENCY = 0.1  # s: a plan older than this is not a controller any more


@dataclass(frozen=True)
class RunConfig:
    plant: str = "pinocchio"
    trajectory: str = "hexagon"
    size: float = 0.10
    center: tuple[float, float, float] = DEFAULT_CENTER
    duration: float = 30.0
    # Simulated time [s]; None: the whole trajectory (= duration).
    stop_time: float | None = None
    plane: str = "xy"
    tilt_deg: float = 0.0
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

    def robot_description(self) -> Ur10eDescription:
        """The robot the plant simulates and the controller's model carries: the
        published UR10e with the payload and the twin file's payload and armature."""
        return self.twin.robot_description(Ur10eDescription(payload_mass=self.payload_mass))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["params"] = self.params.to_dict()
        d["center"] = list(self.center)
        d["start_values"] = dict(self.start_values)
        d["twin"] = self.twin.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> RunConfig:
        """Inverse of ``to_dict`` (for resuming a study from its study.json)."""
        d = dict(d)
        if "params" in d:
            d["params"] = MpcParams.from_dict(d["params"])
        if "mpc" in d:
            d["mpc"] = MpcConfig(**d["mpc"])
        if "center" in d:
            d["center"] = tuple(d["center"])
        if "start_values" in d:
            d["start_values"] = tuple(d["start_values"].items())
        if "twin" in d:
            d["twin"] = TwinConfig.from_dict(d["twin"])
        return cls(**d)


def validate(config: RunConfig) -> Trajectory:
    """Check everything a run needs; raise InputError with a one-line reason."""
    try:
        return _validate(config)
    except InputError:
        raise
    except ValueError as e:  # the checks of trajectories, plants, time base
        raise InputError(str(e)) from None


def check_delay_period(delay: float, source: str = "twin") -> None:
    """The delay block holds whole 2 ms control periods; anything else would be rounded.
    ``source`` names where the delay came from (a flag, a twin file) in the error."""
    periods = delay * FEEDBACK_RATE
    if abs(periods - round(periods)) > 1e-9:
        raise InputError(
            f"{source}: delay {delay:g} s is not a whole number of "
            f"{1e3 / FEEDBACK_RATE:g} ms control periods; e.g. 0.004"
        )


def _validate(config: RunConfig) -> Trajectory:
    if config.mpc_rate not in MPC_RATES:
        raise ValueError(
            f"MPC rate {config.mpc_rate:g} Hz is not supported; choose 125, 250 or 500"
        )
    check_plant_spec(config.plant)
    traj = make_trajectory(
        config.trajectory,
        config.size,
        config.center,
        config.duration,
        config.plane,
        config.tilt_deg,
    )
    period_steps(config.mpc_rate, to_ns(BASE_STEP))
    check_delay_period(config.twin.delay)
    if config.payload_mass and config.twin.payload is not None:
        raise InputError(
            "the payload is given twice: by --payload and by the twin file's [payload]; "
            "give it once"
        )
    if config.stop_time is not None and not (0.0 < config.stop_time < 1e6):
        raise ValueError(f"stop time must be > 0 s, got {config.stop_time}")
    if not (math.isfinite(config.mpc_latency) and 0.0 <= config.mpc_latency <= MAX_MPC_LATENCY):
        raise ValueError(
            f"MPC latency must be between 0 and {MAX_MPC_LATENCY:g} s, got {config.mpc_latency}"
        )
    threads = config.mpc.nthreads
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"--mpc-threads must be an integer >= 1, got {threads!r}")
    if not (0.0 < config.plant_step <= BASE_STEP):
        raise ValueError(f"plant step must be in (0, {BASE_STEP}] s, got {config.plant_step}")
    return traj
