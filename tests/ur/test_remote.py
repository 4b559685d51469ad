"""drivers/ur/remote.py: an interface in a process of its own, on stdlib classes (the
driver's use of it with ur_rtde against the emulator is in test_driver.py / test_faults.py)."""

from __future__ import annotations

import os
import threading

import pytest

from drivers.ur.remote import RemoteInterface, RemoteInterfaceError

pytestmark = pytest.mark.timeout(60)


def test_calls_run_in_the_child_and_answer(pid_alive):
    r = RemoteInterface("collections", "Counter", ("abracadabra",), timeout_s=20)
    try:
        assert r.pid != os.getpid() and r.alive
        assert r.most_common(1) == [["a", 5]]  # tuples come back as lists
        assert r.total() == 11
    finally:
        r.disconnect()
    assert not r.alive and not pid_alive(r.pid)


def test_errors_keep_their_builtin_type_and_text():
    with pytest.raises(ValueError, match="invalid literal"):
        RemoteInterface("builtins", "int", ("twelve",), timeout_s=20)
    r = RemoteInterface("builtins", "list", ([3, 1],), timeout_s=20)
    try:
        with pytest.raises(ValueError, match="is not in list"):
            r.index(7)
        assert r.index(1) == 1  # the child goes on after an error
    finally:
        r.disconnect()


def test_an_answer_that_cannot_be_sent_is_an_error_not_a_dead_child():
    r = RemoteInterface("re", "compile", ("a",), timeout_s=20)
    try:
        with pytest.raises(TypeError, match="cannot be sent"):
            r.finditer("aaa")  # an iterator: not picklable
        assert r.sub("b", "aa") == "bb"
    finally:
        r.disconnect()


def test_a_constructor_that_does_not_return_is_bounded_and_its_process_ended(monkeypatch,
                                                                            pid_alive):
    pids: list[int] = []
    orig = RemoteInterface.__init__

    def spy(self, *a, **kw):
        try:
            orig(self, *a, **kw)
        finally:
            pids.append(self._proc.pid)

    monkeypatch.setattr(RemoteInterface, "__init__", spy)
    with pytest.raises(RuntimeError, match="timeout connecting"):
        RemoteInterface("time", "sleep", (60,), timeout_s=0.5)
    assert pids and not pid_alive(pids[0])


def test_disconnect_ends_a_call_under_way():
    r = RemoteInterface("threading", "Event", (), timeout_s=20)
    got: list[BaseException] = []

    def wait_forever():
        try:
            r.wait(60)
        except BaseException as e:  # noqa: BLE001 - what the test checks
            got.append(e)

    th = threading.Thread(target=wait_forever, daemon=True)
    th.start()
    th.join(0.3)
    assert th.is_alive()  # inside the child's wait()
    r.disconnect()
    th.join(20)
    assert not th.is_alive() and isinstance(got[0], RemoteInterfaceError)
    with pytest.raises(RemoteInterfaceError, match="disposed of"):
        r.is_set()
    assert r.isConnected() is False


def test_a_child_that_dies_is_reported_not_hung():
    r = RemoteInterface("collections", "Counter", (), timeout_s=20)
    os.kill(r.pid, 9)
    with pytest.raises(RemoteInterfaceError, match="process ended"):
        r.total()
    assert not r.alive


def test_what_the_library_prints_does_not_corrupt_the_answers(capfd):
    # print() in the child writes to its stdout, which is the parent's stderr, not the pipe
    r = RemoteInterface("builtins", "print", ("from the child",), timeout_s=20)
    r.disconnect()
    assert "from the child" in capfd.readouterr().err
