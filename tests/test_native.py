"""The compiled MPC path (controller/cpp) against the Python path it replaces, which
stays as the reference: the same Crocoddyl calls give the same plans bit for bit; the
feedback law's sums differ from numpy's BLAS only in the last bits (5.7e-14 N m on
torques of hundreds measured); a closed loop's numbers agree to 1e-12."""

from __future__ import annotations

import contextlib
import shutil
import sys

import crocoddyl
import numpy as np
import pytest

from twin_cosim.controller import native
from twin_cosim.controller.closed_loop import simulate
from twin_cosim.controller.feedback import FeedbackLaw
from twin_cosim.controller.metrics import tool_placements
from twin_cosim.controller.mpc import MpcSolution, TorqueMpc
from twin_cosim.controller.params import MpcParams
from twin_cosim.controller.run_config import RunConfig
from twin_cosim.controller.trajectories import make_trajectory
from twin_cosim.twin.observers import RowWriter, StateCheck, within_bounds

Q0 = np.array([0.3, -1.2, 1.4, -1.5, -1.5, 0.2])


@pytest.fixture()
def python_path(monkeypatch):
    """Build the objects of a ``with python_path():`` block on the Python path."""

    class Use:
        def __enter__(self):
            monkeypatch.setenv("TWIN_COSIM_COMPILED", "0")

        def __exit__(self, *exc):
            monkeypatch.setenv("TWIN_COSIM_COMPILED", "1")

    monkeypatch.setenv("TWIN_COSIM_COMPILED", "1")
    return Use()


def test_the_module_is_built_where_a_compiler_is():
    if shutil.which("c++") is None and shutil.which("g++") is None:
        pytest.skip("no C++ compiler: the Python path is the one that runs")
    built = native.module()
    assert built is not None, "make builds it: python -m twin_cosim.controller.native_build"


def test_the_module_loads_in_a_process_that_imported_nothing_else():
    """Its libraries' own dependencies come with Crocoddyl's and Pinocchio's bindings,
    which ``module()`` imports first (alone, the module's import fails to find them)."""
    import subprocess

    code = "from twin_cosim.controller import native; print(native.module() is not None)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.stdout.strip() == "True", out.stderr


def test_mpc_plans_are_the_python_paths_bit_for_bit(robot, python_path):
    with python_path:
        reference = TorqueMpc(robot, make_trajectory("hexagon", duration=30.0))
    compiled = TorqueMpc(robot, make_trajectory("hexagon", duration=30.0))
    assert reference._compiled is None and compiled._compiled is not None
    # Crocoddyl's FDDP, reusing the rollout's node evaluations (its first call, the cold
    # start, is the Python path's solve on it)
    assert type(reference.solver) is crocoddyl.SolverFDDP
    assert type(compiled.solver).__name__ == "RolledOutFddp"
    assert isinstance(compiled.solver, crocoddyl.SolverFDDP)
    x = np.concatenate([Q0, np.zeros(6)])
    for k in range(200):
        t = 0.004 * k + (1e-12 if k % 3 == 0 else 0.0)  # a few distinct shifts
        a, b = reference.solve(t, x), compiled.solve(t, x)
        np.testing.assert_array_equal(a.xs, b.xs)
        np.testing.assert_array_equal(a.us, b.us)
        assert (a.cost, a.iterations, a.converged) == (b.cost, b.iterations, b.converged)
        # the next state as a plant would give it: the plan's, a little off
        x = a.xs[1] + 1e-4 * np.sin(k + np.arange(12))
        # found in C++ (the first call, the cold start, is the Python path's: on demand)
        assert a.is_finite() and b.finite is (None if k == 0 else True) and b.is_finite()
    assert b.us is not compiled._compiled  # the plan is the caller's copy
    assert b.solve_time > 0 and b.solve_cpu_time > 0
    # From a state with a NaN: a NaN cost (its controls stay finite), on both paths not
    # finite, so neither the loop nor the MPC process goes on with it.
    x[7] = np.nan
    a, b = reference.solve(t + 0.004, x), compiled.solve(t + 0.004, x)
    assert np.isnan(a.cost) and np.isnan(b.cost) and np.isfinite(b.us).all()
    assert a.is_finite() is b.finite is b.is_finite() is False


