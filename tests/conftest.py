import os
import shutil
import signal
import tempfile

import pytest

# A shell without job control starts background commands (`make test &`) with SIGINT
# ignored, and Python then never raises KeyboardInterrupt: the Ctrl-C tests would see a
# run go on. Handled here, the children the tests start get the default back at exec.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

from twin_cosim.twin.model import Ur10eDescription

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def pytest_configure(config):
    """Set up, in the run's first process, what its workers (and the commands the tests
    start) inherit: one JAX compilation cache for the whole run, in a temporary folder,
    not the user's cache (NUTS fits of the same size in different tests compile their
    set-up once); and, under pytest-xdist, each worker's share of the cores for torch's
    and BLAS's threads (two workers of two threads on two cores spin-wait on each other:
    tuning.runtime.torch_threads)."""
    if "PYTEST_XDIST_WORKER" in os.environ:
        return
    workers = config.getoption("numprocesses", None)
    if isinstance(workers, int) and workers > 0:
        share = str(max(1, (os.cpu_count() or 1) // workers))
        for name in THREAD_VARIABLES:
            os.environ.setdefault(name, share)
    if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        folder = tempfile.mkdtemp(prefix="twin-cosim-jax-")
        os.environ["JAX_COMPILATION_CACHE_DIR"] = folder
        config.add_cleanup(lambda: shutil.rmtree(folder, ignore_errors=True))


def pytest_collection_modifyitems(config, items):
    """Tests that bind the robot's own ports (30004, 30001-30003, 29999: ur_rtde knows no
    others; marked ``robot_ports``) run one after another on one worker under
    pytest-xdist (``--dist loadgroup``, `make test`): side by side they would find the
    ports taken and skip."""
    for item in items:
        if item.get_closest_marker("robot_ports"):
            item.add_marker(pytest.mark.xdist_group("robot_ports"))
    # The longest first (marked ``heavy``): started last, one would run on alone while
    # the other worker has nothing left.
    items.sort(key=lambda item: item.get_closest_marker("heavy") is None)


@pytest.fixture(scope="session")
def robot():
    return Ur10eDescription().build()


@pytest.fixture(scope="session")
def fmu_path(tmp_path_factory):
    """The product FMU, built once per session from the sources."""
    from twin_cosim.twin.fmu_build import build_fmu

    return build_fmu(tmp_path_factory.mktemp("fmu") / "ur10e.fmu")
