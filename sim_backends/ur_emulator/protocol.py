"""RTDE protocol v2 as a UR controller speaks it on port 30004: message framing, the variable
type table, and packing of data packages.

Framing: every message is ``uint16 size (header included) | uint8 type | payload``, big-endian.
The client (ur_rtde) decodes data packages with its *own* type table and ignores the types the
server announces, so the types below are those of the UR RTDE guide that ur_rtde also uses
(e.g. ``actual_digital_input_bits`` UINT64, ``runtime_state`` UINT32); a mismatch shifts every
later field of the package.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

# message types
REQUEST_PROTOCOL_VERSION = 86  # 'V'
GET_URCONTROL_VERSION = 118  # 'v'
TEXT_MESSAGE = 77  # 'M'
DATA_PACKAGE = 85  # 'U'
CONTROL_PACKAGE_SETUP_OUTPUTS = 79  # 'O'
CONTROL_PACKAGE_SETUP_INPUTS = 73  # 'I'
CONTROL_PACKAGE_START = 83  # 'S'
CONTROL_PACKAGE_PAUSE = 80  # 'P'

MESSAGE_NAMES = {
    REQUEST_PROTOCOL_VERSION: "REQUEST_PROTOCOL_VERSION",
    GET_URCONTROL_VERSION: "GET_URCONTROL_VERSION",
    TEXT_MESSAGE: "TEXT_MESSAGE", DATA_PACKAGE: "DATA_PACKAGE",
    CONTROL_PACKAGE_SETUP_OUTPUTS: "SETUP_OUTPUTS", CONTROL_PACKAGE_SETUP_INPUTS: "SETUP_INPUTS",
    CONTROL_PACKAGE_START: "START", CONTROL_PACKAGE_PAUSE: "PAUSE",
}

HEADER = struct.Struct(">HB")

# RTDE type name -> (struct format, number of values)
TYPE_FORMATS: dict[str, tuple[str, int]] = {
    "BOOL": ("?", 1),
    "UINT8": ("B", 1),
    "UINT32": ("I", 1),
    "UINT64": ("Q", 1),
    "INT32": ("i", 1),
    "DOUBLE": ("d", 1),
    "VECTOR3D": ("3d", 3),
    "VECTOR6D": ("6d", 6),
    "VECTOR6INT32": ("6i", 6),
    "VECTOR6UINT32": ("6I", 6),
}

# UR safety / robot / runtime enumerations (as the controller reports them)
ROBOT_MODE = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING",
              3: "POWER_OFF", 4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING",
              8: "UPDATING_FIRMWARE"}
SAFETY_MODE = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY",
               5: "SAFEGUARD_STOP", 6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP",
               8: "VIOLATION", 9: "FAULT", 10: "VALIDATE_JOINT_ID", 11: "UNDEFINED_SAFETY_MODE"}
RUNTIME_STATE = {0: "STOPPING", 1: "STOPPED", 2: "PLAYING", 3: "PAUSING", 4: "PAUSED",
                 5: "RESUMING"}

# safety_status_bits
SAFETY_BIT_NORMAL = 0
SAFETY_BIT_REDUCED = 1
SAFETY_BIT_PROTECTIVE_STOPPED = 2
SAFETY_BIT_RECOVERY = 3
SAFETY_BIT_SAFEGUARD_STOPPED = 4
SAFETY_BIT_SYSTEM_EMERGENCY_STOPPED = 5
SAFETY_BIT_ROBOT_EMERGENCY_STOPPED = 6
SAFETY_BIT_EMERGENCY_STOPPED = 7
# robot_status_bits
ROBOT_BIT_POWER_ON = 0
ROBOT_BIT_PROGRAM_RUNNING = 1


def _build_output_types() -> dict[str, str]:
    t: dict[str, str] = {}
    for name in ("timestamp", "actual_execution_time", "speed_scaling", "target_speed_fraction",
                 "actual_momentum", "actual_main_voltage", "actual_robot_voltage",
                 "actual_robot_current", "standard_analog_input0", "standard_analog_input1",
                 "standard_analog_output0", "standard_analog_output1", "io_current",
                 "euromap67_24V_voltage", "euromap67_24V_current", "tool_analog_input0",
                 "tool_analog_input1", "tool_output_current", "tool_temperature",
                 "tcp_force_scalar", "payload", "joint_position_deviation_ratio",
                 "collision_detection_ratio"):
        t[name] = "DOUBLE"
    for name in ("target_q", "target_qd", "target_qdd", "target_current", "target_moment",
                 "actual_q", "actual_qd", "actual_current", "actual_current_window",
                 "joint_control_output", "actual_TCP_pose", "actual_TCP_speed",
                 "actual_TCP_force", "target_TCP_pose", "target_TCP_speed",
                 "joint_temperatures", "actual_joint_voltage", "ft_raw_wrench",
                 "payload_inertia", "tcp_offset", "actual_current_as_torque",
                 "actual_tool_flange_pose", "target_joint_accelerations"):
        t[name] = "VECTOR6D"
    for name in ("actual_tool_accelerometer", "payload_cog", "elbow_position", "elbow_velocity"):
        t[name] = "VECTOR3D"
    for name in ("actual_digital_input_bits", "actual_digital_output_bits"):
        t[name] = "UINT64"
    for name in ("robot_mode", "safety_mode", "safety_status", "tool_output_voltage"):
        t[name] = "INT32"
    t["joint_mode"] = "VECTOR6INT32"
    for name in ("runtime_state", "robot_status_bits", "safety_status_bits", "analog_io_types",
                 "euromap67_input_bits", "euromap67_output_bits", "tool_mode",
                 "tool_analog_input_types", "output_bit_registers0_to_31",
                 "output_bit_registers32_to_63", "input_bit_registers0_to_31",
                 "input_bit_registers32_to_63", "script_control_line"):
        t[name] = "UINT32"
    for i in range(48):
        t[f"output_int_register_{i}"] = "INT32"
        t[f"output_double_register_{i}"] = "DOUBLE"
        t[f"input_int_register_{i}"] = "INT32"
        t[f"input_double_register_{i}"] = "DOUBLE"
    for i in range(64, 128):
        t[f"output_bit_register_{i}"] = "BOOL"
        t[f"input_bit_register_{i}"] = "BOOL"
    return t


def _build_input_types() -> dict[str, str]:
    t: dict[str, str] = {
        "speed_slider_mask": "UINT32",
        "speed_slider_fraction": "DOUBLE",
        "standard_digital_output_mask": "UINT8",
        "standard_digital_output": "UINT8",
        "configurable_digital_output_mask": "UINT8",
        "configurable_digital_output": "UINT8",
        "tool_digital_output_mask": "UINT8",
        "tool_digital_output": "UINT8",
        "standard_analog_output_mask": "UINT8",
        "standard_analog_output_type": "UINT8",
        "standard_analog_output_0": "DOUBLE",
        "standard_analog_output_1": "DOUBLE",
        "input_bit_registers0_to_31": "UINT32",
        "input_bit_registers32_to_63": "UINT32",
        "external_force_torque": "VECTOR6D",
    }
    for i in range(48):
        t[f"input_int_register_{i}"] = "INT32"
        t[f"input_double_register_{i}"] = "DOUBLE"
    for i in range(64, 128):
        t[f"input_bit_register_{i}"] = "BOOL"
    return t


OUTPUT_TYPES: dict[str, str] = _build_output_types()
INPUT_TYPES: dict[str, str] = _build_input_types()

# Variables that need a minimum controller version (major, minor) per series; a controller
# older than that answers NOT_FOUND, as a real one does.
MIN_VERSION: dict[str, dict[int, tuple[int, int]]] = {
    "ft_raw_wrench": {5: (5, 9)},
    "payload": {3: (3, 11), 5: (5, 5)},
    "payload_cog": {3: (3, 11), 5: (5, 5)},
    "payload_inertia": {3: (3, 15), 5: (5, 11)},
    "actual_current_as_torque": {5: (5, 23)},
}


def variable_available(name: str, version: tuple[int, ...]) -> bool:
    req = MIN_VERSION.get(name)
    if req is None:
        return True
    need = req.get(version[0])
    return need is not None and tuple(version[:2]) >= need


def pack_message(msg_type: int, payload: bytes = b"") -> bytes:
    return HEADER.pack(HEADER.size + len(payload), msg_type) + payload


@dataclass(frozen=True)
class Recipe:
    """A set-up output or input recipe: names, their types and a compiled struct."""

    recipe_id: int
    names: tuple[str, ...]
    types: tuple[str, ...]
    fmt: struct.Struct
    widths: tuple[int, ...]  # number of values of each variable

    @classmethod
    def build(cls, recipe_id: int, names: tuple[str, ...], types: tuple[str, ...]) -> Recipe:
        fmt = ">B" + "".join(TYPE_FORMATS[t][0] for t in types)
        widths = tuple(TYPE_FORMATS[t][1] for t in types)
        return cls(recipe_id, names, types, struct.Struct(fmt), widths)

    def pack(self, values: list) -> bytes:
        """A DATA_PACKAGE message with ``values`` (one per name; vectors as sequences)."""
        flat: list = [self.recipe_id]
        for v, w in zip(values, self.widths, strict=True):
            if w == 1:
                flat.append(v)
            else:
                flat.extend(v)
        return pack_message(DATA_PACKAGE, self.fmt.pack(*flat))

    def unpack(self, payload: bytes) -> dict:
        """Values of a received DATA_PACKAGE payload (recipe id byte included)."""
        flat = self.fmt.unpack(payload)
        out: dict = {}
        i = 1
        for name, w in zip(self.names, self.widths, strict=True):
            out[name] = flat[i] if w == 1 else tuple(flat[i:i + w])
            i += w
        return out