@pytest.mark.parametrize(
    ("kind", "plane", "tilt"),
    [("square", "xz", 10.0), ("circle", "yz", 0.0), ("hexagon", "xy", 0.0)],
)
def test_every_path_and_a_turning_tool_plan_as_the_python_path(
    robot, python_path, kind, plane, tilt
):
    """The references on the path in C++ (polygons to the bit; a circle's cos and sin are
    libm's, numpy's may differ in the last bit), the rotations set by Python where the
    tool turns; times before the start and past the end clamp as the Python path does."""
    make = lambda: make_trajectory(kind, size=0.08, plane=plane, tilt_deg=tilt, duration=2.0)  # noqa: E731
    with python_path:
        reference = TorqueMpc(robot, make())
    compiled = TorqueMpc(robot, make())
    t = np.linspace(-0.5, 2.5, 301)
    tol = 0.0 if kind != "circle" else 1e-15
    np.testing.assert_allclose(
        compiled._compiled.positions(t), make().positions(t), rtol=0, atol=tol
    )
    x = np.concatenate([Q0, np.zeros(6)])
    for k in range(60):
        a, b = reference.solve(0.004 * k, x), compiled.solve(0.004 * k, x)
        np.testing.assert_allclose(b.us, a.us, rtol=1e-12, atol=1e-9)
        assert a.iterations == b.iterations
        x = a.xs[1]


