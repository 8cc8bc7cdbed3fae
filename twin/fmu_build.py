"""Build the UR10e plant as a native FMI 2.0 Co-Simulation FMU (C, no Python inside).

The C sources in ``fmus/src`` hold the algorithms (ABA, RNEA, CRBA, the integrators,
friction, delay, noise, the FMI functions); every number comes from two headers that
this module generates from one ``RobotModel``:

* ``ur10e_model.h``: joint placements, body masses, centres of mass and inertias, the
  tool0 placement, joint limits and gravity, from ``RobotModel.kinematic_tree()``;
* ``ur10e_variables.h``: the value references, kinds, names and start values of the
  FMU's variables, from the table ``fmu_variables()`` that also writes
  ``modelDescription.xml`` (defaults of friction from ``twin.friction.FrictionParams``).

``build_fmu`` compiles with the machine's gcc into ``binaries/linux64/ur10e.so`` and
zips it with ``modelDescription.xml`` (with ``<SourceFiles>``, so ``fmpy compile`` can
rebuild it elsewhere) and ``sources/``. ``python -m twin.fmu_build`` builds the default
FMU at ``fmus/ur10e.fmu``.
"""

from __future__ import annotations

import argparse
import hashlib
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from twin.friction import FrictionParams
from twin.model import RobotModel, Ur10eDescription

MODEL_IDENTIFIER = "ur10e"
REPO_ROOT = Path(__file__).resolve().parents[1]
SRC_DIR = REPO_ROOT / "fmus" / "src"
DEFAULT_OUTPUT = REPO_ROOT / "fmus" / "ur10e.fmu"
C_SOURCES = ("ur10e_fmu.c", "ur10e_dynamics.c")
C_HEADERS = ("ur10e_dynamics.h",)
GENERATED_HEADERS = ("ur10e_model.h", "ur10e_variables.h")
BINARY_PLATFORM = "linux64"
NJ = 6
_GUID_NAMESPACE = uuid.UUID("6f1c2b1e-3c0a-4d55-9a43-0e7f3b2d9c11")

UNITS = ("rad", "rad/s", "N.m", "N.m.s/rad", "m", "kg", "s")


class FmuBuildError(RuntimeError):
    """The FMU could not be built (no compiler, unsupported model, compile error)."""


@dataclass(frozen=True)
class Variable:
    """One scalar variable of the FMU. ``key`` names the C value-reference define of the
    first element of an array (``UR_VR_<KEY>``)."""

    name: str
    type: str  # "Real" | "Integer" | "Boolean"
    causality: str  # "input" | "output" | "parameter"
    start: float | int | bool | None
    description: str
    unit: str | None = None
    key: str | None = None
    min: float | None = None
    max: float | None = None


def _array(base, n, type_, causality, starts, description, unit=None, mins=None, maxs=None):
    return [
        Variable(
            name=f"{base}[{i + 1}]",
            type=type_,
            causality=causality,
            start=None if starts is None else starts[i],
            description=f"{description}, joint {i + 1}"
            if n == NJ
            else f"{description} ({'xyz'[i]})",
            unit=unit,
            key=base.upper() if i == 0 else None,
            min=None if mins is None else float(mins[i]),
            max=None if maxs is None else float(maxs[i]),
        )
        for i in range(n)
    ]


def _scalar(name, type_, start, description, unit=None, min=None, max=None):
    return [Variable(name, type_, "parameter", start, description, unit, name.upper(), min, max)]


