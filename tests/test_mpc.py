import crocoddyl
import numpy as np
import pinocchio as pin
import pytest
from twin_support import Q_START

from twin_cosim.controller.mpc import TorqueMpc
from twin_cosim.controller.mpc_config import MpcConfig
from twin_cosim.controller.params import MpcParams
from twin_cosim.controller.trajectories import make_trajectory


@pytest.fixture()
def mpc(robot):
    return TorqueMpc(robot, make_trajectory("hexagon", duration=30.0))


def test_problem_is_the_papers(mpc, robot):
    p = mpc.problem
    assert p.T == 20
    m0 = p.runningModels[0]
    assert isinstance(m0, crocoddyl.IntegratedActionModelEuler)
    assert m0.dt == pytest.approx(0.0025)
    costs = m0.differential.costs.costs
    w = MpcParams()
    weights = {name: costs[name].weight for name in costs.todict()}
    assert weights == {
        "pos": w.w_pos,
        "rot": 2 * w.w_rot,
        "tau": w.w_tau,
        "v": w.w_v,
        "lim_tau": w.w_lim_tau,
        "lim_x": w.w_lim_x,
    }
    term = p.terminalModel.differential.costs.costs
    assert list(term.todict()) == ["pos"] and term["pos"].weight == w.w_pos
    assert p.terminalModel.dt == 0.0
    assert mpc.config.max_iter == 10


def test_solve_with_frame_residuals_and_references_per_node(mpc, robot):
    # pin 4.1 with crocoddyl 3.2.1 segfaults here (NOTES.md): this must simply run.
    x = np.concatenate([Q_START, np.zeros(6)])
    t = 1.234
    sol = mpc.solve(t, x)
    assert np.isfinite(sol.cost) and sol.xs.shape == (21, 12) and sol.us.shape == (20, 6)
    p_ref, _ = mpc.trajectory.sample(t + 0.0025 * np.arange(21))
    for i in range(20):
        res = mpc.problem.runningModels[i].differential.costs.costs["pos"].cost.residual
        np.testing.assert_array_equal(res.reference, p_ref[i])
    term = mpc.problem.terminalModel.differential.costs.costs["pos"].cost.residual
    np.testing.assert_array_equal(term.reference, p_ref[20])
    np.testing.assert_array_equal(sol.xs[0], x)


def test_cost_is_reported_in_the_formulas_units(mpc):
    # Crocoddyl's quadratic activation is 1/2 |r|^2: the formula's cost is twice it.
    x = np.concatenate([Q_START, np.zeros(6)])
    sol = mpc.solve(0.0, x)
    assert sol.cost == pytest.approx(2.0 * mpc.solver.cost, rel=1e-15)
    # And recomputing the position term by hand from the plan agrees.
    m, d = mpc.robot.model, mpc.robot.create_data()
    p_ref, _ = mpc.trajectory.sample(0.0025 * np.arange(21))
    pin.framesForwardKinematics(m, d, sol.xs[20][:6])
    e = d.oMf[mpc.robot.tool_id].translation - p_ref[20]
    term_data = mpc.problem.terminalData.differential.costs.costs["pos"]
    # Cost data hold the unweighted 1/2 |r|^2; the sum applies the weight w_pos_N = w_pos.
    assert 2.0 * term_data.cost == pytest.approx(e @ e, rel=1e-9)
    assert mpc.problem.terminalData.cost == pytest.approx(1e5 * term_data.cost, rel=1e-12)


class CountSteps(crocoddyl.CallbackAbstract):
    def __init__(self):
        crocoddyl.CallbackAbstract.__init__(self)
        self.n = 0

    def __call__(self, solver):
        self.n += 1


def test_iterations_count_newton_steps_and_warm_start_helps(robot):
    traj = make_trajectory("hexagon", duration=30.0)
    mpc = TorqueMpc(robot, traj, config=MpcConfig(th_stop=1e-9))
    x = np.concatenate([Q_START, np.zeros(6)])
    cold = mpc.solve(0.0, x)
    counter = CountSteps()
    mpc.solver.setCallbacks([counter])
    # The plan's own state 4 ms later: a warm start that is almost the answer.
    x1 = cold.xs[1] + 0.6 * (cold.xs[2] - cold.xs[1])
    warm = mpc.solve(0.004, x1)
    assert warm.iterations == counter.n
    assert warm.iterations < cold.iterations
    assert warm.iterations <= 10


def test_max_iterations_is_respected(robot):
    mpc = TorqueMpc(robot, make_trajectory(), config=MpcConfig(max_iter=2, th_stop=1e-12))
    sol = mpc.solve(0.0, np.concatenate([Q_START, np.zeros(6)]))
    assert sol.iterations == 2 and not sol.converged


def test_the_thread_count_changes_the_speed_not_the_numbers(robot):
    """Crocoddyl's threads split calc/calcDiff over the nodes: the same plan to 1e-12."""
    traj = make_trajectory("hexagon", duration=30.0)
    x = np.concatenate([Q_START, np.zeros(6)])
    plans = []
    for threads in (1, 2):
        mpc = TorqueMpc(robot, traj, config=MpcConfig(nthreads=threads))
        assert mpc.problem.nthreads == threads
        for k in range(5):  # warm-started calls along the path
            sol = mpc.solve(k * 0.004, x)
        plans.append(sol)
    np.testing.assert_allclose(plans[0].us, plans[1].us, rtol=0, atol=1e-12)
    np.testing.assert_allclose(plans[0].xs, plans[1].xs, rtol=0, atol=1e-12)
    assert MpcConfig().nthreads == 1  # the default that survives a busy machine


def test_the_shifted_warm_start_is_read_once_per_shift(robot):
    mpc = TorqueMpc(robot, make_trajectory("hexagon", duration=30.0))
    i0, i1, frac = mpc._shift_weights(1.6)
    assert mpc._shift_weights(1.6)[0] is i0  # cached: the MPC's period repeats
    # node i reads the previous plan at i + 1.6, the last node held
    np.testing.assert_array_equal(i0[:3], [1, 2, 3])
    np.testing.assert_allclose(frac[:3, 0], [0.6, 0.6, 0.6], atol=1e-12)
    assert i0[-1] == 18 and i1[-1] == 19 and frac[-1, 0] == 1.0


def test_th_stop_is_crocoddyls_expected_improvement(robot):
    """What th_stop is compared with in Crocoddyl 3.2.1 (controller/mpc.py's comment):
    the expected cost reduction of a full step, |d1 + d2/2|, not the sum of |Q_u|^2."""
    m = TorqueMpc(robot, make_trajectory(), config=MpcConfig(max_iter=3, th_stop=1e-12))
    x = np.concatenate([Q_START, np.zeros(6)])
    for k in range(3):
        m.solve(0.004 * k, x)
        d = np.asarray(m.solver.expectedImprovement())
        assert m.solver.stop == pytest.approx(abs(d[0] + 0.5 * d[1]), rel=1e-9)
        qu2 = sum(float(np.sum(np.asarray(q) ** 2)) for q in m.solver.Qu)
        assert qu2 < 1e-2 * m.solver.stop
