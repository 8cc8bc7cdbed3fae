"""The UR10e plant as a native FMI 2.0 Co-Simulation FMU: build it, check it, inspect it.

One module per seam (nothing is imported here, so that ``twin.plants.fmu_plant`` can use
``twin.fmu.binary`` without pulling in the build's Pinocchio model):

* ``locations``: where the C sources are and where the FMU goes by default;
* ``variables``: the table of the FMU's variables (value references, kinds, starts);
* ``codegen``: the two generated C headers (the robot's numbers, the variables);
* ``model_description``: ``modelDescription.xml``;
* ``compiler``: gcc, with FMI headers from fmpy;
* ``pack``: ``build_fmu``, generate + compile + zip, written whole or not at all;
* ``binary``: loading an untrusted FMU binary without risking this process;
* ``inspection``: ``validate_fmu`` and ``fmu_info``.

``twin.fmu_build`` re-exports the public names of all of them.
"""


class FmuBuildError(RuntimeError):
    """The FMU could not be built (no compiler, unsupported model, compile error)."""