def fmu_variables(robot: RobotModel | None = None) -> list[Variable]:
    """The FMU's variables in value-reference order: Reals, then Integers, then Booleans
    (value reference = position in this list)."""
    robot = robot if robot is not None else Ur10eDescription().build()
    fp = FrictionParams()
    z6 = [0.0] * NJ
    real = (
        _array("tau", NJ, "Real", "input", z6, "commanded torque, gravity excluded", "N.m")
        + _array("q", NJ, "Real", "output", None, "joint position", "rad")
        + _array("v", NJ, "Real", "output", None, "joint velocity", "rad/s")
        + _array(
            "tau_applied", NJ, "Real", "output", None, "command + g(q) at the step start", "N.m"
        )
        + _array("tcp", 3, "Real", "output", None, "tool0 position in base", "m")
        + _scalar("payload_mass", "Real", 0.0, "point-mass payload on tool0", "kg", min=0.0)
        + _array("payload_com", 3, "Real", "parameter", [0.0] * 3, "payload CoM in tool0", "m")
        + _array("viscous", NJ, "Real", "parameter", fp.viscous, "viscous friction", "N.m.s/rad")
        + _array("coulomb", NJ, "Real", "parameter", fp.coulomb, "Coulomb friction", "N.m")
        + _scalar("friction_smoothing", "Real", fp.smoothing, "tanh smoothing velocity", "rad/s")
        + _array("viscous_scale", NJ, "Real", "parameter", fp.viscous_scale, "compensated share")
        + _array("coulomb_scale", NJ, "Real", "parameter", fp.coulomb_scale, "compensated share")
        + _scalar("delay", "Real", 0.0, "input delay", "s", min=0.0)
        + _scalar("noise_q_std", "Real", 2e-5, "std of the noise on q", "rad", min=0.0)
        + _scalar("noise_v_std", "Real", 1e-3, "std of the noise on v", "rad/s", min=0.0)
        + _scalar("internal_step", "Real", 0.001, "internal integration step", "s")
        + _array(
            "q0", NJ, "Real", "parameter", z6, "start position", "rad", robot.q_min, robot.q_max
        )
        + _array("v0", NJ, "Real", "parameter", z6, "start velocity", "rad/s")
    )
    integer = (
        _scalar("seed", "Integer", 0, "seed of the output noise")
        + _scalar(
            "integrator",
            "Integer",
            0,
            "0 semi-implicit Euler, 1 explicit Euler, 2 RK4",
            min=0,
            max=2,
        )
        + _scalar(
            "friction_iterations",
            "Integer",
            50,
            "max Newton iterations of the implicit friction update (1: linearised only)",
            min=1,
            max=1000,
        )
    )
    boolean = (
        _scalar("total_torque_input", "Boolean", False, "tau already includes gravity")
        + _scalar("friction", "Boolean", False, "joint friction on")
        + _scalar("friction_compensation", "Boolean", fp.compensation, "controller compensates")
        + _scalar("noise", "Boolean", False, "Gaussian noise on the q and v outputs")
    )
    return real + integer + boolean


# ---- code generation ---------------------------------------------------------------


def _c(x: float) -> str:
    x = float(x)
    if not np.isfinite(x):
        raise FmuBuildError(f"non-finite number {x} in the model")
    return repr(x)


def _c_array(values) -> str:
    return "{" + ", ".join(_c(v) for v in np.asarray(values, dtype=float).ravel()) + "}"


def _check_model(robot: RobotModel) -> None:
    model = robot.model
    if model.njoints - 1 != NJ or model.nq != NJ or model.nv != NJ:
        raise FmuBuildError(f"the FMU needs a 6-joint serial chain; the model has {model.nq}")
    for j in range(1, model.njoints):
        if model.parents[j] != j - 1:
            raise FmuBuildError(f"joint {model.names[j]} is not in a serial chain")
        if model.joints[j].shortname() != "JointModelRZ":
            raise FmuBuildError(
                f"joint {model.names[j]} is {model.joints[j].shortname()}; "
                "the FMU supports revolute joints about local z only"
            )


