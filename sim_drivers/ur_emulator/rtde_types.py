"""RTDE field names, their wire types and struct codes (protocol v2, big-endian).

The client (ur_rtde) decodes incoming data with its own name -> type table, so the types here
must match it exactly (ur-rtde-notes.md section 1.4-1.5).  ``output_type(name, version)`` and
``input_type(name)`` return the RTDE type name or None when the controller does not know it
(the setup reply then says NOT_FOUND).
"""

from __future__ import annotations

import re

#: RTDE type name -> (struct code without byte-order prefix, number of values)
TYPE_CODES: dict[str, tuple[str, int]] = {
    "BOOL": ("?", 1),
    "UINT8": ("B", 1),
    "UINT32": ("I", 1),
    "INT32": ("i", 1),
    "UINT64": ("Q", 1),
    "DOUBLE": ("d", 1),
    "VECTOR3D": ("3d", 3),
    "VECTOR6D": ("6d", 6),
    "VECTOR6INT32": ("6i", 6),
    "VECTOR6UINT32": ("6I", 6),
}

_OUTPUTS: dict[str, str] = {
    "timestamp": "DOUBLE",
    "target_q": "VECTOR6D", "target_qd": "VECTOR6D", "target_qdd": "VECTOR6D",
    "target_current": "VECTOR6D", "target_moment": "VECTOR6D",
    "actual_q": "VECTOR6D", "actual_qd": "VECTOR6D", "actual_current": "VECTOR6D",
    "actual_current_window": "VECTOR6D",
    "joint_control_output": "VECTOR6D",
    "actual_TCP_pose": "VECTOR6D", "actual_TCP_speed": "VECTOR6D", "actual_TCP_force": "VECTOR6D",
    "target_TCP_pose": "VECTOR6D", "target_TCP_speed": "VECTOR6D",
    "actual_digital_input_bits": "UINT64", "actual_digital_output_bits": "UINT64",
    "joint_temperatures": "VECTOR6D",
    "actual_execution_time": "DOUBLE",
    "robot_mode": "INT32", "joint_mode": "VECTOR6INT32", "safety_mode": "INT32",
    "safety_status": "INT32",
    "actual_tool_accelerometer": "VECTOR3D",
    "speed_scaling": "DOUBLE", "target_speed_fraction": "DOUBLE",
    "actual_momentum": "DOUBLE", "actual_main_voltage": "DOUBLE",
    "actual_robot_voltage": "DOUBLE", "actual_robot_current": "DOUBLE",
    "actual_joint_voltage": "VECTOR6D",
    "runtime_state": "UINT32",
    "elbow_position": "VECTOR3D", "elbow_velocity": "VECTOR3D",
    "robot_status_bits": "UINT32", "safety_status_bits": "UINT32",
    "analog_io_types": "UINT32",
    "standard_analog_input0": "DOUBLE", "standard_analog_input1": "DOUBLE",
    "standard_analog_output0": "DOUBLE", "standard_analog_output1": "DOUBLE",
    "io_current": "DOUBLE", "euromap67_input_bits": "UINT32", "euromap67_output_bits": "UINT32",
    "tool_mode": "UINT32", "tool_analog_input_types": "UINT32",
    "tool_analog_input0": "DOUBLE", "tool_analog_input1": "DOUBLE",
    "tool_output_voltage": "INT32", "tool_output_current": "DOUBLE", "tool_temperature": "DOUBLE",
    "tcp_force_scalar": "DOUBLE",
    "output_bit_registers0_to_31": "UINT32", "output_bit_registers32_to_63": "UINT32",
    "input_bit_registers0_to_31": "UINT32", "input_bit_registers32_to_63": "UINT32",
    "ft_raw_wrench": "VECTOR6D",
    "payload": "DOUBLE", "payload_cog": "VECTOR3D", "payload_inertia": "VECTOR6D",
    "script_control_line": "UINT32",
}

_INPUTS: dict[str, str] = {
    "speed_slider_mask": "UINT32", "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8", "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8", "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8", "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8", "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE", "standard_analog_output_1": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32", "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": "VECTOR6D",
}

_REGISTER = re.compile(r"^(input|output)_(int|double|bit)_register_(\d+)$")


def _register(name: str) -> tuple[str, str, int] | None:
    """('input'|'output', 'int'|'double'|'bit', index) for a register name, else None."""
    m = _REGISTER.match(name)
    if not m:
        return None
    direction, kind, idx = m.group(1), m.group(2), int(m.group(3))
    if kind == "bit":
        ok = 64 <= idx <= 127
    else:
        ok = 0 <= idx <= 47
    return (direction, kind, idx) if ok else None


def _version_ok(name: str, version: tuple[int, int]) -> bool:
    """Fields that only newer controllers know (ur-rtde-notes.md 1.5)."""
    major, minor = version
    if name == "ft_raw_wrench":
        return major >= 5 and minor >= 9
    if name in ("payload", "payload_cog"):
        return (major == 3 and minor >= 11) or (major >= 5 and minor >= 5)
    if name == "payload_inertia":
        return (major == 3 and minor >= 15) or (major >= 5 and minor >= 11)
    return True


def output_type(name: str, version: tuple[int, int]) -> str | None:
    reg = _register(name)
    if reg is not None:
        return {"int": "INT32", "double": "DOUBLE", "bit": "BOOL"}[reg[1]]
    t = _OUTPUTS.get(name)
    if t is None or not _version_ok(name, version):
        return None
    return t


def input_type(name: str) -> str | None:
    reg = _register(name)
    if reg is not None:
        if reg[0] != "input":
            return None
        return {"int": "INT32", "double": "DOUBLE", "bit": "BOOL"}[reg[1]]
    return _INPUTS.get(name)


def register_of(name: str) -> tuple[str, str, int] | None:
    return _register(name)


def struct_format(types: list[str]) -> str:
    """The big-endian struct format of a recipe's values (without the recipe-id byte)."""
    return ">" + "".join(TYPE_CODES[t][0] for t in types)