@pytest.mark.parametrize("mode", ["interpolate", "hold"])
def test_the_feedback_law_agrees_to_1e_12(robot, python_path, mode):
    rng = np.random.default_rng(3)
    params = MpcParams(Kp=3.0, Kd=0.5, Kp_c=(100.0, 200.0, 300.0), Kd_c=(10.0, 20.0, 30.0))
    with python_path:
        reference = FeedbackLaw(robot, params, mode)
    compiled = FeedbackLaw(robot, params, mode)
    assert reference._compiled is None and compiled._compiled is not None
    plans = [
        MpcSolution(
            t0=0.004 * i,
            dt=0.0025,
            xs=np.hstack([Q0 + 0.05 * rng.standard_normal((21, 6)), rng.standard_normal((21, 6))]),
            us=rng.uniform(-200, 200, (20, 6)),
        )
        for i in range(4)
    ]
    saturated = 0
    for k in range(600):
        sol = plans[(k // 7) % 4]
        t = sol.t0 + (k % 29) * 0.002 - 0.001  # before the plan, inside it, past its end
        q, v = Q0 + 0.05 * np.sin(k + np.arange(6)), np.cos(0.3 * k + np.arange(6))
        out = [(np.zeros(6), np.zeros(6), np.zeros(3)) for _ in range(2)]
        sat_a = reference.command(sol, t, q, v, *out[0])
        sat_b = compiled.command(sol, t, q, v, *out[1])
        assert sat_a == sat_b
        saturated += sat_a
        for a, b in zip(*out):
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
    assert 0 < saturated < 600  # both branches of the saturation were taken
    # a plan in other memory orders (Fortran, a strided view) reads the same; a plan of
    # the wrong shape is refused and the last one stays in use
    q, v, t = Q0 + 0.01, np.full(6, 0.1), plans[1].t0 + 0.003
    expected = [np.zeros(6), np.zeros(6), np.zeros(3)]
    compiled.command(plans[1], t, q, v, *expected)
    wide_us = np.zeros((20, 12))
    wide_us[:, ::2] = plans[1].us
    for xs, us in ((np.asfortranarray(plans[1].xs), np.asfortranarray(plans[1].us)),
                   (plans[1].xs.copy(), wide_us[:, ::2])):  # fmt: skip
        got = [np.zeros(6), np.zeros(6), np.zeros(3)]
        last = MpcSolution(t0=plans[1].t0, dt=0.0025, xs=xs, us=us)
        compiled.command(last, t, q, v, *got)
        for a, b in zip(expected, got):
            np.testing.assert_array_equal(b, a)
    wrong = MpcSolution(t0=plans[2].t0, dt=0.0025, xs=plans[2].xs[:, :6], us=plans[2].us)
    with pytest.raises(ValueError, match=r"xs \(N\+1, nq\+nv\), us \(N, nv\)"):
        compiled.command(wrong, t, q, v, *out[1])
    got = [np.zeros(6), np.zeros(6), np.zeros(3)]
    compiled.command(last, t, q, v, *got)  # the plan in use, whole: not read again
    np.testing.assert_array_equal(got[0], expected[0])
    # a NaN state: NaN torques, saturated (as np.clip and the Python comparison say)
    out = np.zeros(6), np.zeros(6), np.zeros(3)
    q = Q0.copy()
    q[2] = np.nan
    assert compiled.command(plans[0], 0.001, q, np.zeros(6), *out)
    assert np.isnan(out[0]).all()
    # no plan yet (None): refused, not read out of an empty plan
    fresh = FeedbackLaw(robot, params, mode)
    with pytest.raises(ValueError, match="FeedbackCall: no plan"):
        fresh.command(None, 0.0, Q0, np.zeros(6), *out)


def test_a_closed_loop_is_the_python_paths(python_path):
    config = RunConfig(stop_time=1.0)
    with python_path:
        a = simulate(config, progress=False).summary
    b = simulate(config, progress=False).summary
    for key in ("mean", "std", "max"):
        assert b["tracking_error_mm"][key] == pytest.approx(a["tracking_error_mm"][key], abs=1e-12)
    assert b["mpc"]["iterations_mean"] == a["mpc"]["iterations_mean"]
    assert b["cost_L"] == pytest.approx(a["cost_L"], rel=1e-12)


def test_the_python_path_is_said_once_and_chosen_by_name(monkeypatch, capsys):
    monkeypatch.setattr(native, "_loaded", [])
    monkeypatch.setitem(sys.modules, "twin_cosim.controller._native", None)  # not built
    assert native.module() is None and native.module() is None
    err = capsys.readouterr().err
    assert err.count("the compiled MPC path is not available") == 1
    assert "python -m twin_cosim.controller.native_build" in err
    monkeypatch.setenv("TWIN_COSIM_COMPILED", "yes")
    with pytest.raises(ValueError, match="TWIN_COSIM_COMPILED='yes': set it to 1"):
        native.module()


def test_a_wrong_compiled_setting_is_the_users_error_before_anything_is_written(tmp_path):
    """Through the CLI: one line naming the variable, exit 2 (bad input), no folder."""
    import os
    import subprocess

    env = {**os.environ, "TWIN_COSIM_COMPILED": "true"}
    out = subprocess.run(
        [sys.executable, "-m", "twin_cosim", "run", "--stop-time", "0.1",
         "--out", str(tmp_path / "run")],
        capture_output=True, text=True, env=env,
    )  # fmt: skip
    assert out.returncode == 2, out.stderr
    assert "TWIN_COSIM_COMPILED='true': set it to 1 (compiled) or 0 (Python)" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()


def test_a_bound_step_is_the_command_and_refuses_wrong_buffers(robot, python_path):
    """``bind``: the compiled step over the component's own arrays writes what ``command``
    writes and the saturation flag (a new plan read when another is given), and says
    whether tau is finite; arrays it cannot use are refused."""
    law = FeedbackLaw(robot, MpcParams(Kp=2.0, Kd=0.3))
    with python_path:
        reference = FeedbackLaw(robot, MpcParams(Kp=2.0, Kd=0.3))
    q, v = Q0 + 0.01, np.full(6, 0.2)
    tau, u, p, sat = np.zeros(6), np.zeros(6), np.zeros(3), np.full(1, 7.0)
    step = law.bind(q, v, tau, u, p, sat)
    python_out = np.zeros(6), np.zeros(6), np.zeros(3), np.full(1, 7.0)
    python_step = reference.bind(q, v, *python_out)  # the Python path's binding
    rng = np.random.default_rng(5)
    plans_seen: list[MpcSolution] = []
    flags = set()
    for i in range(3):
        xs = np.hstack([Q0 + 0.02 * rng.standard_normal((21, 6)), rng.standard_normal((21, 6))])
        sol = MpcSolution(t0=0.004 * i, dt=0.0025, xs=xs, us=rng.uniform(-50, 50, (20, 6)))
        sol.us[:, 0] *= 1.0 if i < 2 else 100.0  # the last plan saturates the base
        for t in (0.004 * i, 0.004 * i + 0.003):
            # command and the binding share the compiled law's plan: mixed, each its own
            other = np.zeros(6), np.zeros(6), np.zeros(3)
            saturated = law.command(plans_seen[-1] if plans_seen else sol, t, q, v, *other)
            assert step(sol, t) is python_step(sol, t) is True
            for a, b in zip(python_out, (tau, u, p, sat)):
                np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
            assert np.abs(tau).max() > 1.0  # gravity and the plan's torques: written
            flags.add(sat[0])
            if not plans_seen:
                assert sat[0] == (1.0 if saturated else 0.0)
        plans_seen.append(sol)
    assert flags == {0.0, 1.0}
    # A plan that makes a torque non-finite: both say so (and the flag: saturated, as a
    # NaN counts).
    bad_plan = MpcSolution(t0=0.0, dt=0.0025, xs=xs, us=np.full((20, 6), np.nan))
    assert step(bad_plan, 0.0) is python_step(bad_plan, 0.0) is False
    assert sat[0] == python_out[3][0] == 1.0
    for bad, why in (
        (np.zeros(6, dtype=np.float32), "a contiguous float64 array of 6"),
        (np.zeros(12)[::2], None),
        (np.zeros(5), "a contiguous float64 array of 6"),
    ):
        with pytest.raises((ValueError, BufferError)) as e:
            law.bind(q, v, bad, u, p, sat)
        assert why is None or why in str(e.value)
    with pytest.raises(ValueError, match="saturated: a contiguous float64 array of 1"):
        law.bind(q, v, tau, u, p, np.zeros(2))


def test_the_recorders_compiled_rows_are_numpys():
    """The compiled rows copy what ``RowWriter`` copies, any signal sizes, say when the
    chunk is full, and refuse a row beyond it and a signal they cannot read in place."""
    rng = np.random.default_rng(3)
    signals = (rng.standard_normal(6), rng.standard_normal(3), np.array([np.nan]), np.ones(2))
    chunks = np.zeros((4, 13)), np.zeros((4, 13))
    writers = native.row_gatherer()(signals, chunks[0]), RowWriter(signals, chunks[1])
    assert writers[0].kernel is writers[0] and writers[1].kernel is None
    for n in range(4):
        for s in signals:
            s[:] = rng.standard_normal(s.size)
        assert [w.tick(2_000_000 * n) for w in writers] == [int(n == 3)] * 2
        assert [w.rows for w in writers] == [n + 1] * 2
    np.testing.assert_array_equal(chunks[0], chunks[1])
    assert chunks[0][3, 0] == 0.006 and chunks[0][3, 7] == signals[1][0]
    with pytest.raises(IndexError, match="the chunk is full"):
        writers[0].tick(0)
    with pytest.raises(IndexError, match="the chunk is full"):
        writers[1].tick(0)
    for w in writers:
        w.clear()
        assert w.rows == 0 and w.tick(8_000_000) == 0
    np.testing.assert_array_equal(chunks[0], chunks[1])
    with pytest.raises(ValueError, match="signal 1: a contiguous float64 array"):
        native.row_gatherer()((signals[0], np.zeros(6, dtype=np.float32)), np.zeros((2, 13)))


def test_the_monitors_compiled_check_is_pythons():
    """The compiled check answers as ``StateCheck`` sample by sample: a state out of
    bounds (1), saturation held for max_samples samples in a row (2, a NaN flag counts
    as saturated), the run reset by an unsaturated sample."""
    lo, hi, v_hi = np.full(6, -1.0), np.full(6, 1.0), np.full(6, 2.0)
    q, v, sat = np.zeros(6), np.zeros(6), np.zeros(1)
    checks = (
        native.state_check()(q, v, lo, hi, v_hi, sat, 3),
        StateCheck(q, v, lo, hi, v_hi, sat, 3),
    )
    assert checks[0].kernel is checks[0] and checks[1].kernel is None
    flags = [1, 1, 0, 1, np.nan, 1, 1, 0]
    states = [0.0, 0.0, 0.0, 1.5, 0.0, 0.0, 0.0, np.nan]
    answers = []
    for flag, qj in zip(flags, states):
        sat[0], q[2] = flag, qj
        got = [c.tick(0) for c in checks]
        assert got[0] == got[1], (flag, qj)
        assert checks[0].saturated_run == checks[1].saturated_run
        answers.append(got[0])
    assert answers == [0, 0, 0, 1, 0, 0, 2, 1]
    unjudged = native.state_check()(q, v, lo, hi, None, None, 1)
    q[2], v[0] = 0.0, 50.0
    assert unjudged.tick(0) == 0 == StateCheck(q, v, lo, hi, None, None, 1).tick(0)
    with pytest.raises(ValueError, match="saturated: a contiguous float64 array of 1"):
        native.state_check()(q, v, lo, hi, None, np.zeros(2), 1)


def test_a_chain_ticks_its_kernels_in_order_and_stops_at_a_code():
    """``KernelChain.run`` ticks each kernel in turn, returns the index of the first
    that returns a code (the code in ``code``), resumes after it, and adds each one's
    time to its own slot; a part that is not a kernel is refused."""
    ext = native.module()
    q, v, sat = np.zeros(6), np.zeros(6), np.zeros(1)
    chunk = np.zeros((2, 7))
    rows = ext.RowGather([q], chunk, 2)
    check = native.state_check()(q, v, np.full(6, -1.0), np.full(6, 1.0), None, sat, 5)
    spent = np.zeros(2)
    chain = ext.KernelChain([rows, check], spent)
    assert chain.run(2_000_000, 0) == -1 and rows.rows == 1
    q[0] = 3.0  # out of bounds, and recorded first
    assert chain.run(4_000_000, 0) == 0 and chain.code == 1  # the chunk is full
    assert chain.run(4_000_000, 1) == 1 and chain.code == 1 and chain.index == 1
    np.testing.assert_array_equal(chunk[:, 0], [0.002, 0.004])
    assert chunk[1, 1] == 3.0
    assert np.all(spent > 0.0) and np.all(spent < 1.0)
    with pytest.raises(IndexError, match="the chunk is full"):
        chain.run(6_000_000, 0)
    assert chain.index == 0
    with pytest.raises(ValueError, match="part 1 is not a kernel"):
        ext.KernelChain([rows, RowWriter((q,), np.zeros((2, 7)))], np.zeros(2))
    with pytest.raises(ValueError, match="spent: a contiguous float64 array of 2"):
        ext.KernelChain([rows, check], np.zeros(3))


@pytest.mark.parametrize("latency", [0.0, 0.003, 0.011])
def test_published_plans_act_when_the_plan_holder_says(robot, latency, python_path):
    """The compiled feedback's own queue of published plans follows ``PlanHolder``'s rule
    (the first at once, a later one from its time on): at every tick its command is the
    Python path's, through the holder, to 1e-12; one holder feeds both, or either alone
    (then the compiled one keeps no plan in the holder)."""
    from twin_cosim.controller.components import FeedbackComponent, PlanHolder

    compiled = FeedbackComponent(FeedbackLaw(robot, MpcParams(Kp=2.0, Kd=0.3)))
    with python_path:
        reference = FeedbackComponent(FeedbackLaw(robot, MpcParams(Kp=2.0, Kd=0.3)))
    shared, alone = PlanHolder(), PlanHolder()
    q, v = Q0 + 0.01, np.full(6, 0.2)
    alone_fb = FeedbackComponent(FeedbackLaw(robot, MpcParams(Kp=2.0, Kd=0.3)))
    for c, h in ((compiled, shared), (reference, shared), (alone_fb, alone)):
        c.inputs.update(q=q, v=v, plan=h)
        c.setup(0)
    assert compiled.kernel is not None and reference.kernel is None
    holders = shared, alone
    rng = np.random.default_rng(11)
    delay = round(latency * 1e9)
    for k in range(40):
        t = k * 2_000_000
        if k % 2 == 0:
            xs = np.hstack([Q0 + 0.02 * rng.standard_normal((21, 6)), rng.standard_normal((21, 6))])
            sol = MpcSolution(t0=t * 1e-9, dt=0.0025, xs=xs, us=rng.uniform(-50, 50, (20, 6)))
            for h in holders:
                h.publish(sol, t + delay)
        for c in (compiled, reference, alone_fb):
            c.step(t, 2_000_000)
        for port in ("tau", "u", "p", "saturated"):
            for c in (compiled, alone_fb):
                np.testing.assert_allclose(
                    c.outputs[port], reference.outputs[port], rtol=0, atol=1e-12
                )
    assert shared.solution is not None and alone.solution is None  # alone: handed on


def test_a_direct_command_leaves_the_published_plan_in_use(robot):
    """``FeedbackLaw.command`` with another plan (a diagnostic's call in the middle of a
    run) does not replace the plan the compiled kernel was published."""
    from twin_cosim.controller.components import FeedbackComponent, PlanHolder

    c = FeedbackComponent(FeedbackLaw(robot, MpcParams()))
    c.inputs.update(q=Q0 + 0.01, v=np.full(6, 0.1), plan=PlanHolder())
    c.setup(0)
    xs = np.hstack([np.tile(Q0, (21, 1)), np.zeros((21, 6))])
    c.inputs["plan"].publish(MpcSolution(0.0, 0.0025, xs, np.full((20, 6), 5.0)), 0)
    c.step(0, 2_000_000)
    before = c.outputs["tau"].copy()
    other = MpcSolution(0.0, 0.0025, xs, np.full((20, 6), -40.0))
    out = np.zeros(6), np.zeros(6), np.zeros(3)
    c.law.command(other, 0.0, Q0 + 0.01, np.full(6, 0.1), *out)
    assert np.abs(out[0] - before).min() > 40.0  # the other plan's command
    c.step(0, 2_000_000)
    np.testing.assert_array_equal(c.outputs["tau"], before)


def test_a_feedback_set_up_again_forgets_the_last_runs_plans(robot, python_path):
    """A second run starts without plans, on both paths: one published for a time the
    first run did not reach is not used (a stale plan would drive the arm)."""
    from twin_cosim.controller.components import FeedbackComponent, PlanHolder
    from twin_cosim.twin.component import StopSimulation

    xs = np.hstack([np.tile(Q0, (21, 1)), np.zeros((21, 6))])
    for compiled in (True, False):
        with contextlib.nullcontext() if compiled else python_path:
            c = FeedbackComponent(FeedbackLaw(robot, MpcParams()))
        c.inputs.update(q=Q0.copy(), v=np.zeros(6), plan=PlanHolder())
        c.setup(0)
        assert (c.kernel is not None) == compiled
        for t_apply in (0, 10_001_000_000):  # the first at once, the second pending
            c.inputs["plan"].publish(MpcSolution(0.0, 0.0025, xs, np.zeros((20, 6))), t_apply)
        c.step(0, 2_000_000)
        c.setup(0)
        with pytest.raises(StopSimulation, match="feedback ran before the first MPC solution"):
            c.step(0, 2_000_000)


def test_the_compiled_feedback_says_no_plan_and_a_non_finite_torque(robot):
    from twin_cosim.controller.components import FeedbackComponent, PlanHolder
    from twin_cosim.twin.component import ComponentError, StopSimulation

    c = FeedbackComponent(FeedbackLaw(robot, MpcParams()))
    c.inputs.update(q=Q0.copy(), v=np.zeros(6), plan=PlanHolder())
    c.setup(0)
    with pytest.raises(StopSimulation, match="feedback ran before the first MPC solution"):
        c.step(0, 2_000_000)
    xs = np.hstack([np.tile(Q0, (21, 1)), np.zeros((21, 6))])
    c.inputs["plan"].publish(MpcSolution(0.0, 0.0025, xs, np.full((20, 6), np.nan)), 0)
    with pytest.raises(ComponentError, match=r"non-finite torque at t = 0\.002 s"):
        c.step(2_000_000, 2_000_000)


@pytest.mark.parametrize("blocks", [False, True])
def test_a_closed_loop_chained_is_the_loop_stepped_from_python(monkeypatch, blocks):
    """The master's chain of kernels runs the same parts in the same order as stepping
    each from Python: the same recorded run, bit for bit, across the recorder's chunks,
    with and without the noise and delay blocks (the noise across its chunks of draws)."""
    import functools

    from twin_cosim.controller import closed_loop
    from twin_cosim.twin.twin_config import NoiseParams, TwinConfig

    small_chunks = functools.partial(closed_loop.TimeSeriesRecorder, chunk_rows=97)
    monkeypatch.setattr(closed_loop, "TimeSeriesRecorder", small_chunks)
    twin = TwinConfig(delay=0.004, noise=NoiseParams()) if blocks else TwinConfig()
    cfg = RunConfig(stop_time=1.4, twin=twin)
    chained = simulate(cfg, progress=False)
    monkeypatch.setattr(closed_loop.native, "kernel_chain", lambda: None)
    stepped = simulate(cfg, progress=False)
    np.testing.assert_array_equal(chained.timeseries, stepped.timeseries)
    np.testing.assert_array_equal(chained.calls[:, [0, 2, 3]], stepped.calls[:, [0, 2, 3]])
    assert chained.summary["status"] == "ok" and len(chained.timeseries) == 700
    parts = chained.summary["wall_time_by_component"]
    assert sorted(parts) == sorted(
        ["mpc", "feedback", "pinocchio", "observers", *(["noise", "delay"] if blocks else [])]
    )
    assert all(t > 0.0 for t in parts.values())


def test_the_compiled_blocks_are_the_python_blocks():
    """The delay line and the noise adder give the Python blocks' values exactly, the
    noise over more than two chunks of draws, delays of 0 to 3 periods."""
    from twin_cosim.twin.blocks import NOISE_ROWS, DelayBlock, NoiseBlock

    rng = np.random.default_rng(4)
    steps = 2 * NOISE_ROWS + 37
    for delay in (0.0, 0.002, 0.006):
        blocks = DelayBlock(6, delay, 0.002, native.delay_line()), DelayBlock(6, delay, 0.002)
        u = np.zeros(6)
        for b in blocks:
            b.inputs["u"] = u
            b.setup(0)
        assert blocks[0].kernel is not None and blocks[1].kernel is None
        for k in range(50):
            u[:] = rng.standard_normal(6)
            for b in blocks:
                b.step(k * 2_000_000, 2_000_000)
            np.testing.assert_array_equal(blocks[0].outputs["y"], blocks[1].outputs["y"])
        assert np.abs(blocks[0].outputs["y"]).max() > 0.0
    noise = NoiseBlock(6, 2e-5, 1e-3, 9, native.noise_adder()), NoiseBlock(6, 2e-5, 1e-3, 9)
    q, v = np.zeros(6), np.zeros(6)
    for b in noise:
        b.inputs.update(q=q, v=v)
        b.setup(0)
    assert noise[0].kernel is not None and noise[1].kernel is None
    for k in range(steps):
        q[:], v[:] = rng.standard_normal(6), rng.standard_normal(6)
        for b in noise:
            b.step(k * 2_000_000, 2_000_000)
        for port in ("q", "v"):
            np.testing.assert_array_equal(noise[0].outputs[port], noise[1].outputs[port])
    assert not np.array_equal(noise[0].outputs["q"], q)


@pytest.mark.parametrize("v_hi", [None, np.full(6, 2.0)])
def test_the_monitors_compiled_test_is_pythons(v_hi):
    """The compiled bounds test answers as ``within_bounds`` on states in, on and beyond
    the bounds, and non-finite ones, with and without a speed bound."""
    lo, hi = np.full(6, -1.0), np.full(6, 1.0)
    q, v = np.zeros(6), np.zeros(6)
    tests = native.bounds_test()(q, v, lo, hi, v_hi), within_bounds(q, v, lo, hi, v_hi)
    cases = [(0, 0.0, 0.0), (1, 1.0, 0.0), (2, 1.0 + 1e-15, 0.0), (3, -1.0, -2.0),
             (4, 0.0, 2.5), (5, np.nan, 0.0), (0, 0.0, np.inf), (1, 0.0, np.nan),
             (2, -np.inf, 0.0)]  # fmt: skip
    answers = []
    for j, qj, vj in cases:
        q[:], v[:] = 0.0, 0.0
        q[j], v[j] = qj, vj
        answers.append(tests[0]())
        assert answers[-1] is tests[1](), (j, qj, vj)
    speed_bound = v_hi is not None
    assert answers == [True, True, False, True, not speed_bound, False, False, False, False]


def test_tool_placements_are_pinocchios_own(robot, python_path):
    """The compiled forward kinematics of the recorded rows gives Pinocchio's binding's
    placements exactly (the same arithmetic)."""
    import pinocchio as pin

    q = Q0 + 0.3 * np.random.default_rng(2).standard_normal((50, 6))
    positions, rotations = tool_placements(robot, q)
    with python_path:
        reference = tool_placements(robot, q)
    data = robot.create_data()
    for k in (0, 49):
        pin.framesForwardKinematics(robot.model, data, q[k])
        np.testing.assert_array_equal(positions[k], data.oMf[robot.tool_id].translation)
        np.testing.assert_array_equal(rotations[k], data.oMf[robot.tool_id].rotation)
    np.testing.assert_array_equal(positions, reference[0])
    np.testing.assert_array_equal(rotations, reference[1])
    with pytest.raises(ValueError, match=r"q must be \(n, nq\)"):
        native.module().frame_placements(robot.model, robot.tool_id, np.zeros((2, 5)))


def test_a_source_edited_while_the_module_compiles_is_compiled_next_time(tmp_path, monkeypatch):
    """The module is dated when its sources were read: one edited during the compile is
    newer than the module, so ``make`` compiles it again (it did not, dated at the end)."""
    import os
    import time

    from twin_cosim.controller import native_build

    source = tmp_path / "law.cpp"
    source.write_text("// a source\n")
    monkeypatch.setattr(native_build, "SOURCES", [source])
    monkeypatch.setattr(native_build, "HEADERS", [])
    monkeypatch.setattr(native_build, "__file__", str(source))
    monkeypatch.setattr(native_build, "TARGET", tmp_path / "_native.so")
    built = tmp_path / "obj.so"
    built.write_bytes(b"module")
    started = time.time() - 60.0
    os.utime(source, (started - 1.0, started - 1.0))  # read at the build's start
    native_build.install(built, started)
    assert native_build.TARGET.read_bytes() == b"module"
    assert not (tmp_path / "_native.part").exists()
    assert not native_build.stale()
    os.utime(source, (started + 30.0, started + 30.0))  # edited while it compiled
    assert native_build.stale()


def test_the_chained_recorder_and_monitor_stop_and_keep_as_from_python(tmp_path):
    """Chained, a decimated recorder flushes each full chunk and the monitor's saturation
    stop ends the run with its reason; a failed write inside the chain is the recorder's
    ComponentError, named and timed as the master names parts."""
    from twin_cosim.twin.component import Component, ComponentError
    from twin_cosim.twin.master import Execution
    from twin_cosim.twin.observers import DivergenceMonitor, TimeSeriesRecorder

    class Saturating(Component):
        name = "saturating"

        def __init__(self, from_ns, make_dir=None):
            super().__init__()
            self.from_ns, self.make_dir = from_ns, make_dir
            self.outputs = {"n": np.zeros(1), "sat": np.zeros(1)}

        def step(self, t_ns, dt_ns):
            self.outputs["n"][0] += 1
            self.outputs["sat"][0] = 1.0 if t_ns >= self.from_ns else 0.0
            if self.make_dir is not None and t_ns == self.from_ns:
                self.make_dir.mkdir()  # where the recorder writes: its next write fails

    def run(chain, folder, make_dir=False):
        folder.mkdir()
        path = folder / "ts.csv"
        ex = Execution(0.002, chain=chain)
        c = ex.add(Saturating(100_000_000, path if make_dir else None), 500.0)
        rec = ex.observe(
            TimeSeriesRecorder(
                {"n": (c.outputs["n"], ["n"])}, path, chunk_rows=7, gather=native.row_gatherer()
            ),
            50.0,
        )
        q = np.zeros(6)
        ex.observe(
            DivergenceMonitor(
                q, q, q - 1.0, q + 1.0, c.outputs["sat"], 0.05, sample_period=0.002,
                check=native.state_check(),
            ),
            500.0,
        )  # fmt: skip
        return ex.run(1.0), rec, path

    (chained, rec_c, path_c), (stepped, rec_s, _) = (
        run(native.kernel_chain(), tmp_path / "chained"),
        run(None, tmp_path / "stepped"),
    )
    for out in (chained, stepped):
        assert out.stopped.code == "diverged", out.stopped
        assert out.stopped.reason == "torque saturated for 25 consecutive samples up to t = 0.148 s"
        assert out.t_end_ns == 148_000_000 and out.component_time["observers"] > 0.0
    np.testing.assert_array_equal(rec_c.array(), rec_s.array())
    assert len(rec_c.array()) == 8  # 0, 20, ..., 140 ms: a chunk of 7 and a row
    np.testing.assert_array_equal(
        np.loadtxt(path_c, delimiter=",", skiprows=1)[:, 1], 1 + 10 * np.arange(8)
    )
    failed, _, _ = run(native.kernel_chain(), tmp_path / "failed", make_dir=True)
    assert isinstance(failed.stopped, ComponentError)
    assert failed.stopped.reason.startswith(
        "TimeSeriesRecorder failed at t = 0.120 s: IsADirectoryError"
    ), failed.stopped.reason