def model_header(robot: RobotModel) -> str:
    """ur10e_model.h: the numbers of the robot, from ``RobotModel.kinematic_tree()``."""
    _check_model(robot)
    tree = robot.kinematic_tree()
    tool = robot.tool_placement()
    gravity = np.asarray(robot.model.gravity.linear, dtype=float)

    def rows(key, f):
        return "{\n" + ",\n".join("    " + _c_array(f(r[key])) for r in tree) + "}"

    lines = [
        "/* GENERATED by twin/fmu_build.py from RobotModel.kinematic_tree(): do not edit. */",
        "#ifndef UR10E_MODEL_H",
        "#define UR10E_MODEL_H",
        f"#define UR_MODEL_NJ {NJ}",
        "/* joint names: " + ", ".join(r["name"] for r in tree) + " */",
        "/* joint placement in the parent joint frame: rotation (row-major), translation */",
        "static const double UR_MODEL_PLACEMENT_R[6][9] = "
        + rows("placement", lambda m: m[:3, :3])
        + ";",
        "static const double UR_MODEL_PLACEMENT_P[6][3] = "
        + rows("placement", lambda m: m[:3, 3])
        + ";",
        "/* body mass [kg], centre of mass [m] and inertia about it [kg m^2], joint frame */",
        "static const double UR_MODEL_MASS[6] = " + _c_array([r["mass"] for r in tree]) + ";",
        "static const double UR_MODEL_COM[6][3] = " + rows("com", lambda c: c) + ";",
        "static const double UR_MODEL_INERTIA[6][9] = " + rows("inertia", lambda i: i) + ";",
        "/* armature: reflected rotor inertia [kg m^2], added to the diagonal of M(q) */",
        "static const double UR_MODEL_ARMATURE[6] = "
        + _c_array([r.get("armature", 0.0) for r in tree])
        + ";",
        "/* tool0 in the last joint frame */",
        "static const double UR_MODEL_TOOL_R[9] = " + _c_array(tool[:3, :3]) + ";",
        "static const double UR_MODEL_TOOL_P[3] = " + _c_array(tool[:3, 3]) + ";",
        "static const double UR_MODEL_GRAVITY[3] = " + _c_array(gravity) + ";",
        "/* limits: position [rad], velocity [rad/s], effort [N m] */",
        "static const double UR_MODEL_Q_MIN[6] = " + _c_array(robot.q_min) + ";",
        "static const double UR_MODEL_Q_MAX[6] = " + _c_array(robot.q_max) + ";",
        "static const double UR_MODEL_V_MAX[6] = " + _c_array(robot.v_max) + ";",
        "static const double UR_MODEL_TAU_MAX[6] = " + _c_array(robot.tau_max) + ";",
        "#endif",
        "",
    ]
    return "\n".join(lines)


def _start_c(v: Variable) -> str:
    if v.type == "Real":
        return _c(0.0 if v.start is None else v.start)
    return str(int(v.start or 0))


def variables_header(variables: list[Variable], guid: str) -> str:
    """ur10e_variables.h: value references, kinds, names and start values."""
    real = [v for v in variables if v.type == "Real"]
    ints = [v for v in variables if v.type == "Integer"]
    bools = [v for v in variables if v.type == "Boolean"]
    if variables != real + ints + bools:
        raise FmuBuildError("variables must be ordered Real, Integer, Boolean")
    kind = {"input": "UR_KIND_INPUT", "output": "UR_KIND_OUTPUT", "parameter": "UR_KIND_PARAMETER"}
    lines = [
        "/* GENERATED by twin/fmu_build.py from fmu_variables(): do not edit. */",
        "#ifndef UR10E_VARIABLES_H",
        "#define UR10E_VARIABLES_H",
        f'#define UR_GUID "{guid}"',
        f"#define UR_NREAL {len(real)}",
        f"#define UR_NINT {len(ints)}",
        f"#define UR_NBOOL {len(bools)}",
        f"#define UR_VR_INT0 {len(real)}",
        f"#define UR_VR_BOOL0 {len(real) + len(ints)}",
        "#define UR_KIND_INPUT 0",
        "#define UR_KIND_OUTPUT 1",
        "#define UR_KIND_PARAMETER 2",
    ]
    for vr, v in enumerate(variables):
        if v.key:
            lines.append(f"#define UR_VR_{v.key} {vr} /* {v.name} */")
    lines.append(
        "static const unsigned char UR_REAL_KIND[UR_NREAL] = {"
        + ", ".join(kind[v.causality] for v in real)
        + "};"
    )
    for label, group, ctype in (
        ("REAL", real, "double"),
        ("INT", ints, "int"),
        ("BOOL", bools, "int"),
    ):
        lines.append(
            f"static const {ctype} UR_{label}_START[UR_N{label}] = {{"
            + ", ".join(_start_c(v) for v in group)
            + "};"
        )
        lines.append(
            f"static const char *const UR_{label}_NAME[UR_N{label}] = {{"
            + ", ".join(f'"{v.name}"' for v in group)
            + "};"
        )
    lines += ["#endif", ""]
    return "\n".join(lines)


def _xml_value(type_: str, value: float | int | bool) -> str:
    if type_ == "Boolean":
        return "true" if value else "false"
    if type_ == "Integer":
        return str(int(value))
    return repr(float(value))


