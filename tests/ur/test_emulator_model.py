"""The emulator's pieces without sockets: packing, script recognition, the controller model
and its emulation of ur_rtde's control-script register protocol, the dashboard answers."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from runtime.config import load_scenario
from sim_backends.ur_emulator import protocol as P
from sim_backends.ur_emulator.controller import (
    ASYNC_RUNNING_BIT,
    Controller,
    ControllerSettings,
    parse_control_script,
)
from sim_backends.ur_emulator.server import EmulatorServer, _find_program_end


@pytest.fixture
def ctl():
    return Controller(load_scenario("paper-real-calm"),
                      ControllerSettings(pstop_unlock_delay_s=1.0, script_start_delay_s=0.01))


SCRIPT = ("def rtde_control():\n# HEADER_BEGIN\n"
          "    global reg_offset_float = # float register offset\n0"
          "    global reg_offset_int = # int register offset\n0"
          "    global x = 0\n    def read_input_integer_reg(i):\n        return 0\n    end\n"
          "end\n")


def _start(ctl):
    ctl.receive_script(SCRIPT)
    for _ in range(10):
        ctl.tick()
    assert ctl.runtime_state == 2
    return ctl.program


def _cmd(ctl, cmd, floats=(), asynchronous=1):
    ctl.apply_inputs({"input_int_register_0": cmd, "input_int_register_1": asynchronous,
                      **{f"input_double_register_{i}": v for i, v in enumerate(floats)}})


def test_recipe_round_trip_for_every_type():
    names = ("a", "b", "c", "d", "e", "f", "g", "h", "i")
    types = ("BOOL", "UINT8", "UINT32", "UINT64", "INT32", "DOUBLE", "VECTOR3D", "VECTOR6D",
             "VECTOR6INT32")
    values = [True, 200, 4_000_000_000, 2 ** 63 + 5, -7, 0.1, (1.0, 2.0, 3.0),
              tuple(float(i) for i in range(6)), (-1, 2, -3, 4, -5, 6)]
    rec = P.Recipe.build(3, names, types)
    msg = rec.pack(values)
    size, mtype = struct.unpack(">HB", msg[:3])
    assert size == len(msg) and mtype == P.DATA_PACKAGE and msg[3] == 3
    assert rec.unpack(msg[3:]) == dict(zip(names, values, strict=True))


def test_types_match_what_ur_rtde_decodes():
    # ur_rtde reads these with its own table; a wrong width shifts every later field
    assert P.OUTPUT_TYPES["actual_digital_input_bits"] == "UINT64"
    for name in ("runtime_state", "robot_status_bits", "safety_status_bits"):
        assert P.OUTPUT_TYPES[name] == "UINT32"
    assert P.OUTPUT_TYPES["robot_mode"] == P.OUTPUT_TYPES["safety_mode"] == "INT32"
    assert P.OUTPUT_TYPES["joint_mode"] == "VECTOR6INT32"
    assert P.OUTPUT_TYPES["payload_cog"] == "VECTOR3D"
    assert P.INPUT_TYPES["speed_slider_mask"] == "UINT32"


def test_control_script_recognised_with_register_offsets():
    assert parse_control_script(SCRIPT) == (0, 0)
    upper = SCRIPT.replace("offset\n0    global reg_offset_int", "offset\n24    global "
                           "reg_offset_int").replace("int register offset\n0", "int register "
                                                     "offset\n24")
    assert parse_control_script(upper) == (24, 24)
    assert parse_control_script("def other():\n  textmsg(1)\nend\n") is None


def test_program_framing_on_the_script_port():
    text = SCRIPT + "def b():\n  x = 1\nend\npartial"
    end = _find_program_end(text)
    assert text[:end] == SCRIPT
    assert _find_program_end("def a():\n  y = 2\n") == -1


def test_async_movel_register_protocol(ctl):
    prog = _start(ctl)
    assert ctl.out_int[0] == 1  # ready
    reg0 = ctl.out_int[2]
    assert not reg0 & ASYNC_RUNNING_BIT
    target = [0.45, 0.1, 0.2, 3.14159, 0.0, 0.0]
    _cmd(ctl, 3, target + [0.25, 1.2])
    ctl.tick()
    assert ctl.out_int[0] == 2  # done with the command (the move runs on)
    reg = ctl.out_int[2]
    assert reg & ASYNC_RUNNING_BIT and (reg >> 24) == ((reg0 >> 24) + 1)
    _cmd(ctl, 0)  # the client clears the command
    ctl.tick()
    assert ctl.out_int[0] == 1
    n = 0
    while ctl.out_int[2] & ASYNC_RUNNING_BIT:
        ctl.tick()
        n += 1
        assert n < 1000
    # 0.1 m at 0.25 m/s in 2 ms cycles, the first one spent on the command
    assert n == pytest.approx(0.1 / 0.25 / ctl.dt_s, abs=2)
    np.testing.assert_allclose(ctl.values["actual_TCP_pose"][:3], target[:3], atol=1e-12)
    np.testing.assert_allclose(ctl.kin.fk_position(ctl.values["actual_q"]), target[:3],
                               atol=1e-9)
    assert prog.keep_running and ctl.motion_log()[-1]["outcome"] == "done"


def test_sync_movel_signals_done_only_at_the_end(ctl):
    _start(ctl)
    _cmd(ctl, 3, [0.45, 0.05, 0.2, 3.14159, 0.0, 0.0, 0.25, 1.2], asynchronous=0)
    ticks = 0
    while ctl.out_int[0] != 2:
        ctl.tick()
        ticks += 1
        assert ticks < 1000
    assert ticks == pytest.approx(0.05 / 0.25 / ctl.dt_s, abs=2)
    assert ctl.robot.motion_status().state.value == "done"


def test_stopl_and_stop_script(ctl):
    _start(ctl)
    _cmd(ctl, 3, [0.45, 0.2, 0.2, 3.14159, 0.0, 0.0, 0.1, 1.2])
    for _ in range(50):
        ctl.tick()
    _cmd(ctl, 0)
    ctl.tick()
    _cmd(ctl, 33, [2.0], asynchronous=0)
    ctl.tick()
    assert ctl.out_int[0] == 2 and not ctl.out_int[2] & ASYNC_RUNNING_BIT
    assert ctl.motion_log()[-1]["outcome"] == "stopped"
    y = ctl.values["actual_TCP_pose"][1]
    assert 0.0 < y < 0.2
    _cmd(ctl, 0)
    ctl.tick()
    _cmd(ctl, 255)
    ctl.tick()
    assert ctl.runtime_state == 1 and ctl.program is None


def test_commands_not_emulated_stop_the_program_with_a_message(ctl):
    _start(ctl)
    _cmd(ctl, 11, [0.0] * 8)  # servoJ
    ctl.tick()
    assert ctl.runtime_state == 1
    assert any("not emulated" in m.text for m in ctl.text_log)


def test_unreachable_target_is_a_program_error(ctl):
    _start(ctl)
    _cmd(ctl, 3, [1.6, 0.0, 0.2, 3.14159, 0.0, 0.0, 0.25, 1.2])
    ctl.tick()
    assert ctl.runtime_state == 1
    assert any("inverse kinematics" in m.text for m in ctl.text_log)


def test_speed_scaling_is_the_safety_function_of_the_fed_human(ctl):
    pos = np.array(ctl.values["actual_TCP_pose"][:3])
    for d, s in ((2.0, 1.0), (1.4, 0.75), (1.0, 0.5), (0.7, 0.25), (0.3, 0.0)):
        ctl.set_human(pos + np.array([0.0, d, 0.0]))
        ctl.tick()
        assert ctl.values["speed_scaling"] == s


def test_protective_stop_unlock_delay_and_program(ctl):
    _start(ctl)
    ctl.protective_stop()
    ctl.tick()
    v = ctl.values
    assert v["speed_scaling"] == 0.0 and v["safety_mode"] == 3 and v["runtime_state"] == 1
    assert v["safety_status_bits"] >> P.SAFETY_BIT_PROTECTIVE_STOPPED & 1
    srv = EmulatorServer(ctl, host="127.0.0.1")
    assert srv.dashboard("safetystatus") == "Safetystatus: PROTECTIVE_STOP"
    assert srv.dashboard("unlock protective stop").startswith("Cannot unlock")
    ctl.receive_script(SCRIPT)  # refused while stopped
    for _ in range(int(1.0 / ctl.dt_s)):
        ctl.tick()
    assert ctl.runtime_state == 1
    assert srv.dashboard("unlock protective stop") == "Protective stop releasing"
    assert ctl.safety_mode == 1 and ctl.runtime_state == 1  # the program stays stopped
    _start(ctl)


def test_emergency_stop_powers_the_arm_off(ctl):
    _start(ctl)
    ctl.emergency_stop()
    ctl.tick()
    v = ctl.values
    assert v["robot_mode"] == 3 and v["safety_mode"] == 7 and v["runtime_state"] == 1
    assert v["safety_status_bits"] >> P.SAFETY_BIT_EMERGENCY_STOPPED & 1
    assert not v["robot_status_bits"] & 1
    srv = EmulatorServer(ctl, host="127.0.0.1")
    assert srv.dashboard("power on").startswith("Failed")  # the button is still pressed
    ctl.release_emergency_stop()
    assert srv.dashboard("power on") == "Powering on"
    assert srv.dashboard("robotmode") == "Robotmode: IDLE"
    assert srv.dashboard("brake release") == "Brake releasing"
    assert srv.dashboard("robotmode") == "Robotmode: RUNNING"
    _start(ctl)


def test_dashboard_answers_that_ur_rtde_parses(ctl):
    srv = EmulatorServer(ctl, host="127.0.0.1")
    assert "5.15.0.0" in srv.dashboard("PolyscopeVersion")
    assert srv.dashboard("get serial number").isdigit()
    assert srv.dashboard("is in remote control") == "true"
    ctl.settings.remote_control = False
    assert srv.dashboard("is in remote control") == "false"
    assert "local control" in srv.dashboard("stop")
    assert srv.dashboard("nonsense").startswith("could not understand")


def test_speed_slider_and_digital_outputs_from_rtde_io(ctl):
    ctl.apply_inputs({"input_int_register_23": 0, "speed_slider_mask": 1,
                      "speed_slider_fraction": 0.4})
    ctl.apply_inputs({"standard_digital_output_mask": 0b101, "standard_digital_output": 0b001})
    ctl.tick()
    assert ctl.values["target_speed_fraction"] == 0.4
    assert ctl.values["actual_digital_output_bits"] == 0b001
    ctl.apply_inputs({"speed_slider_mask": 0, "speed_slider_fraction": 0.9})
    ctl.tick()
    assert ctl.values["target_speed_fraction"] == 0.4  # mask 0: ignored


def test_settings_are_validated():
    with pytest.raises(ValueError, match="frequency_hz"):
        ControllerSettings(frequency_hz=0)
    with pytest.raises(ValueError, match="human"):
        ControllerSettings(human="teleport")
    cfg = load_scenario("paper-real-calm")
    import dataclasses
    bad = dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, model="generic"))
    with pytest.raises(ValueError, match="robot.model"):
        Controller(bad)
    assert math.isclose(Controller(cfg).dt_s, 0.002)
