"""The controller's parameters: the 12 tuned values of the paper and the fixed ones.

The same file format is read by ``twin-cosim run --params``, written by the tuner and
read by deploy. TOML, YAML or JSON, flat keys, any subset (missing keys keep their
defaults); every value a number (YAML reads ``1e5`` as one too), never a string or a
boolean::

    w_pos = 1e5        # running and terminal position weight (w_pos_N = w_pos)
    w_rot = 1e-4
    w_tau = 1e-2
    w_v = 1e-3
    Kp = 1.0           # joint position gain [N m / rad]
    Kd = 1.0           # joint velocity gain [N m s / rad]
    Kp_c = [1.0, 1.0, 1.0]   # task-space position gains [N / m]
    Kd_c = [1.0, 1.0, 1.0]   # task-space velocity gains [N s / m]
    w_lim_tau = 10.0   # fixed: torque-limit barrier
    w_lim_x = 10.0     # fixed: state-limit barrier

The ranges every value is checked against (``check_value``), one error line naming
the key, the value and the range: every value finite and >= 0; ``w_pos`` > 0 (with
no position weight the MPC tracks nothing: 67 mm on the hexagon's first 0.2 s); the
six cost weights at most ``MAX_WEIGHT`` = 1e20. Crocoddyl's FDDP (3.2.1, this MPC's
horizon and stopping threshold) stops iterating beyond that scale: measured on the
hexagon's first 0.2 s, w_pos 1e30 still iterates (and diverges), 1e35 and above make
0 iterations per call and a run that reads "ok" with the MPC doing nothing; w_rot and
w_v iterate at 1e30 and not at 1e40, w_lim_x makes 0.14 at 1e40, w_tau 1e60 hits the
10-iteration cap every call, and w_rot or w_tau at 1e308 make no run at all. 1e20
leaves ten orders of magnitude to the first of these, and fourteen above the search
space's largest bound (w_pos 1e6). The gains have no upper bound: a large gain
saturates the torque and the run diverges (exit 3), a result rather than a solver
that stopped working.

A file the tuner wrote (``STUDY/best_params.toml``) has one table more, ``[provenance]``:
where the values come from (the study, the trial, the twin it ran on, the task, its
metrics; ``controller.provenance`` lists the keys and checks them before a deploy). The
readers accept it beside the parameter keys and refuse any other unknown key;
``load_params_with_provenance`` returns it. TOML has no null: a provenance value that is
None is left out of the file (in every format, so that they read back alike), and an
absent key reads as "not recorded".
"""

from __future__ import annotations

import json
import math
import numbers
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np

from twin_cosim.twin.config_files import describe, is_number, read_mapping_text, toml_dumps
from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.outputs import write_atomic

TUNED_KEYS = ("w_pos", "w_rot", "w_tau", "w_v", "Kp", "Kd", "Kp_c", "Kd_c")
FIXED_KEYS = ("w_lim_tau", "w_lim_x")
VECTOR_KEYS = ("Kp_c", "Kd_c")
PROVENANCE = "provenance"  # the one table a params file may hold beside the values
# The cost weights' upper end: FDDP stops iterating from about 1e30-1e35 (module doc).
MAX_WEIGHT = 1e20
WEIGHT_KEYS = ("w_pos", "w_rot", "w_tau", "w_v", "w_lim_tau", "w_lim_x")
POSITIVE_KEYS = frozenset({"w_pos"})  # zero is no task at all


class ParamsError(InputError):
    """A parameter file or value that cannot be used (bad input: exit code 2)."""


@dataclass(frozen=True)
class MpcParams:
    w_pos: float = 1e5
    w_rot: float = 1e-4
    w_tau: float = 1e-2
    w_v: float = 1e-3
    Kp: float = 1.0
    Kd: float = 1.0
    Kp_c: tuple[float, float, float] = (1.0, 1.0, 1.0)
    Kd_c: tuple[float, float, float] = (1.0, 1.0, 1.0)
    w_lim_tau: float = 10.0
    w_lim_x: float = 10.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in VECTOR_KEYS:
                if not isinstance(value, (list, tuple, np.ndarray)) or len(value) != 3:
                    raise ParamsError(
                        f"{f.name} must be a list of 3 numbers, got {describe(value)}; "
                        f"write e.g. {f.name} = [1.0, 1.0, 1.0]"
                    )
                example = f"{f.name} = [1.0, 1.0, 1.0]"
                vals = tuple(_number(f"{f.name}[{i}]", x, example) for i, x in enumerate(value))
                object.__setattr__(self, f.name, vals)
            else:
                example = f"{f.name} = {f.default:g}"
                x = _number(f.name, value, example)
                check_value(f.name, x, example)
                object.__setattr__(self, f.name, x)

    def theta(self) -> np.ndarray:
        """The paper's 12-vector [w_pos, w_rot, w_tau, w_v, Kp, Kd, Kp_c(3), Kd_c(3)]."""
        return np.array(
            [self.w_pos, self.w_rot, self.w_tau, self.w_v, self.Kp, self.Kd, *self.Kp_c, *self.Kd_c]
        )

    @classmethod
    def from_theta(cls, theta: np.ndarray, base: MpcParams | None = None) -> MpcParams:
        t = [float(x) for x in theta]
        if len(t) != 12:
            raise ParamsError(f"theta must have 12 values, got {len(t)}")
        return replace(
            base or cls(),
            w_pos=t[0],
            w_rot=t[1],
            w_tau=t[2],
            w_v=t[3],
            Kp=t[4],
            Kd=t[5],
            Kp_c=tuple(t[6:9]),
            Kd_c=tuple(t[9:12]),
        )

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in VECTOR_KEYS:
            d[k] = list(d[k])
        return d

    @classmethod
    def from_dict(cls, data: dict, source: str = "parameters") -> MpcParams:
        known = {f.name for f in fields(cls)}
        # str(): a YAML file may have keys that are numbers, which do not sort with str.
        unknown = sorted(str(k) for k in set(data) - known)
        if unknown:
            raise ParamsError(
                f"{source}: unknown key {unknown[0]!r}; known keys: {', '.join(sorted(known))}"
            )
        try:
            return cls(**data)
        except ParamsError as e:
            raise ParamsError(f"{source}: {e}") from None

    def save(self, path: str | Path, provenance: dict | None = None) -> None:
        """Write as TOML (or YAML for .yaml/.yml, JSON for .json); ``provenance``, if
        given, as the ``[provenance]`` table after the values. The values read back
        equal; the provenance reads back as ``portable(provenance)`` (equal to it when
        it holds no None and only plain types)."""
        path = Path(path)
        d = self.to_dict()
        prov = None if provenance is None else portable(provenance)
        if path.suffix in (".yaml", ".yml"):
            import yaml

            text = yaml.safe_dump(
                d if prov is None else {**d, PROVENANCE: prov}, sort_keys=False, allow_unicode=True
            )
        elif path.suffix == ".json":
            text = json.dumps(d if prov is None else {**d, PROVENANCE: prov}, indent=2) + "\n"
        else:
            text = "# twin-cosim controller parameters (SI units)\n" + toml_dumps(d)
            if prov is not None:
                text += "\n# where these values come from (twin-cosim tune)\n"
                text += toml_dumps({PROVENANCE: prov})
        write_atomic(path, text, "params file")


