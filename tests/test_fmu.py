"""The UR10e FMU (C, FMI 2.0 CS) and FmuPlant: build, validation, agreement with
PinocchioPlant, delay, friction, FMU state, errors. The FMU is built once per session."""

from __future__ import annotations

import logging
import math
import shutil
import zipfile

import fmpy
import numpy as np
import pinocchio as pin
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from twin_cosim.cli.fmu import add_fmu_commands
from twin_cosim.twin.component import ComponentError
from twin_cosim.twin.fmu_build import build_fmu, fmu_info, validate_fmu
from twin_cosim.twin.model import Ur10eDescription, dh_forward_kinematics
from twin_cosim.twin.plants.fmu_plant import NON_FINITE_MESSAGE, FmuError, FmuPlant, load_port_map
from twin_cosim.twin.plants.pinocchio_plant import PinocchioPlant

Q_START = np.array([-0.0070411, -1.66363038, 2.06674712, -1.97391307, -1.57079633, -0.0070411])
DT_NS = 2_000_000  # 2 ms communication step
AMP = np.array([4.0, 4.0, 2.5, 0.8, 0.8, 0.3])
FREQ = np.array([0.5, 0.7, 0.9, 1.1, 1.3, 1.7])


def torque(k: int) -> np.ndarray:
    return AMP * np.sin(2 * np.pi * FREQ * k * DT_NS * 1e-9)


@pytest.fixture(scope="session")
def fmu_light(tmp_path_factory):
    """The same arm without armature: wrist_3 is 3.4e-4 kg m^2, stiff for friction."""
    return build_fmu(
        tmp_path_factory.mktemp("fmu_light") / "ur10e.fmu",
        Ur10eDescription(armature=(0.0,) * 6),
    )


@pytest.fixture(scope="session")
def robot_model():
    return Ur10eDescription().build()


def run(plant, steps: int, tau=torque, dt_ns: int = DT_NS):
    """Step a plant; returns q, v, tau_applied after each step (steps x 6 each)."""
    plant.setup(0)
    qs, vs, ts = [], [], []
    try:
        for k in range(steps):
            plant.inputs["tau"][:] = tau(k)
            plant.step(k * dt_ns, dt_ns)
            qs.append(plant.outputs["q"].copy())
            vs.append(plant.outputs["v"].copy())
            ts.append(plant.outputs["tau_applied"].copy())
    finally:
        plant.teardown()
    return np.array(qs), np.array(vs), np.array(ts)


# ---- build, validation, fmpy ---------------------------------------------------------


def test_fmu_validates_clean(fmu_path):
    assert validate_fmu(fmu_path) == []
    from fmpy.validation import validate_fmu as fmpy_validate

    assert fmpy_validate(str(fmu_path)) == []


def test_fmu_contents(fmu_path):
    names = set(zipfile.ZipFile(fmu_path).namelist())
    assert {
        "modelDescription.xml",
        "binaries/linux64/ur10e.so",
        "sources/ur10e_fmu.c",
        "sources/ur10e_dynamics.c",
        "sources/ur10e_model.h",
        "sources/ur10e_variables.h",
    } <= names
    md = read_model_description(str(fmu_path))
    cs = md.coSimulation
    assert md.fmiVersion == "2.0" and cs.modelIdentifier == "ur10e"
    assert cs.canHandleVariableCommunicationStepSize and cs.canGetAndSetFMUstate
    assert cs.canSerializeFMUstate
    assert md.modelExchange is None
    assert md.buildConfigurations[0].sourceFileSets[0].sourceFiles == [
        "ur10e_fmu.c",
        "ur10e_dynamics.c",
    ]
    var = {v.name: v for v in md.modelVariables}
    for i in range(1, 7):
        assert var[f"tau[{i}]"].causality == "input"
        for out in ("q", "v", "tau_applied"):
            assert var[f"{out}[{i}]"].causality == "output"
    assert var["viscous[1]"].start == "8.0" and var["coulomb_scale[3]"].start == "0.7"
    assert var["friction_compensation"].start == "true" and var["integrator"].type == "Integer"


