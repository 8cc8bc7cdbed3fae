"""The RTDE field names and their types, as Universal Robots' RTDE guide lists them.

Sources: Universal Robots, *Real-Time Data Exchange (RTDE) Guide* (the output and
input tables; e.g. the PolyScope manual's "Real-Time Data Exchange (RTDE)" page), and
the type table of Universal Robots' client library (``src/rtde/data_package.cpp`` of
UniversalRobots/Universal_Robots_Client_Library), which agrees with it. Written here
from those tables, not copied.

``OUTPUT_FIELDS``: what a client may ask for in CONTROL_PACKAGE_SETUP_OUTPUTS (the
robot lets a client read its input registers as outputs too, so they are in both);
``INPUT_FIELDS``: what it may write through CONTROL_PACKAGE_SETUP_INPUTS.
"""

from __future__ import annotations

# struct format characters per RTDE type (big-endian packing is the caller's '>').
TYPE_FORMAT = {
    "DOUBLE": "d",
    "UINT64": "Q",
    "UINT32": "I",
    "INT32": "i",
    "VECTOR6D": "6d",
    "VECTOR3D": "3d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
    "BOOL": "?",
    "UINT8": "B",
}
VECTOR_SIZE = {"VECTOR6D": 6, "VECTOR3D": 3, "VECTOR6INT32": 6, "VECTOR6UINT32": 6}

_V6 = "VECTOR6D"
OUTPUT_FIELDS: dict[str, str] = {
    "timestamp": "DOUBLE",
    "target_q": _V6,
    "target_qd": _V6,
    "target_qdd": _V6,
    "target_current": _V6,
    "target_moment": _V6,
    "actual_q": _V6,
    "actual_qd": _V6,
    "actual_current": _V6,
    "actual_current_window": _V6,
    "actual_current_as_torque": _V6,
    "joint_control_output": _V6,
    "actual_TCP_pose": _V6,
    "actual_TCP_speed": _V6,
    "actual_TCP_force": _V6,
    "target_TCP_pose": _V6,
    "target_TCP_speed": _V6,
    "actual_digital_input_bits": "UINT64",
    "joint_temperatures": _V6,
    "actual_execution_time": "DOUBLE",
    "robot_mode": "INT32",
    "joint_mode": "VECTOR6INT32",
    "safety_mode": "INT32",
    "safety_status": "INT32",
    "actual_tool_accelerometer": "VECTOR3D",
    "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE",
    "actual_momentum": "DOUBLE",
    "actual_main_voltage": "DOUBLE",
    "actual_robot_voltage": "DOUBLE",
    "actual_robot_current": "DOUBLE",
    "actual_joint_voltage": _V6,
    "actual_digital_output_bits": "UINT64",
    "runtime_state": "UINT32",
    "elbow_position": "VECTOR3D",
    "elbow_velocity": "VECTOR3D",
    "robot_status_bits": "UINT32",
    "safety_status_bits": "UINT32",
    "analog_io_types": "UINT32",
    "standard_analog_input0": "DOUBLE",
    "standard_analog_input1": "DOUBLE",
    "standard_analog_output0": "DOUBLE",
    "standard_analog_output1": "DOUBLE",
    "io_current": "DOUBLE",
    "euromap67_input_bits": "UINT32",
    "euromap67_output_bits": "UINT32",
    "euromap67_24V_voltage": "DOUBLE",
    "euromap67_24V_current": "DOUBLE",
    "tool_mode": "UINT32",
    "tool_analog_input_types": "UINT32",
    "tool_analog_input0": "DOUBLE",
    "tool_analog_input1": "DOUBLE",
    "tool_output_voltage": "INT32",
    "tool_output_current": "DOUBLE",
    "tool_temperature": "DOUBLE",
    "tcp_force_scalar": "DOUBLE",
    "output_bit_registers0_to_31": "UINT32",
    "output_bit_registers32_to_63": "UINT32",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "payload": "DOUBLE",
    "payload_cog": "VECTOR3D",
    "payload_inertia": _V6,
    "script_control_line": "UINT32",
    "ft_raw_wrench": _V6,
    "joint_position_deviation_ratio": "DOUBLE",
    "collision_detection_ratio": "DOUBLE",
    "time_scale_source": "INT32",
    "tcp_offset": _V6,
}
for _i in range(64, 128):
    OUTPUT_FIELDS[f"output_bit_register_{_i}"] = "BOOL"
    OUTPUT_FIELDS[f"input_bit_register_{_i}"] = "BOOL"
for _i in range(48):
    OUTPUT_FIELDS[f"output_int_register_{_i}"] = "INT32"
    OUTPUT_FIELDS[f"output_double_register_{_i}"] = "DOUBLE"
    OUTPUT_FIELDS[f"input_int_register_{_i}"] = "INT32"
    OUTPUT_FIELDS[f"input_double_register_{_i}"] = "DOUBLE"

INPUT_FIELDS: dict[str, str] = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "tool_output_mode": "UINT8",
    "tool_digital_output0_mode": "UINT8",
    "tool_digital_output1_mode": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": _V6,
    "payload": "DOUBLE",
    "payload_cog": "VECTOR3D",
    "payload_inertia": _V6,
}
for _i in range(64, 128):
    INPUT_FIELDS[f"input_bit_register_{_i}"] = "BOOL"
for _i in range(48):
    INPUT_FIELDS[f"input_int_register_{_i}"] = "INT32"
    INPUT_FIELDS[f"input_double_register_{_i}"] = "DOUBLE"
del _i


def zero_value(rtde_type: str) -> object:
    """The value of a field nobody set: zeros of its type."""
    n = VECTOR_SIZE.get(rtde_type)
    if n is not None:
        return (0.0,) * n if rtde_type.endswith("D") else (0,) * n
    if rtde_type == "DOUBLE":
        return 0.0
    if rtde_type == "BOOL":
        return False
    return 0
