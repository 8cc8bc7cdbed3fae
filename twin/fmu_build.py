"""Build the UR10e plant as a native FMI 2.0 Co-Simulation FMU (C, no Python inside).

The work is split along its seams in ``twin.fmu`` (variables, code generation, XML, gcc,
packing, loading untrusted binaries, inspection); this module keeps the names importers
use. The command that builds the default FMU (``twin.fmu.locations``: ``fmus/ur10e.fmu``
in a checkout, the user cache otherwise) is ``twin-cosim fmu build``.

The C sources in ``fmus/src`` hold the algorithms (ABA, RNEA, CRBA, the integrators,
friction, delay, noise, the FMI functions); every number comes from two generated
headers: ``ur10e_model.h`` (from ``RobotModel.kinematic_tree()``) and
``ur10e_variables.h`` (from ``fmu_variables()``, which also writes
``modelDescription.xml``). ``build_fmu`` compiles them into ``binaries/linux64/ur10e.so``
and zips it with ``modelDescription.xml`` (with ``<SourceFiles>``, so ``fmpy compile``
can rebuild it elsewhere) and ``sources/``.
"""

from __future__ import annotations

from twin_cosim.twin.fmu import FmuBuildError
from twin_cosim.twin.fmu.codegen import model_header, variables_header
from twin_cosim.twin.fmu.inspection import fmu_info, validate_fmu
from twin_cosim.twin.fmu.locations import (
    BINARY_PLATFORM,
    C_HEADERS,
    C_SOURCES,
    DEFAULT_OUTPUT,
    GENERATED_HEADERS,
    MODEL_IDENTIFIER,
    SRC_DIR,
)
from twin_cosim.twin.fmu.model_description import model_description
from twin_cosim.twin.fmu.pack import build_fmu
from twin_cosim.twin.fmu.variables import NJ, UNITS, Variable, fmu_variables

__all__ = [
    "BINARY_PLATFORM",
    "C_HEADERS",
    "C_SOURCES",
    "DEFAULT_OUTPUT",
    "GENERATED_HEADERS",
    "MODEL_IDENTIFIER",
    "NJ",
    "SRC_DIR",
    "UNITS",
    "FmuBuildError",
    "Variable",
    "build_fmu",
    "fmu_info",
    "fmu_variables",
    "model_description",
    "model_header",
    "validate_fmu",
    "variables_header",
]