def test_model_header_is_generated_from_the_model(fmu_path, robot_model):
    """The numbers in the C header are the model's, bit for bit (repr round-trips)."""
    header = zipfile.ZipFile(fmu_path).read("sources/ur10e_model.h").decode()
    tree = robot_model.kinematic_tree()
    assert repr(tree[1]["mass"]) in header
    assert repr(float(tree[5]["com"][2])) in header
    assert repr(float(tree[2]["placement"][0, 3])) in header
    assert repr(float(robot_model.tool_placement()[2, 3])) in header


def test_fmpy_simulate_fmu_holds_still(fmu_path):
    """Zero command: gravity is compensated, the arm stays at q0; tcp is tool0."""
    start = {f"q0[{i + 1}]": float(q) for i, q in enumerate(Q_START)}
    res = fmpy.simulate_fmu(str(fmu_path), stop_time=0.2, output_interval=0.002, start_values=start)
    q = np.array([res[f"q[{i}]"] for i in range(1, 7)]).T
    assert len(res) == 101
    np.testing.assert_allclose(q, np.tile(Q_START, (len(res), 1)), atol=1e-12)
    tcp = np.array([res[f"tcp[{i}]"][-1] for i in range(1, 4)])
    np.testing.assert_allclose(tcp, dh_forward_kinematics(Q_START)[:3, 3], atol=1e-9)


def test_cli_build_validate_info(tmp_path, fmu_path, capsys):
    import argparse

    parser = argparse.ArgumentParser()
    add_fmu_commands(parser.add_subparsers(dest="command"))
    out = tmp_path / "cli.fmu"
    a = parser.parse_args(["fmu", "build", "--output", str(out)])
    assert a.func(a) == 0 and out.is_file()
    a = parser.parse_args(["fmu", "validate", str(fmu_path)])
    assert a.func(a) == 0
    a = parser.parse_args(["fmu", "info", str(fmu_path)])
    assert a.func(a) == 0
    text = capsys.readouterr().out
    assert "Co-Simulation" in text and "tau_applied[6]" in text and "valid" in text
    assert "canSerializeFMUstate" in fmu_info(fmu_path)
    bad = tmp_path / "bad.fmu"
    with zipfile.ZipFile(bad, "w") as zf:
        zf.writestr("modelDescription.xml", "<fmiModelDescription/>")
    a = parser.parse_args(["fmu", "validate", str(bad)])
    assert a.func(a) >= 1


# ---- agreement with PinocchioPlant ----------------------------------------------------


@pytest.mark.parametrize(
    ("scheme", "code", "h"),
    [("semi-implicit-euler", 0, 0.001), ("rk4", 2, 0.001), ("explicit-euler", 1, 0.0005)],
)
def test_matches_pinocchio_plant(fmu_path, robot_model, scheme, code, h):
    """Same scheme, same internal step, same torques, 2 s: q agrees to 1e-9 rad."""
    steps = 1000
    pp = PinocchioPlant(robot_model, Q_START, internal_step=h, integrator=scheme)
    fp = FmuPlant(fmu_path, Q_START, start_values={"integrator": code, "internal_step": h})
    q_ref, v_ref, t_ref = run(pp, steps)
    q, v, t = run(fp, steps)
    assert np.abs(q_ref - Q_START).max() > 0.05  # the arm really moves
    assert np.abs(q - q_ref).max() < 1e-9
    assert np.abs(v - v_ref).max() < 1e-8
    assert np.abs(t - t_ref).max() < 1e-8


