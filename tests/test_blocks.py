import json

import numpy as np
import pytest
from twin_support import Q_START

from twin_cosim.cli import main
from twin_cosim.twin.blocks import DelayBlock, NoiseBlock
from twin_cosim.twin.component import Component
from twin_cosim.twin.friction import FrictionParams
from twin_cosim.twin.master import Execution
from twin_cosim.twin.plants.factory import friction_start_values
from twin_cosim.twin.plants.fmu_plant import FmuPlant
from twin_cosim.twin.plants.pinocchio_plant import PinocchioPlant
from twin_cosim.twin.twin_config import TwinConfig, load_twin_config


class TorqueSource(Component):
    """A torque profile: a 2 N m step on wrist_1 at 0.1 s, a sinusoid on the shoulder."""

    name = "source"

    def __init__(self):
        super().__init__()
        self.outputs = {"tau": np.zeros(6)}

    def step(self, t_ns, dt_ns):
        t = t_ns * 1e-9
        self.outputs["tau"][:] = 0.0
        self.outputs["tau"][3] = 2.0 if t >= 0.1 else 0.0
        self.outputs["tau"][0] = 5.0 * np.sin(2 * np.pi * t)


class Probe(Component):
    name = "probe"

    def __init__(self, plant):
        super().__init__()
        self.plant = plant
        self.qs = []

    def step(self, t_ns, dt_ns):
        self.qs.append(self.plant.outputs["q"].copy())


def drive(plant, delay=0.0, seconds=1.0):
    ex = Execution(0.002)
    src = ex.add(TorqueSource(), 500.0)
    out = src, "tau"
    if delay:
        blk = ex.add(DelayBlock(6, delay, 0.002), 500.0)
        ex.connect(src, "tau", blk, "u")
        out = blk, "y"
    ex.add(plant, 500.0)
    ex.connect(*out, plant, "tau")
    probe = ex.add(Probe(plant), 500.0)
    ex.run(seconds)
    return np.array(probe.qs)


def test_delay_shifts_the_response_by_the_delay(robot):
    plain = drive(PinocchioPlant(robot, Q_START))
    delayed = drive(PinocchioPlant(robot, Q_START), delay=0.004)
    # q under a 4 ms delay is q without it, two 2 ms steps later (to rounding: the two
    # extra zero-torque steps at the start hold the arm to 1e-16).
    np.testing.assert_allclose(delayed[2:], plain[:-2], rtol=0, atol=1e-12)
    assert np.abs(delayed[3:] - plain[2:-1]).max() > 1e-6  # one step off is visibly wrong
    assert np.abs(plain[-1] - Q_START).max() > 1e-3  # the arm did move


def test_noise_block_is_seeded_and_has_its_std():
    def sample(seed):
        ex = Execution(0.002)

        class Zero(Component):
            name = "zero"

            def __init__(self):
                super().__init__()
                self.outputs = {"q": np.zeros(6), "v": np.zeros(6)}

            def step(self, t_ns, dt_ns):
                pass

        z = ex.add(Zero(), 500.0)
        nb = ex.add(NoiseBlock(6, 2e-5, 1e-3, seed), 500.0)
        ex.connect(z, "q", nb, "q")
        ex.connect(z, "v", nb, "v")
        probe = ex.add(Probe(nb), 500.0)
        ex.run(4.0)
        return np.array(probe.qs)

    a, b = sample(3), sample(3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, sample(4))
    assert a.std() == pytest.approx(2e-5, rel=0.05)
    assert abs(a.mean()) < 2e-6


def test_pinocchio_friction_matches_the_fmu(robot, fmu_path):
    f = FrictionParams(compensation=False)
    pin_q = drive(PinocchioPlant(robot, Q_START, friction=f), seconds=1.0)
    fmu = FmuPlant(fmu_path, Q_START, optional_start_values=friction_start_values(f))
    fmu_q = drive(fmu, seconds=1.0)
    fmu.teardown()
    np.testing.assert_allclose(pin_q, fmu_q, atol=1e-9)
    free = drive(PinocchioPlant(robot, Q_START), seconds=1.0)
    assert np.abs(free - pin_q).max() > 1e-3  # friction changed the motion