def model_description(variables: list[Variable], guid: str, description: str = "") -> str:
    """modelDescription.xml for FMI 2.0 Co-Simulation."""
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<fmiModelDescription",
        '  fmiVersion="2.0"',
        f'  modelName="{MODEL_IDENTIFIER}"',
        f'  guid="{guid}"',
        f"  description={quoteattr(description)}",
        '  generationTool="twin-cosim twin/fmu_build.py"',
        '  variableNamingConvention="structured"',
        '  numberOfEventIndicators="0">',
        f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}"',
        '    canHandleVariableCommunicationStepSize="true"',
        '    canGetAndSetFMUstate="true"',
        '    canSerializeFMUstate="true"',
        '    canInterpolateInputs="false"',
        '    providesDirectionalDerivative="false">',
        "    <SourceFiles>",
        *[f'      <File name="{s}"/>' for s in C_SOURCES],
        "    </SourceFiles>",
        "  </CoSimulation>",
        "  <UnitDefinitions>",
        *[f'    <Unit name="{u}"/>' for u in UNITS],
        "  </UnitDefinitions>",
        "  <LogCategories>",
        '    <Category name="logStatusWarning"/>',
        '    <Category name="logStatusError"/>',
        '    <Category name="logAll"/>',
        "  </LogCategories>",
        '  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.002"/>',
        "  <ModelVariables>",
    ]
    outputs = []
    for vr, v in enumerate(variables):
        index = vr + 1
        attrs = [
            f'name="{v.name}"',
            f'valueReference="{vr}"',
            f"description={quoteattr(v.description)}",
        ]
        attrs.append(f'causality="{v.causality}"')
        if v.causality == "parameter":
            attrs.append('variability="fixed"')
        elif v.type == "Real":
            attrs.append('variability="continuous"')
        else:
            attrs.append('variability="discrete"')
        if v.causality == "output":
            attrs.append('initial="calculated"')
            outputs.append(index)
        elif v.causality == "parameter":
            attrs.append('initial="exact"')
        type_attrs = []
        if v.unit:
            type_attrs.append(f'unit="{v.unit}"')
        if v.min is not None:
            type_attrs.append(f'min="{_xml_value(v.type, v.min)}"')
        if v.max is not None:
            type_attrs.append(f'max="{_xml_value(v.type, v.max)}"')
        if v.start is not None and v.causality != "output":
            type_attrs.append(f'start="{_xml_value(v.type, v.start)}"')
        out.append(f"    <ScalarVariable {' '.join(attrs)}>")
        out.append(f"      <{v.type} {' '.join(type_attrs)}/>".replace(" />", "/>"))
        out.append("    </ScalarVariable>")
    out += [
        "  </ModelVariables>",
        "  <ModelStructure>",
        "    <Outputs>",
        # No direct feedthrough: outputs change only in doStep.
        *[f'      <Unknown index="{i}" dependencies=""/>' for i in outputs],
        "    </Outputs>",
        "    <InitialUnknowns>",
        *[f'      <Unknown index="{i}"/>' for i in outputs],
        "    </InitialUnknowns>",
        "  </ModelStructure>",
        "</fmiModelDescription>",
        "",
    ]
    return "\n".join(out)


# ---- build -----------------------------------------------------------------------------


def _fmi_headers_dir() -> Path:
    import fmpy

    d = Path(fmpy.__file__).parent / "c-code"
    if not (d / "fmi2Functions.h").is_file():
        raise FmuBuildError(f"fmpy's FMI headers are missing: no {d / 'fmi2Functions.h'}")
    return d


def _compiler() -> str:
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise FmuBuildError("no C compiler: install gcc (apt-get install gcc)")
    return cc