def test_payload_parameters_match_a_model_with_that_payload(fmu_path):
    """payload_mass / payload_com on the default FMU = a model built with that payload."""
    com = (0.01, -0.02, 0.08)
    robot = Ur10eDescription(payload_mass=2.5, payload_com=com).build()
    sv = {"payload_mass": 2.5, **{f"payload_com[{i + 1}]": x for i, x in enumerate(com)}}
    q_ref, _, t_ref = run(PinocchioPlant(robot, Q_START), 250)
    q, _, t = run(FmuPlant(fmu_path, Q_START, start_values=sv), 250)
    q_none, _, t_none = run(FmuPlant(fmu_path, Q_START), 250)
    assert np.abs(t_none[0] - t_ref[0]).max() > 1.0  # the payload's weight shows
    assert np.abs(t - t_ref).max() < 1e-8
    assert np.abs(q - q_ref).max() < 1e-9
    assert np.abs(q_none - q_ref).max() > 1e-4


def test_variable_communication_step(fmu_path, robot_model):
    """Steps of 1, 3 and 2 ms in turn (the internal step divides each): still agrees."""
    pp = PinocchioPlant(robot_model, Q_START)
    fp = FmuPlant(fmu_path, Q_START)
    result = []
    for plant in (pp, fp):
        plant.setup(0)
        t, qs = 0, []
        for k in range(600):
            dt = (1_000_000, 3_000_000, 2_000_000)[k % 3]
            plant.inputs["tau"][:] = torque(k)
            plant.step(t, dt)
            t += dt
            qs.append(plant.outputs["q"].copy())
        plant.teardown()
        result.append(np.array(qs))
    assert np.abs(result[0] - Q_START).max() > 0.01
    assert np.abs(result[1] - result[0]).max() < 1e-9


@pytest.mark.skipif(shutil.which("cmake") is None, reason="fmpy's build needs cmake")
def test_fmpy_rebuilds_from_the_sources(fmu_path, tmp_path):
    """The FMU's sources/ and <SourceFiles> are complete: fmpy builds a working binary."""
    from fmpy.build import build_platform_binary

    unzipped = tmp_path / "src"
    with zipfile.ZipFile(fmu_path) as zf:
        for name in zf.namelist():
            if not name.startswith("binaries/"):
                zf.extract(name, unzipped)
    (tmp_path / "build").mkdir()
    build_platform_binary(unzipped, build_dir=tmp_path / "build")
    rebuilt = tmp_path / "rebuilt.fmu"
    with zipfile.ZipFile(rebuilt, "w") as zf:
        for f in unzipped.rglob("*"):
            if f.is_file():
                zf.write(f, f.relative_to(unzipped).as_posix())
    q_ref, _, _ = run(FmuPlant(fmu_path, Q_START), 50)
    q, _, _ = run(FmuPlant(rebuilt, Q_START), 50)
    assert np.abs(q - q_ref).max() < 1e-12


def test_integrators_differ(fmu_path):
    """The integrator parameter is honoured (the agreement test cannot pass by accident)."""
    q0, _, _ = run(FmuPlant(fmu_path, Q_START), 200)
    q2, _, _ = run(FmuPlant(fmu_path, Q_START, start_values={"integrator": 2}), 200)
    assert 1e-9 < np.abs(q0 - q2).max() < 1e-2


def test_tau_applied_and_total_torque_input(fmu_path, robot_model):
    """tau_applied = command + g(q) at the step start; total_torque_input adds nothing."""
    data = robot_model.create_data()
    g0 = pin.computeGeneralizedGravity(robot_model.model, data, Q_START)
    q, _, t = run(FmuPlant(fmu_path, Q_START), 3, tau=lambda k: np.full(6, 0.5))
    np.testing.assert_allclose(t[0], 0.5 + g0, atol=1e-9)
    g1 = pin.computeGeneralizedGravity(robot_model.model, data, q[0])
    np.testing.assert_allclose(t[1], 0.5 + g1, atol=1e-9)
    # The command is the full torque: commanding g(q0) holds the arm.
    fp = FmuPlant(fmu_path, Q_START, start_values={"total_torque_input": True})
    q, _, t = run(fp, 50, tau=lambda k: g0)
    np.testing.assert_allclose(t[0], g0, atol=1e-12)
    assert np.abs(q - Q_START).max() < 1e-6
    fp = FmuPlant(fmu_path, Q_START, start_values={"total_torque_input": True})
    q, _, _ = run(fp, 50, tau=lambda k: np.zeros(6))  # no compensation: it falls
    assert np.abs(q - Q_START).max() > 1e-2


