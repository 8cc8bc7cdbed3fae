"""``build_fmu``: generate the headers, compile, zip, and write the FMU whole.

The output path is checked before any work (a folder, a read-only place, a name too
long, a name without ``.fmu``, which ``--plant`` would not take for an FMU: one-line
``InputError``); the archive is built in memory and written through a
temporary file renamed into place, so a failure leaves neither a partial FMU nor a
temporary file. The compile folder is a ``TemporaryDirectory``: removed on every path.
"""

from __future__ import annotations

import hashlib
import io
import tempfile
import uuid
import zipfile
from dataclasses import replace
from pathlib import Path

from twin_cosim.twin.fmu import FmuBuildError
from twin_cosim.twin.fmu.codegen import model_header, variables_header
from twin_cosim.twin.fmu.compiler import compile_binary
from twin_cosim.twin.fmu.locations import (
    BINARY_PLATFORM,
    DEFAULT_OUTPUT,
    MODEL_IDENTIFIER,
    read_sources,
)
from twin_cosim.twin.fmu.model_description import model_description
from twin_cosim.twin.fmu.variables import fmu_variables, twin_start_values
from twin_cosim.twin.model import Ur10eDescription
from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.outputs import check_output_file, write_atomic
from twin_cosim.twin.twin_config import TwinConfig

# GUIDs are uuid5 of the generated sources: the same model gives the same GUID.
_GUID_NAMESPACE = uuid.UUID("6f1c2b1e-3c0a-4d55-9a43-0e7f3b2d9c11")


def build_fmu(
    output: str | Path = DEFAULT_OUTPUT,
    description: Ur10eDescription | None = None,
    twin: TwinConfig | None = None,
) -> Path:
    """Generate, compile and pack the FMU; returns its path. ``twin``: a twin file's
    numbers become the FMU's start values (payload, armature, friction on, its own delay
    and noise), so that the FMU is that twin in any FMI tool; twin-cosim's own runs set
    every one of them from the twin they are given."""
    import fmpy

    description = description if description is not None else Ur10eDescription()
    starts: dict = {}
    if twin is not None:
        if description.payload_mass:
            raise ValueError("give the payload once: in the description or in the twin")
        full = twin.robot_description(description)
        # The payload stays a parameter (payload_mass, payload_com), not part of the tree;
        # the kinematics are the tree's (its placements are compiled in).
        description = replace(description, armature=full.armature, dh_deltas=full.dh_deltas)
        starts = twin_start_values(twin, full.build())

    output = check_output_file(output, "FMU file")
    if output.suffix != ".fmu":
        # --plant tells an FMU from a plant name by this suffix: without it the FMU
        # could be built but never run.
        raise InputError(
            f"FMU file {str(output)!r} must end in .fmu (--plant tells an FMU from a plant "
            f"name by it); e.g. {str(output.with_suffix('.fmu'))!r}"
        )
    if fmpy.platform != BINARY_PLATFORM:
        raise FmuBuildError(
            f"building needs {BINARY_PLATFORM} (this is {fmpy.platform}); on other platforms "
            "unpack the sources and use `fmpy compile`"
        )
    robot = description.build()
    variables = fmu_variables(robot, starts)
    sources = read_sources()
    sources["ur10e_model.h"] = model_header(robot)
    digest = hashlib.sha256()
    for text in (variables_header(variables, ""), *sources.values()):
        digest.update(text.encode())
    guid = "{" + str(uuid.uuid5(_GUID_NAMESPACE, digest.hexdigest())) + "}"
    sources["ur10e_variables.h"] = variables_header(variables, guid)
    xml = model_description(
        variables,
        guid,
        f"UR10e arm, payload {description.payload_mass:g} kg, gravity {description.gravity}, "
        f"armature {description.armature}"
        + (f"; start values of twin {twin.to_dict()}" if twin is not None else ""),
    )
    with tempfile.TemporaryDirectory(prefix="ur10e_fmu_") as tmp:
        src = Path(tmp) / "sources"
        src.mkdir()
        for name, text in sources.items():
            (src / name).write_text(text)
        binary = Path(tmp) / f"{MODEL_IDENTIFIER}.so"
        compile_binary(src, binary)
        archive = io.BytesIO()
        with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("modelDescription.xml", xml)
            zf.write(binary, f"binaries/{BINARY_PLATFORM}/{MODEL_IDENTIFIER}.so")
            for name in sorted(sources):
                zf.writestr(f"sources/{name}", sources[name])
    return write_atomic(output, archive.getvalue(), "FMU file")