def portable(provenance: dict, where: str = PROVENANCE) -> dict:
    """The provenance as every file format holds it: None values left out (TOML has no
    null), tuples as lists, NumPy scalars as Python numbers, keys as strings. Raises
    ParamsError for what no format holds (None in a list, an object)."""
    if not isinstance(provenance, dict):
        raise ParamsError(f"{where} must be a table (a dict), got {describe(provenance)}")
    return {str(k): _portable(v, f"{where}.{k}") for k, v in provenance.items() if v is not None}


def _portable(value: object, where: str) -> object:
    if isinstance(value, dict):
        return portable(value, where)
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_portable(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return float(value)
    if isinstance(value, str):
        return value
    raise ParamsError(f"{where}: {describe(value)} cannot be written to a params file")


def _number(name: str, value: object, example: str) -> float:
    """``value`` as a finite float >= 0; ``example`` shows how to write it."""
    # Booleans are ints to Python and numeric strings convert with float(): both are
    # refused rather than guessed, with the spelling that works.
    if not is_number(value):
        raise ParamsError(
            f"{name} must be a number, got {describe(value)}; write e.g. {example} (no quotes)"
        )
    x = float(value)
    if not math.isfinite(x) or x < 0.0:
        raise ParamsError(f"{name} must be finite and >= 0, got {value!r}")
    return x


def value_range(name: str) -> str:
    """The range a parameter's value must lie in, as the error line says it."""
    low = "(0" if name in POSITIVE_KEYS else "[0"
    high = f"{MAX_WEIGHT:g}]" if name in WEIGHT_KEYS else "inf)"
    return f"{low}, {high}"


def check_value(name: str, x: float, example: str) -> None:
    """ParamsError naming the key, the value and its range (the module's ranges) for a
    finite number >= 0 that lies outside it."""
    too_large = name in WEIGHT_KEYS and x > MAX_WEIGHT
    if too_large or (name in POSITIVE_KEYS and x <= 0.0):
        why = (
            "beyond it Crocoddyl's FDDP stops iterating"
            if too_large
            else "without it the MPC tracks nothing"
        )
        raise ParamsError(
            f"{name} = {x:g} is outside its range {value_range(name)} ({why}); write e.g. {example}"
        )


def load_params(path: str | Path) -> MpcParams:
    """Read a parameter file (TOML, YAML or JSON by extension); a ``[provenance]`` table
    in it is accepted and not read (``load_params_with_provenance`` returns it)."""
    return load_params_with_provenance(path)[0]


PARAMS_FILES = ("best_params.toml", "params.toml")  # what a study / a run folder holds


def check_params_path(path: str | Path) -> None:
    """ParamsError for a folder given as the parameter file, naming the file to give
    (a study's ``best_params.toml``, a run's ``params.toml``, when the folder has one)."""
    path = Path(path)
    if path.is_dir():
        inside = [path / n for n in PARAMS_FILES if (path / n).is_file()]
        fix = (
            f"give the file in it: --params {inside[0]}"
            if inside
            else "give a parameter file (TOML, YAML or JSON), e.g. STUDY/best_params.toml "
            "or RUN/params.toml"
        )
        raise ParamsError(f"params file {str(path)!r} is a folder; {fix}")


def load_params_with_provenance(path: str | Path) -> tuple[MpcParams, dict | None]:
    """(the parameters, the ``[provenance]`` table or None) of a parameter file."""
    return read_params_file(path)[:2]


def read_params_file(path: str | Path) -> tuple[MpcParams, dict | None, str]:
    """``load_params_with_provenance``'s two and the file's text, from one read."""
    check_params_path(path)
    source = f"params file {str(path)!r}"
    try:
        data, text = read_mapping_text(path, "params file")
    except InputError as e:
        raise ParamsError(str(e)) from None
    has_provenance = PROVENANCE in data
    provenance = data.pop(PROVENANCE, None)
    if has_provenance and not isinstance(provenance, dict):
        raise ParamsError(
            f"{source}: provenance must be a table ([provenance] with keys, as the tuner "
            f"writes it), got {describe(provenance)}"
        )
    return MpcParams.from_dict(data, source=source), provenance, text