# ---- delay, noise ------------------------------------------------------------------------


def test_delay_shifts_the_response(fmu_path):
    d_steps = 5
    delay = d_steps * DT_NS * 1e-9
    q, _, t = run(FmuPlant(fmu_path, Q_START), 300)
    qd, _, td = run(FmuPlant(fmu_path, Q_START, start_values={"delay": delay}), 300)
    # Before the delay has passed, the pre-start command (zero) holds the arm.
    np.testing.assert_allclose(qd[: d_steps - 1], np.tile(Q_START, (d_steps - 1, 1)), atol=1e-14)
    assert np.abs(qd[d_steps:] - q[:-d_steps]).max() < 1e-12
    assert np.abs(td[d_steps:] - t[:-d_steps]).max() < 1e-9
    assert np.abs(qd - q).max() > 1e-4  # not the same response


def test_delay_between_communication_points(fmu_path):
    """A delay that is not a whole number of 2 ms steps rounds to the nearest one (the
    convention of twin/blocks.py's DelayBlock, which the FMU shares): 0.9 ms is no delay,
    1.1 ms is one step. (Exact halves are avoided: 0.003 / 0.002 is 1.4999999999999998.)"""
    step_at = 10
    cmd = lambda k: np.full(6, 1.0) if k >= step_at else np.zeros(6)  # noqa: E731

    def v_with(delay):
        return run(FmuPlant(fmu_path, Q_START, start_values={"delay": delay}), 30, tau=cmd)[1]

    v0 = v_with(0.0)
    assert np.array_equal(v_with(0.0009), v0)
    v_step = v_with(0.002)
    assert np.array_equal(v_with(0.0011), v_step)
    assert np.all(np.abs(v_step[step_at]) < 1e-12) and np.all(np.abs(v0[step_at]) > 1e-6)
    np.testing.assert_allclose(v_step[step_at + 1 :], v0[step_at:-1], atol=1e-12)


def test_noise_is_deterministic_given_the_seed(fmu_path):
    sv = {"noise": True, "noise_q_std": 1e-3, "noise_v_std": 1e-2, "seed": 7}
    hold = lambda k: np.zeros(6)  # noqa: E731
    qa, va, _ = run(FmuPlant(fmu_path, Q_START, start_values=sv), 400, tau=hold)
    qb, vb, _ = run(FmuPlant(fmu_path, Q_START, start_values=sv), 400, tau=hold)
    qc, _, _ = run(FmuPlant(fmu_path, Q_START, start_values={**sv, "seed": 8}), 400, tau=hold)
    assert np.array_equal(qa, qb) and np.array_equal(va, vb)
    assert not np.array_equal(qa, qc)
    # the state is noise-free (holds still); the outputs carry N(0, std)
    assert abs((qa - Q_START).std() - 1e-3) < 1e-4 and abs(va.std() - 1e-2) < 1e-3
    assert abs((qa - Q_START).mean()) < 2e-4


# ---- friction ------------------------------------------------------------------------------

FREE_POSE = np.array([0.4, -1.2, 1.0, 0.2, math.pi / 2, 0.3])