def test_viscous_friction_decays_a_joint_at_the_implicit_rate(robot):
    # No torque, no Coulomb: v_{n+1} = M (M + h b)^-1 v_n for each 1 ms internal step
    # (the plant's implicit update); at the tool-down pose, start wrist_3 spinning.
    b = 20.0
    f = FrictionParams(viscous=(b,) * 6, coulomb=(0.0,) * 6, compensation=False)
    plant = PinocchioPlant(robot, Q_START, v0=np.array([0, 0, 0, 0, 0, 1.0]), friction=f)
    plant.setup(0)
    import pinocchio as pin

    h = 0.001
    v = plant.outputs["v"].copy()
    q = plant.outputs["q"].copy()
    for _ in range(2):  # one 2 ms step = two internal steps; reproduce them by hand
        M = pin.crba(robot.model, robot.create_data(), q)
        M = np.triu(M) + np.triu(M, 1).T
        c = pin.nonLinearEffects(
            robot.model, robot.create_data(), q, v
        ) - pin.computeGeneralizedGravity(robot.model, robot.create_data(), q)
        v = np.linalg.solve(M + h * b * np.eye(6), M @ v - h * c)
        q = q + h * v
    plant.step(0, 2_000_000)
    np.testing.assert_allclose(plant.outputs["v"], v, atol=1e-12)
    # ...and over a second the spin decays at about exp(-b t / M_66) without blowing up.
    for k in range(1, 500):
        plant.step(k * 2_000_000, 2_000_000)
    assert np.all(np.isfinite(plant.outputs["v"]))
    assert abs(plant.outputs["v"][5]) < 1e-3


def test_twin_file_and_cli_flags(tmp_path, capsys):
    f = tmp_path / "twin.toml"
    f.write_text("[friction]\nviscous = [1, 1, 1, 0.5, 0.5, 0.5]\n[delay]\nseconds = 0.004\n")
    cfg = load_twin_config(f)
    assert cfg.friction.viscous[3] == 0.5 and cfg.delay == 0.004 and cfg.noise is None
    assert TwinConfig.from_dict(cfg.to_dict()) == cfg
    out = tmp_path / "run"
    rc = main(
        ["run", "--twin", str(f), "--noise", "--stop-time", "0.5", "--quiet", "--out", str(out)]
    )
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["twin"]["delay"] == {"seconds": 0.004} and "noise" in s["twin"]
    assert s["twin"]["friction"]["viscous"] == [1, 1, 1, 0.5, 0.5, 0.5]
    f.write_text("[friction]\nviscosity = 3\n")
    assert (
        main(
            ["run", "--twin", str(f), "--stop-time", "0.5", "--quiet", "--out", str(tmp_path / "x")]
        )
        == 2
    )
    assert "unknown key 'viscosity'" in capsys.readouterr().err
    assert (
        main(
            [
                "run",
                "--delay",
                "0.003",
                "--stop-time",
                "0.5",
                "--quiet",
                "--out",
                str(tmp_path / "x"),
            ]
        )
        == 2
    )
    assert "not a whole number of 2 ms" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


# ---- one delay and noise semantics: the master's blocks and the FMU's parameters --------


@pytest.mark.parametrize("delay", [0.001, 0.003, 0.004, 0.007])
def test_fmu_delay_means_what_the_delay_block_means(robot, fmu_path, delay):
    """A delay d shifts the command by round(d / period) periods (half to even: 1 ms at
    2 ms is no delay, 3 ms is two periods), zeros before: block and FMU parameter alike."""
    blocked = drive(PinocchioPlant(robot, Q_START), delay=delay)
    fmu = FmuPlant(fmu_path, Q_START, start_values={"delay": delay})
    own = drive(fmu)
    fmu.teardown()
    np.testing.assert_allclose(own, blocked, rtol=0, atol=1e-12)
    shift = round(delay / 0.002)
    plain = drive(PinocchioPlant(robot, Q_START))
    if shift:
        np.testing.assert_allclose(own[shift:], plain[:-shift], rtol=0, atol=1e-12)
        np.testing.assert_allclose(own[:shift], np.tile(Q_START, (shift, 1)), atol=1e-14)
    else:
        np.testing.assert_allclose(own, plain, rtol=0, atol=1e-12)


def test_noise_defaults_are_one_set(fmu_path):
    """The FMU's noise_q_std / noise_v_std start values are twin.twin_config.NoiseParams'."""
    from fmpy import read_model_description

    from twin_cosim.twin.twin_config import NoiseParams

    start = {v.name: v.start for v in read_model_description(str(fmu_path)).modelVariables}
    assert float(start["noise_q_std"]) == NoiseParams().q_std
    assert float(start["noise_v_std"]) == NoiseParams().v_std
    assert start["noise"] == "false"  # off unless asked for, as in the master


def test_fmu_noise_is_on_the_measured_q_and_v_only(fmu_path):
    """Like NoiseBlock: q and v outputs carry N(0, std^2), fresh each step; the dynamics
    (tau_applied, the tool position) see the true state."""
    sv = {"noise": True, "noise_q_std": 1e-3, "noise_v_std": 1e-2, "seed": 5}
    noisy, clean = FmuPlant(fmu_path, Q_START, start_values=sv), FmuPlant(fmu_path, Q_START)
    rows = []
    for p in (noisy, clean):
        p.setup(0)
        for k in range(200):
            p.step(k * 2_000_000, 2_000_000)
        rows.append({k: v.copy() for k, v in p.outputs.items()})
        p.teardown()
    n, c = rows
    assert np.abs(n["q"] - c["q"]).max() > 1e-4 and np.abs(n["v"] - c["v"]).max() > 1e-3
    np.testing.assert_array_equal(n["tau_applied"], c["tau_applied"])
