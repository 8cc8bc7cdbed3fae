import numpy as np
import pytest

from twin.model import Ur10eDescription

# The tool-down start pose of the default hexagon (IK of its first vertex).
Q_START = np.array([-0.0070411, -1.66363038, 2.06674712, -1.97391307, -1.57079633, -0.0070411])


@pytest.fixture(scope="session")
def robot():
    return Ur10eDescription().build()


@pytest.fixture(scope="session")
def fmu_path(tmp_path_factory):
    """The product FMU, built once per session from the sources."""
    from twin.fmu_build import build_fmu

    return build_fmu(tmp_path_factory.mktemp("fmu") / "ur10e.fmu")