def test_viscous_friction_decays_a_free_joint_at_the_analytic_rate(fmu_path, robot_model):
    """Wrist 3 in FREE_POSE: its axis is perpendicular to every other joint's and its body's
    centre of mass is on the axis, so M's last column is (0, ..., 0, m66) and spinning it
    loads no other joint; gravity is compensated. The implicit update is then exactly
    v_{k+1} = v_k / (1 + h b / m66), i.e. v(t) ~ v0 exp(-b t / m66)."""
    M = pin.crba(robot_model.model, robot_model.create_data(), FREE_POSE)
    M = np.triu(M) + np.triu(M, 1).T
    assert np.abs(M[:5, 5]).max() < 1e-15
    m66, b, h, v0, steps = M[5, 5], 1.5, 0.001, 2.0, 150
    sv = {
        "friction": True,
        "friction_compensation": False,
        **{f"coulomb[{i}]": 0.0 for i in range(1, 7)},
        "viscous[6]": b,
    }
    fp = FmuPlant(fmu_path, FREE_POSE, v0=[0, 0, 0, 0, 0, v0], start_values=sv)
    _, v, _ = run(fp, steps, tau=lambda k: np.zeros(6))
    n = 2 * np.arange(1, steps + 1)  # internal steps
    np.testing.assert_allclose(v[:, 5], v0 * (1 + h * b / m66) ** -n, rtol=1e-10)
    t = n * h
    # first order in h: 3.4 % slower than exp(-b t / m66) after 300 steps of h b / m66 = 0.015
    np.testing.assert_allclose(v[:, 5], v0 * np.exp(-b * t / m66), rtol=0.04)
    assert v[-1, 5] < 0.2 * v0  # it did decay (exp(-b t / m66) = 0.011 at 0.3 s)
    assert np.abs(v[:, :5]).max() < 1e-12


def test_coulomb_friction_holds_a_joint_below_breakaway(fmu_path):
    """Joint 1 (vertical axis: no gravity torque), Coulomb 10 N m, uncompensated."""
    sv = {"friction": True, "friction_compensation": False}
    below = lambda k: np.array([5.0, 0, 0, 0, 0, 0])  # noqa: E731
    above = lambda k: np.array([15.0, 0, 0, 0, 0, 0])  # noqa: E731
    q, v, _ = run(FmuPlant(fmu_path, Q_START, start_values=sv), 500, tau=below)
    # smoothed Coulomb creeps at v = eps atanh(5 / 10) / (1 + ...) < 5.5e-4 rad/s
    assert np.abs(v[:, 0]).max() < 1e-3 * math.atanh(0.5)
    assert abs(q[-1, 0] - Q_START[0]) < 1e-3
    q, _, _ = run(FmuPlant(fmu_path, Q_START, start_values=sv), 500, tau=above)
    assert q[-1, 0] - Q_START[0] > 0.05
    q, _, _ = run(FmuPlant(fmu_path, Q_START), 500, tau=below)  # no friction: it turns
    assert q[-1, 0] - Q_START[0] > 0.2


def test_stiff_friction_stays_bounded(fmu_light):
    """Viscous 20 N m s/rad and Coulomb (10, 10, 6, 2, 2, 2) N m on every joint,
    uncompensated, no armature (wrist_3: 3.4e-4 kg m^2, h b / I = 118), 2 ms communication
    and internal steps, from 1 rad/s on every joint: the implicit update brings the arm to
    rest. No input does work (gravity is compensated), so |v| cannot grow much (the joints
    exchange a little momentum through the coupling)."""
    sv = {
        "friction": True,
        "friction_compensation": False,
        "internal_step": 0.002,
        **{f"viscous[{i}]": 20.0 for i in range(1, 7)},
    }
    zero = lambda k: np.zeros(6)  # noqa: E731
    fp = FmuPlant(fmu_light, Q_START, v0=np.full(6, 1.0), start_values=sv)
    q, v, _ = run(fp, 1000, tau=zero)
    assert np.isfinite(q).all() and np.isfinite(v).all()
    assert np.abs(v).max() < 1.1
    assert np.abs(v[-100:]).max() < 1e-9
    # The single linearised update (friction_iterations = 1) is stable but leaves the
    # wrists in a period-2 limit cycle, |v| ~ 0.09 rad/s, that never decays.
    fp = FmuPlant(
        fmu_light, Q_START, v0=np.full(6, 1.0), start_values={**sv, "friction_iterations": 1}
    )
    _, v1, _ = run(fp, 1000, tau=zero)
    assert np.isfinite(v1).all() and np.abs(v1).max() < 1.1
    assert np.abs(v1[-100:, 5]).min() > 0.05
    # Explicit Euler on the same problem diverges: the FMU says so (fmi2Error, "not
    # finite") and the plant reports a non-finite state, as every plant does, for the
    # run's divergence monitor to judge.
    fp = FmuPlant(fmu_light, Q_START, v0=np.full(6, 1.0), start_values={**sv, "integrator": 1})
    fp.setup(0)
    try:
        for k in range(1000):
            fp.step(k * DT_NS, DT_NS)
            if not np.isfinite(fp.outputs["q"]).all():
                break
    finally:
        fp.teardown()
    assert k < 999 and np.isnan(fp.outputs["q"]).all() and np.isnan(fp.outputs["v"]).all()
    assert any(NON_FINITE_MESSAGE in m and "fmi2Error" in m for m in fp.messages)


