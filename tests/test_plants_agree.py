"""The same robot three ways: closed-loop runs agree across plants."""

from dataclasses import replace

import numpy as np
import pytest

from controller.closed_loop import RunConfig, simulate

TASK = RunConfig(stop_time=2.0)


@pytest.fixture(scope="module")
def pinocchio_run():
    return simulate(TASK, progress=False)


def test_closed_loop_fmu_equals_pinocchio(pinocchio_run, fmu_path):
    fmu = simulate(replace(TASK, plant=str(fmu_path)), progress=False)
    a, b = pinocchio_run.summary["tracking_error_mm"], fmu.summary["tracking_error_mm"]
    assert a["samples"] == b["samples"] == 1000
    assert abs(a["mean"] - b["mean"]) < 1e-6 and abs(a["max"] - b["max"]) < 1e-6
    np.testing.assert_allclose(fmu.error, pinocchio_run.error, atol=1e-9)  # metres
    # Same MPC work too: every call took the same number of iterations.
    np.testing.assert_array_equal(fmu.calls[:, 2], pinocchio_run.calls[:, 2])


def test_closed_loop_exudyn_equals_pinocchio_with_the_same_scheme():
    pin_rk4 = simulate(replace(TASK, integrator="rk4"), progress=False)
    exu = simulate(replace(TASK, plant="exudyn", integrator="rk4"), progress=False)
    a, b = pin_rk4.summary["tracking_error_mm"], exu.summary["tracking_error_mm"]
    assert abs(a["mean"] - b["mean"]) < 1e-6 and abs(a["max"] - b["max"]) < 1e-6