def build_fmu(
    output: str | Path = DEFAULT_OUTPUT, description: Ur10eDescription | None = None
) -> Path:
    """Generate, compile and pack the FMU; returns its path."""
    import fmpy

    if fmpy.platform != BINARY_PLATFORM:
        raise FmuBuildError(
            f"building needs {BINARY_PLATFORM} (this is {fmpy.platform}); on other platforms "
            "unpack the sources and use `fmpy compile`"
        )
    description = description if description is not None else Ur10eDescription()
    robot = description.build()
    variables = fmu_variables(robot)
    model_h = model_header(robot)
    sources = {name: (SRC_DIR / name).read_text() for name in C_SOURCES + C_HEADERS}
    digest = hashlib.sha256()
    for text in (model_h, variables_header(variables, ""), *sources.values()):
        digest.update(text.encode())
    guid = "{" + str(uuid.uuid5(_GUID_NAMESPACE, digest.hexdigest())) + "}"
    variables_h = variables_header(variables, guid)
    xml = model_description(
        variables,
        guid,
        f"UR10e arm, payload {description.payload_mass:g} kg, gravity {description.gravity}, "
        f"armature {description.armature}",
    )
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="ur10e_fmu_") as tmp:
        tmp = Path(tmp)
        src = tmp / "sources"
        src.mkdir()
        for name, text in sources.items():
            (src / name).write_text(text)
        (src / "ur10e_model.h").write_text(model_h)
        (src / "ur10e_variables.h").write_text(variables_h)
        binary = tmp / "binaries" / BINARY_PLATFORM / f"{MODEL_IDENTIFIER}.so"
        binary.parent.mkdir(parents=True)
        cmd = [
            _compiler(),
            "-O2",
            "-fPIC",
            "-shared",
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-ffp-contract=off",
            "-fvisibility=hidden",
            "-I",
            str(src),
            "-I",
            str(_fmi_headers_dir()),
            *[str(src / s) for s in C_SOURCES],
            "-o",
            str(binary),
            "-lm",
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise FmuBuildError(f"compiling the FMU failed:\n{' '.join(cmd)}\n{proc.stderr}")
        if proc.stderr.strip():
            raise FmuBuildError(f"compiler warnings (fix them):\n{proc.stderr}")
        (tmp / "modelDescription.xml").write_text(xml)
        tmp_zip = output.with_name(output.name + ".tmp")
        with zipfile.ZipFile(tmp_zip, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.write(tmp / "modelDescription.xml", "modelDescription.xml")
            zf.write(binary, f"binaries/{BINARY_PLATFORM}/{MODEL_IDENTIFIER}.so")
            for f in sorted(src.iterdir()):
                zf.write(f, f"sources/{f.name}")
        tmp_zip.replace(output)
    return output


def validate_fmu(path: str | Path) -> list[str]:
    """Problems found by fmpy's validation (schema, names, structure, start values), plus
    a missing binary for this platform. Empty when clean."""
    import zipfile

    import fmpy
    from fmpy.validation import validate_fmu as _validate

    path = Path(path)
    if not path.is_file():
        return [f"{path}: no such file"]
    if not zipfile.is_zipfile(path):
        return [f"{path}: not a zip archive (an FMU is a zip file)"]
    problems = list(_validate(str(path)))
    try:
        platforms = fmpy.supported_platforms(str(path))
    except Exception as e:  # not a zip, ...
        return [*problems, f"{path}: {e}"]
    if fmpy.platform not in platforms:
        problems.append(f"{path}: no binary for {fmpy.platform} (has {', '.join(platforms)})")
    return problems


def fmu_info(path: str | Path) -> str:
    """A human-readable summary: fmpy's model info, capabilities and all variables."""
    from fmpy.util import fmu_info as _info

    from twin.plants.fmu_plant import read_fmu_description

    path = Path(path)
    md = read_fmu_description(path)  # one-line FmuError for a missing, broken or unusable file
    lines = [_info(str(path), causalities=["input", "output", "parameter"]).rstrip(), ""]
    cs = md.coSimulation
    if cs is not None:
        lines.append("Co-Simulation")
        for attr in (
            "modelIdentifier",
            "canHandleVariableCommunicationStepSize",
            "canGetAndSetFMUstate",
            "canSerializeFMUstate",
        ):
            lines.append(f"  {attr:40} {getattr(cs, attr, None)}")
    lines.append(f"  GUID {md.guid}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m twin.fmu_build", description=__doc__)
    parser.add_argument("--output", default=str(DEFAULT_OUTPUT), help="FMU file to write")
    args = parser.parse_args(argv)
    path = build_fmu(args.output)
    problems = validate_fmu(path)
    print(f"built {path}" + ("" if not problems else f" with {len(problems)} problem(s):"))
    for p in problems:
        print(f"  {p}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