# ---- FMU state -----------------------------------------------------------------------------


def _slave(path, start):
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(
        guid=md.guid,
        unzipDirectory=extract(str(path)),
        modelIdentifier="ur10e",
        instanceName="s",
    )
    fmu.instantiate()
    for name, value in start.items():
        if isinstance(value, bool):
            fmu.setBoolean([vr[name]], [value])
        elif isinstance(value, int):
            fmu.setInteger([vr[name]], [value])
        else:
            fmu.setReal([vr[name]], [value])
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu, vr


def _advance(fmu, vr, k0, n):
    tau = [vr[f"tau[{i}]"] for i in range(1, 7)]
    outs = [vr[f"{p}[{i}]"] for p in ("q", "v", "tau_applied") for i in range(1, 7)]
    rows = []
    for k in range(k0, k0 + n):
        fmu.setReal(tau, list(torque(k)))
        fmu.doStep(k * 0.002, 0.002)
        rows.append(fmu.getReal(outs))
    return np.array(rows)


def test_fmu_state_round_trips_bit_identically(fmu_path):
    start = {
        **{f"q0[{i + 1}]": float(q) for i, q in enumerate(Q_START)},
        "friction": True,
        "noise": True,
        "seed": 3,
        "delay": 0.007,
    }
    fmu, vr = _slave(fmu_path, start)
    _advance(fmu, vr, 0, 50)
    state = fmu.getFMUstate()
    blob = fmu.serializeFMUstate(state)
    ahead = _advance(fmu, vr, 50, 60)
    fmu.setFMUstate(state)
    again = _advance(fmu, vr, 50, 60)
    assert np.array_equal(ahead, again)
    fmu.freeFMUstate(state)
    # in a fresh instance, from the bytes
    other, _ = _slave(fmu_path, {})
    st = other.deSerializeFMUstate(blob)
    other.setFMUstate(st)
    assert bytes(other.serializeFMUstate(st)) == bytes(blob)
    from_bytes = _advance(other, vr, 50, 60)
    assert np.array_equal(ahead, from_bytes)
    other.freeFMUstate(st)
    # the restored instance is at t = 0.22 s: a step from elsewhere is refused
    with pytest.raises(Exception, match="fmi2DoStep"):
        other.doStep(0.0, 0.002)
    for f in (fmu, other):
        f.terminate()
        f.freeInstance()


def test_instances_are_independent(fmu_path):
    """Two instances stepped in lockstep with different commands: each gives what it
    gives alone (no global state in the FMU)."""
    alone_a, _, _ = run(FmuPlant(fmu_path, Q_START), 100)
    alone_b, _, _ = run(FmuPlant(fmu_path, Q_START), 100, tau=lambda k: -torque(k))
    a, b = FmuPlant(fmu_path, Q_START), FmuPlant(fmu_path, Q_START)
    a.setup(0)
    b.setup(0)
    qa, qb = [], []
    for k in range(100):
        a.inputs["tau"][:] = torque(k)
        b.inputs["tau"][:] = -torque(k)
        a.step(k * DT_NS, DT_NS)
        b.step(k * DT_NS, DT_NS)
        qa.append(a.outputs["q"].copy())
        qb.append(b.outputs["q"].copy())
    a.teardown()
    b.teardown()
    assert np.array_equal(np.array(qa), alone_a) and np.array_equal(np.array(qb), alone_b)


