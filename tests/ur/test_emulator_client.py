"""The unmodified ur_rtde client (rtde_receive, rtde_control, rtde_io) against the emulator
process: what it decodes is what the emulator holds; rates, refusals and motions behave as
on a controller."""

from __future__ import annotations

import numpy as np
import pytest
import rtde_control
import rtde_io
import rtde_receive

pytestmark = pytest.mark.timeout(60)


def test_default_recipe_decodes_every_variable(emulator, wait_until):
    ctl = emulator.control
    bits = (1 << 63) | 0b1010_0101  # the top bit catches a UINT64 decoded too narrow
    ctl.set_digital_inputs(bits)
    ctl.set_speed_slider(0.3)
    r = rtde_receive.RTDEReceiveInterface(emulator.host)  # all the variables (58)
    try:
        wait_until(lambda: r.getActualDigitalInputBits() == bits, 20, "digital inputs")
        st = ctl.status()
        assert r.getActualQ() == st["q"]
        assert r.getActualTCPPose() == st["tcp_pose"]
        assert r.getTargetSpeedFraction() == 0.3
        assert r.getSpeedScaling() == st["speed_scaling"] == 1.0
        assert r.getRobotMode() == 7 and r.getSafetyMode() == 1
        assert r.getSafetyStatusBits() == 1 and not r.isProtectiveStopped()
        assert r.getRuntimeState() == 1  # no program: nothing uploaded a script
        assert r.getRobotStatus() == 1  # powered on, no program running
        # fields packed after the ones above decode to the emulator's zeros: no shifted bytes
        assert r.getActualDigitalOutputBits() == 0
        assert r.getStandardAnalogInput0() == 0.0 and r.getPayload() == 0.0
        assert r.getJointMode() == [0] * 6
        assert r.getOutputIntRegister(12) == 0 and r.getOutputDoubleRegister(19) == 0.0
        t = r.getTimestamp()
        assert t > 0 and abs(t - round(t / 0.002) * 0.002) < 1e-9
    finally:
        r.disconnect()


def test_cb3_version_streams_at_125_hz(emulator_factory, wait_until):
    emu = emulator_factory(controller_version="3.15.0.0")
    r = rtde_receive.RTDEReceiveInterface(emu.host, -1.0, ["timestamp", "actual_q"])
    try:
        seen = set()

        def enough() -> bool:  # ~12 packages, however long a loaded machine takes
            seen.add(r.getTimestamp())
            return len(seen) > 12

        wait_until(enough, 20, "a dozen packages")
        ts = np.array(sorted(seen))
        steps = np.round(np.diff(ts) / 0.008, 9)
        assert len(ts) > 10 and np.all(steps == np.round(steps)) and np.all(steps >= 1)
        assert emu.control.status()["frequency_hz"] == 125.0
    finally:
        r.disconnect()


def test_unknown_and_rejected_variables_are_refused(emulator):
    with pytest.raises(RuntimeError, match="no_such_variable"):
        rtde_receive.RTDEReceiveInterface(emulator.host, -1.0, ["timestamp", "no_such_variable"])
    emulator.control.reject_variable("actual_TCP_pose")
    with pytest.raises(RuntimeError, match="actual_TCP_pose"):
        rtde_receive.RTDEReceiveInterface(emulator.host, -1.0, ["timestamp", "actual_TCP_pose"])


def test_input_registers_written_by_another_connection_are_in_use(emulator, wait_until):
    io1 = rtde_io.RTDEIOInterface(emulator.host)
    try:
        with pytest.raises(RuntimeError, match="in use"):
            rtde_io.RTDEIOInterface(emulator.host)
        assert io1.setSpeedSlider(0.6)
        wait_until(lambda: emulator.control.status()["speed_slider"] == 0.6, 20, "the slider")
    finally:
        io1.disconnect()


def test_control_interface_moves_stops_and_reports_async_progress(emulator, wait_until):
    c = rtde_control.RTDEControlInterface(emulator.host)
    r = rtde_receive.RTDEReceiveInterface(emulator.host, -1.0, ["timestamp", "actual_TCP_pose",
                                                                "actual_q"])
    try:
        assert c.isProgramRunning()
        target = [0.6, 0.08, 0.2, 3.14159, 0.0, 0.0]
        assert c.moveL(target, 0.25, 1.2, False)  # synchronous: returns at the target
        wait_until(lambda: abs(r.getActualTCPPose()[1] - 0.08) < 1e-9, 20, "pose streamed")
        np.testing.assert_allclose(r.getActualTCPPose(), target, atol=1e-9)
        assert c.moveL([0.6, -0.1, 0.2, 3.14159, 0.0, 0.0], 0.1, 1.2, True)
        assert c.getAsyncOperationProgress() >= 0  # running
        wait_until(lambda: r.getActualTCPPose()[1] < 0.0, 20, "async motion under way")
        c.stopL(2.0, False)
        assert c.getAsyncOperationProgress() < 0  # finished
        y, t0 = r.getActualTCPPose()[1], r.getTimestamp()
        # 25 of the controller's cycles later (its own clock in the stream), it has not moved
        wait_until(lambda: r.getTimestamp() >= t0 + 0.05, 20, "25 controller cycles")
        assert -0.1 < r.getActualTCPPose()[1] == pytest.approx(y, abs=1e-12)
        q = [float(v) + 0.1 for v in r.getActualQ()]
        assert c.moveJ(q, 1.0, 1.0, False)
        wait_until(lambda: np.allclose(r.getActualQ(), q, atol=1e-12), 20, "joint target")
        log = emulator.control.motion_log()
        assert [m["command"] for m in log] == ["moveL", "moveL", "moveJ"]
        assert [m["outcome"] for m in log] == ["done", "stopped", "done"]
        c.stopScript()
        assert not c.isProgramRunning()
    finally:
        c.disconnect()
        r.disconnect()
