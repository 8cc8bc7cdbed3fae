"""The same robot three ways: closed-loop runs agree across plants."""

from dataclasses import replace

import numpy as np
import pytest
from twin_support import Q_START

from twin_cosim.controller.closed_loop import RunConfig, simulate
from twin_cosim.twin.integrators import DEFAULT_INTEGRATOR, INTEGRATORS, find_integrator
from twin_cosim.twin.plants.factory import make_plant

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


# ---- one table of integrators: every plant reads its scheme from twin.integrators ----------


def _open_loop(plant, steps=200):
    amp = np.array([4.0, 4.0, 2.5, 0.8, 0.8, 0.3])
    plant.setup(0)
    try:
        for k in range(steps):
            plant.inputs["tau"][:] = amp * np.sin(2 * np.pi * 0.002 * k + np.arange(6))
            plant.step(k * 2_000_000, 2_000_000)
        return plant.outputs["q"].copy()
    finally:
        plant.teardown()


@pytest.mark.parametrize("name", list(INTEGRATORS))
def test_every_integrator_name_means_the_same_scheme_in_every_plant(robot, fmu_path, name):
    q_pin = _open_loop(make_plant("pinocchio", robot, Q_START, integrator=name))
    q_fmu = _open_loop(make_plant(str(fmu_path), robot, Q_START, integrator=name))
    assert np.max(np.abs(q_fmu - q_pin)) < 1e-12
    if INTEGRATORS[name].exudyn_solver is not None:
        q_exu = _open_loop(make_plant("exudyn", robot, Q_START, integrator=name))
        assert np.max(np.abs(q_exu - q_pin)) < 1e-9
    # The schemes differ from each other, so agreement is not by accident.
    other = next(n for n in INTEGRATORS if n != name)
    assert (
        np.max(
            np.abs(_open_loop(make_plant("pinocchio", robot, Q_START, integrator=other)) - q_pin)
        )
        > 1e-9
    )


def test_default_integrators_and_refusals(robot):
    assert make_plant("pinocchio", robot, Q_START).integrator == DEFAULT_INTEGRATOR["pinocchio"]
    assert make_plant("exudyn", robot, Q_START).integrator == DEFAULT_INTEGRATOR["exudyn"]
    with pytest.raises(ValueError, match=r"choose one of .*rk4"):
        find_integrator("leapfrog")
    with pytest.raises(ValueError, match="Exudyn has no semi-implicit Euler"):
        find_integrator("semi-implicit-euler", "exudyn")
    assert sorted(r.fmu_code for r in INTEGRATORS.values()) == [0, 1, 2]  # the FMU's range


def test_the_fmu_carries_the_payload_the_run_is_given(fmu_path):
    """--payload reaches every plant: the FMU's payload_mass is set, not left at 0 while
    the MPC and the other plants carry the mass (found: the FMU ran without it)."""
    from twin_cosim.twin.outcome import InputError

    task = replace(TASK, stop_time=0.5, payload_mass=10.0)
    pin_run = simulate(task, progress=False)
    fmu_run = simulate(replace(task, plant=str(fmu_path)), progress=False)
    np.testing.assert_allclose(fmu_run.error, pin_run.error, atol=1e-9)  # metres
    bare = simulate(replace(TASK, stop_time=0.5), progress=False)
    assert np.abs(pin_run.error - bare.error).max() > 1e-4  # 10 kg shows
    twice = replace(task, plant=str(fmu_path), start_values=(("payload_mass", 3.0),))
    with pytest.raises(InputError, match="payload_mass is given twice"):
        simulate(twice, progress=False)