# ---- FmuPlant: ports, port maps, errors --------------------------------------------------


def test_outputs_are_updated_in_place(fmu_path):
    """The output arrays are the plant's for good; a connected input buffer is read in
    place at every step."""
    fp = FmuPlant(fmu_path, Q_START)
    fp.setup(0)
    q = fp.outputs["q"]
    src = np.full(6, 2.0)
    fp.inputs["tau"] = src  # an upstream output buffer, connected
    fp.step(0, DT_NS)
    src[:] = -2.0
    fp.step(DT_NS, DT_NS)
    fp.teardown()
    ref, _, _ = run(FmuPlant(fmu_path, Q_START), 2, tau=lambda k: np.full(6, 2.0 - 4.0 * k))
    assert q is fp.outputs["q"] and np.array_equal(q, ref[-1])


def test_port_map_from_toml(fmu_path, tmp_path):
    """q and v swapped by a port map: outputs['q'] then reads the FMU's v."""
    toml = tmp_path / "ports.toml"
    toml.write_text(
        '[inputs]\ntau = "tau[{i}]"\n'
        '[outputs]\nq = ["v[1]", "v[2]", "v[3]", "v[4]", "v[5]", "v[6]"]\nv = "q[{i}]"\n'
    )
    pm = load_port_map(toml)
    fp = FmuPlant(fmu_path, Q_START, port_map=pm)
    fp.setup(0)
    fp.inputs["tau"][:] = 1.0
    fp.step(0, DT_NS)
    out_q, out_v = fp.outputs["q"].copy(), fp.outputs["v"].copy()
    fp.teardown()
    assert np.abs(out_v - Q_START).max() < 1e-3 and np.abs(out_q).max() > 1e-6
    assert np.abs(out_q).max() < 1.0
    bad = tmp_path / "bad.toml"
    bad.write_text("[outputs]\nposition = ['a']\n")
    with pytest.raises(FmuError, match=r"unknown outputs port\(s\) \['position'\]"):
        load_port_map(bad)


def _rezip(src, dst, drop=(), replace=None):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.namelist():
            if any(item.startswith(d) for d in drop):
                continue
            data = zin.read(item)
            if item == "modelDescription.xml" and replace:
                data = replace(data.decode()).encode()
            zout.writestr(item, data)
    return dst


def test_fmu_plant_errors(fmu_path, tmp_path):
    missing = tmp_path / "nope.fmu"
    with pytest.raises(FmuError, match=r"nope\.fmu' not found; build it with"):
        FmuPlant(missing, Q_START)
    text = tmp_path / "text.fmu"
    text.write_text("not a zip")
    with pytest.raises(FmuError, match=r"text\.fmu': not a zip archive"):
        FmuPlant(text, Q_START)
    no_md = _rezip(fmu_path, tmp_path / "nomd.fmu", drop=("modelDescription.xml",))
    with pytest.raises(FmuError, match=r"nomd\.fmu': no modelDescription\.xml"):
        FmuPlant(no_md, Q_START)
    v3 = _rezip(
        fmu_path,
        tmp_path / "v3.fmu",
        replace=lambda s: s.replace('fmiVersion="2.0"', 'fmiVersion="3.0"'),
    )
    with pytest.raises(FmuError, match=r"v3\.fmu': is FMI 3\.0; .* export it as FMI 2\.0"):
        FmuPlant(v3, Q_START)
    me = _rezip(
        fmu_path,
        tmp_path / "me.fmu",
        replace=lambda s: s.replace("<CoSimulation", "<ModelExchange").replace(
            "</CoSimulation>", "</ModelExchange>"
        ),
    )
    with pytest.raises(FmuError, match=r"me\.fmu': is Model Exchange only"):
        FmuPlant(me, Q_START)
    nobin = _rezip(fmu_path, tmp_path / "nobin.fmu", drop=("binaries/",))
    with pytest.raises(FmuError, match=r"nobin\.fmu': has no binary for linux64 .*fmpy compile"):
        FmuPlant(nobin, Q_START)
    with pytest.raises(
        FmuError, match=r"missing port variables joint_1, joint_2, .* give a port_map"
    ):
        FmuPlant(fmu_path, Q_START, port_map={"outputs": {"q": "joint_{i}"}})
    with pytest.raises(FmuError, match=r"no variable 'stiffness'"):
        FmuPlant(fmu_path, Q_START, start_values={"stiffness": 1.0})
    with pytest.raises(FmuError, match=r"tau_applied\[1\] is a continuous output"):
        FmuPlant(fmu_path, Q_START, start_values={"tau_applied[1]": 1.0})
    with pytest.raises(FmuError, match=r"start value integrator = 'rk4' is not a valid Integer"):
        FmuPlant(fmu_path, Q_START, start_values={"integrator": "rk4"})
    with pytest.raises(FmuError, match=r"start values \['q0\[2\]'\] clash with the q0"):
        FmuPlant(fmu_path, Q_START, start_values={"q0[2]": 0.0})


