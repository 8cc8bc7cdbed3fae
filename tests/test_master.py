import numpy as np
import pyarrow.parquet as pq
import pytest

from twin_cosim.twin.component import Component, StopSimulation
from twin_cosim.twin.master import Execution
from twin_cosim.twin.observers import DivergenceMonitor, TimeSeriesRecorder
from twin_cosim.twin.timebase import period_steps


class Counter(Component):
    def __init__(self, name):
        super().__init__()
        self.name = name
        self.calls = []
        self.outputs = {"n": np.zeros(1)}
        self.inputs = {"x": np.zeros(1)}

    def step(self, t_ns, dt_ns):
        self.calls.append((t_ns, dt_ns))
        self.outputs["n"][0] += 1


def test_multi_rate_in_integer_ticks():
    ex = Execution(0.002)
    comps = {hz: ex.add(Counter(f"c{hz}"), hz) for hz in (500.0, 250.0, 125.0)}
    out = ex.run(1.0)
    assert out.steps == 500 and out.t_end_ns == 1_000_000_000
    for hz, c in comps.items():
        assert len(c.calls) == int(hz)
        period = round(1e9 / hz)
        assert [t for t, _ in c.calls] == [k * period for k in range(int(hz))]
        assert {dt for _, dt in c.calls} == {period}


def test_periods_of_a_large_common_multiple_step_at_their_own_rates():
    """Periods of 999 and 1000 base steps (their slots built as met, not a table of
    999000): each part steps at its own ticks, in order, the observer at every tick."""
    from twin_cosim.twin.master import Observer

    ex = Execution(0.002)
    parts = [ex.add(Counter(f"c{p}"), 500.0 / p) for p in (1000, 999, 1)]
    ticks = []

    class Ticks(Observer):
        def observe(self, t_ns):
            ticks.append(t_ns)

    ex.observe(Ticks(), 500.0)
    assert ex.run(4.0).steps == 2000
    for c, p in zip(parts, (1000, 999, 1)):
        assert [t for t, _ in c.calls] == [k * 2_000_000 for k in range(0, 2000, p)]
    assert ticks == [k * 2_000_000 for k in range(2000)]


def test_rates_must_divide_the_base_step():
    assert period_steps(125.0, 2_000_000) == 4
    with pytest.raises(ValueError, match="not a whole multiple"):
        period_steps(300.0, 2_000_000)
    with pytest.raises(ValueError, match="not a whole multiple"):
        Execution(0.002).add(Counter("c"), 1000.0)


def test_connections_share_buffers_and_order_is_gauss_seidel():
    ex = Execution(0.002)
    a, b = Counter("a"), Counter("b")
    ex.add(a, 500.0)
    seen = []

    class Reader(Counter):
        def step(self, t_ns, dt_ns):
            seen.append(self.inputs["x"][0])

    r = Reader("r")
    ex.add(r, 500.0)
    ex.add(b, 500.0)
    ex.connect(a, "n", r, "x")
    assert r.inputs["x"] is a.outputs["n"]
    ex.run(0.01)
    assert seen == [1.0, 2.0, 3.0, 4.0, 5.0]  # r sees a's output of the same step
    with pytest.raises(KeyError, match="no output 'zz'"):
        ex.connect(a, "zz", r, "x")


def test_stop_simulation_and_recorder_keeps_what_it_had(tmp_path):
    ex = Execution(0.002)
    c = ex.add(Counter("c"), 500.0)

    class Stopper(Counter):
        def step(self, t_ns, dt_ns):
            if t_ns >= 100_000_000:
                raise StopSimulation("enough", t_ns, "diverged")

    ex.add(Stopper("s"), 500.0)
    rec = ex.observe(
        TimeSeriesRecorder({"n": (c.outputs["n"], ["n"])}, tmp_path / "ts.parquet", chunk_rows=16),
        500.0,
    )
    out = ex.run(1.0)
    assert out.stopped is not None and out.stopped.code == "diverged"
    assert out.t_end_ns == 100_000_000
    table = pq.read_table(tmp_path / "ts.parquet").to_pandas()
    assert len(table) == 50  # samples at 0..98 ms, flushed in chunks of 16 and the rest
    np.testing.assert_allclose(table["t"], np.arange(50) * 0.002)
    np.testing.assert_array_equal(table["n"], np.arange(1, 51))
    np.testing.assert_array_equal(rec.array()[:, 1], np.arange(1, 51))


def test_csv_recorder_and_decimation(tmp_path):
    ex = Execution(0.002)
    c = ex.add(Counter("c"), 500.0)
    ex.observe(
        TimeSeriesRecorder({"n": (c.outputs["n"], ["n"])}, tmp_path / "ts.csv", chunk_rows=7), 50.0
    )
    ex.run(1.0)
    data = np.loadtxt(tmp_path / "ts.csv", delimiter=",", skiprows=1)
    assert data.shape == (50, 2)
    np.testing.assert_array_equal(data[:, 1], 1 + 10 * np.arange(50))


def test_divergence_monitor():
    q, v, sat = np.zeros(6), np.zeros(6), np.zeros(1)
    lim = np.full(6, 1.0)
    mon = DivergenceMonitor(q, v, -lim, lim, sat, max_saturation=0.01, sample_period=0.002)
    mon.observe(0)
    q[2] = 1.5
    with pytest.raises(StopSimulation, match="joint elbow left its position limits"):
        mon.observe(2_000_000)
    q[2] = 0.0
    v[0] = np.nan
    with pytest.raises(StopSimulation, match="not finite"):
        mon.observe(4_000_000)
    v[0] = 0.0
    sat[0] = 1.0
    for k in range(4):
        mon.observe(k)
    with pytest.raises(StopSimulation, match="torque saturated for 5"):
        mon.observe(5)
