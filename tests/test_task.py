"""The task (controller.task.Task) inside a run's configuration: one set of fields, files
as they always were, one description."""

import json

import pytest

from twin_cosim.controller.params import MpcParams
from twin_cosim.controller.provenance import TUNED_FOR
from twin_cosim.controller.run_config import RunConfig, describe_task, validate
from twin_cosim.controller.task import TASK_FIELDS, Task
from twin_cosim.twin.outcome import InputError

# config.json's key order, as files have had it since the first study (study.json and a
# parameter file's [provenance.task] hold the same table)
FILE_ORDER = [
    "plant", "trajectory", "size", "center", "duration", "stop_time", "plane", "tilt_deg",
    "mpc_rate", "plan_mode", "params", "mpc", "plant_step", "integrator", "start_values",
    "payload_mass", "twin", "seed", "mpc_latency",
]  # fmt: skip


def test_a_config_is_one_flat_table_in_files_and_reads_back_equal():
    config = RunConfig(
        task=Task("circle", 0.05, (-0.6, -0.1, 0.4), 12.0, "xz", 0.0),
        stop_time=3.0,
        params=MpcParams(Kp=2.0),
        seed=4,
    )
    d = config.to_dict()
    assert list(d) == FILE_ORDER
    assert (d["trajectory"], d["center"], d["plane"]) == ("circle", [-0.6, -0.1, 0.4], "xz")
    assert RunConfig.from_dict(json.loads(json.dumps(d))) == config
    assert RunConfig.from_dict({}) == RunConfig()  # absent fields: the defaults


def test_with_fields_changes_the_task_by_its_fields_names():
    config = RunConfig().with_fields(trajectory="square", center=[0.1, 0.2, 0.3], seed=7)
    assert config.task == Task(trajectory="square", center=(0.1, 0.2, 0.3))
    assert config.seed == 7 and config.stop_time is None
    assert config.end_time == 30.0  # the task's duration
    with pytest.raises(TypeError, match="colour"):
        RunConfig().with_fields(colour="red")


def test_the_gate_compares_every_task_field():
    assert set(TASK_FIELDS) == {"trajectory", "size", "center", "duration", "plane", "tilt_deg"}
    assert set(TASK_FIELDS) < set(TUNED_FOR)


def test_one_description_of_the_task():
    assert Task().describe() == "hexagon (side 0.1 m) in xy at (-0.69, -0.17, 0.45), 30 s"
    config = RunConfig(task=Task("circle", 0.05, tilt_deg=0.0), stop_time=2.0, payload_mass=1.5)
    assert describe_task(config) == (
        "circle (radius 0.05 m) in xy at (-0.69, -0.17, 0.45), 30 s, stop at 2 s, MPC 250 Hz "
        "(interpolate; 20 nodes x 2.5 ms, at most 10 iterations, th_stop 0.1), payload 1.5 kg"
    )


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"size": "big"}, "size must be a number, got 'big'"),
        ({"duration": float("nan")}, "duration must be a number"),
        ({"plane": 3}, "plane must be a name, got 3"),
        ({"center": (1.0, 2.0)}, r"center must be three numbers \(x, y, z in m\)"),
        ({"trajectory": "star"}, "star"),
    ],
)
def test_a_task_read_from_a_file_is_checked_field_by_field(fields, message):
    with pytest.raises(InputError, match=message) as e:
        validate(RunConfig.from_dict(fields))
    assert "\n" not in str(e.value)