def test_fmu_plant_run_errors(fmu_path, caplog):
    # NaN command: the FMU rejects it with fmi2Error and a logged message
    fp = FmuPlant(fmu_path, Q_START)
    fp.setup(0)
    fp.inputs["tau"][:] = 0.0
    fp.step(0, DT_NS)
    fp.inputs["tau"][2] = float("nan")
    with pytest.raises(ComponentError) as e:
        fp.step(DT_NS, DT_NS)
    fp.teardown()
    msg = str(e.value)
    assert str(fmu_path) in msg and "fmi2SetReal returned fmi2Error at t = 0.002000 s" in msg
    assert "tau[3] = nan" in msg and "not finite" in msg
    assert e.value.t_ns == DT_NS
    # bad parameters fail at initialisation, with the FMU's reason
    fp = FmuPlant(fmu_path, Q_START, start_values={"internal_step": -1.0})
    with pytest.raises(ComponentError, match=r"initialisation failed .*internal_step = -1"):
        fp.setup(0)
    fp.teardown()
    # fmi2Warning is logged, not fatal; fmi2Discard is fatal
    fp = FmuPlant(fmu_path, Q_START)
    fp.setup(0)
    real_step = fp._do_step
    fp._do_step = lambda *a: (real_step(*a), 1)[1]
    with caplog.at_level(logging.WARNING, logger="twin.fmu"):
        fp.step(0, DT_NS)
    assert "fmi2DoStep returned fmi2Warning" in caplog.text
    fp._do_step = lambda *a: 2
    with pytest.raises(ComponentError, match=r"fmi2DoStep returned fmi2Discard at t = 0\.002"):
        fp.step(DT_NS, DT_NS)
    fp.teardown()


def test_fmu_messages_reach_their_own_plant_after_others_are_gone(fmu_path):
    """fmpy's logging proxy holds one Python logger per process: each plant's messages
    must still reach that plant, whichever plant was made last or has been freed (a
    logger per plant left the proxy pointing at freed memory: a segfault)."""
    import gc

    a, b = FmuPlant(fmu_path, Q_START), FmuPlant(fmu_path, Q_START)
    a.setup(0)
    b.setup(0)
    with pytest.raises(Exception, match="fmi2DoStep"):
        a._fmu.doStep(1.0, 0.002)  # the FMU is at t = 0: refused, and logged
    assert any("fmi2DoStep from t = 1" in m for m in a.messages)
    assert not any("fmi2DoStep" in m for m in b.messages)
    b.teardown()
    del b
    gc.collect()
    with pytest.raises(Exception, match="fmi2DoStep"):
        a._fmu.doStep(2.0, 0.002)
    assert any("fmi2DoStep from t = 2" in m for m in a.messages)
    # An instance on fmpy's own callbacks (not a plant) logs through the same proxy.
    other, _ = _slave(fmu_path, {})
    with pytest.raises(Exception, match="fmi2DoStep"):
        other.doStep(3.0, 0.002)
    a.teardown()
    other.terminate()
    other.freeInstance()
