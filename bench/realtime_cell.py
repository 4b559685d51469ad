"""Benchmark: the whole cell in real time on this PC, as the operator starts it.

    .venv/bin/python bench/realtime_cell.py [--minutes 10] [--soak] [--perception optimized]
                                            [--smoke]

``hrc-cell run --backend real --mode execute --policy greedy`` (a subprocess, started as an
operator starts it, with a station file) drives:

- the UR controller emulator (its own process; the real ur_rtde client over loopback) in place
  of the arm; its operator position is fed from the recording's ground truth, so that the
  emulated safety function slows the robot where the camera sees the operator;
- a 30 fps 640x480 RealSense recording played in real time in place of the camera: a
  synthetic operator going round the cell's three areas (3 s at each, walking at 0.8 m/s;
  ``sim_backends.synthetic_camera.operator_round``), stored uncompressed (no decoding: as
  cheap to deliver as a live camera) and looped for as long as the run lasts (the frame
  numbers and times go on across the restarts); the operator's button for an area is pressed
  (a UR digital input, through the emulator) when the operator arrives there;
- greedy with a model trained here on 60 min of simulated data (cached in
  ``out/realtime_cell/``, or ``--model``);
- the web page open in headless Chromium (it polls the status, as on the cell), stream
  recording on (``--record-streams``), the 10 Hz dataset recorded.

After a warm-up (the first estimate used, the robot moving) the window runs ``--minutes``
of wall time. The last stdout line is one JSON object: ``tick_overrun_ms_p99`` (tick start
lateness), ``tick_ms_p99``, ``x_h_age_ms_p99`` (at each 10 Hz sample, the age of the newest
human estimate, from the frame's arrival), ``frames_processed_pct``, ``rtde_packages_per_s``
with ``emulator_sent_per_s`` and ``rtde_received_pct``, ``decision_ms_p99``,
``samples_expected`` / ``samples_recorded`` (10 Hz slots while recording vs rows written),
``cpu_pct`` per process, ``rss_growth_pct`` (after the first minute, or the first third of a
shorter run), ``pose_ms_p50`` (the pose network alone, in the run), ``estimate_ms_p50`` /
``_p99`` (a frame's arrival in the perception process to its estimate: what of the x_h age
the perception makes; the rest is the pipe to the controller and the tick's wait),
``perception_cpu_ms_per_frame`` (the perception worker's CPU per processed frame), the
targets' ratios and whether each is met, and the machine's load.

``--perception`` chooses what the gains are measured against: ``optimized`` (default: worker
process, one frame per tick just in time, patches aligned, frames converted when taken),
``max-rate`` (frames back to back), ``frame-align`` (and the whole frame aligned), ``eager``
(and every frame converted as it arrives), ``thread`` (all that in the controller's process,
as before: the perception's CPU then cannot be told apart). ``--phase-lock off`` runs the
10 Hz tick on the plain schedule instead of phase-locked to the camera's frames
(``runtime/controller/phase.py``; the JSON's ``phase_lock_figures``, ``tick_period_ms`` and
``tick_shift_ms`` say what the lock did).

``--soak`` (``make soak``: 120 minutes) injects faults at random through the emulator's control
channel (protective stops, connection drops, a frozen stream) and the recording has the
operator leave the camera's view at the refill shelf; the bench acknowledges a protective stop
as the operator would (the web page's ack, repeated until the robot unlocks) and adds
``faults_injected``, ``faults_recovered``, ``max_recovery_s`` and ``controller_faults`` (a
fault, not a pause: the bench resets and starts again as the operator would, and counts it),
and ``rtde_received_pct_outside_faults``: the RTDE share over the seconds no fault touched
(2 s before its injection to 5 s after its recovery; ``window_share_outside_faults`` of the
window), from counters read every second, since a dropped connection or a frozen stream loses
packages by design.

``--smoke`` (tests/bench: the code path, not the figures): everything above, with a model
trained here on 3 min of data for 3 epochs and a short round (0.3 s at each area, walking at
2 m/s), both in a temporary cache, and a 15 s window (``--minutes`` still applies).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from runtime.config import load_scenario  # noqa: E402
from runtime.controller.cpuwatch import read_process  # noqa: E402
from sim_backends.ur_emulator.process import EmulatorProcess, free_loopback_host  # noqa: E402

PY = sys.executable
CACHE = ROOT / "out" / "realtime_cell"
SMOKE_KEYS = ("tick_overrun_ms_p99", "tick_ms_p99", "x_h_age_ms_p99", "frames_processed_pct",
              "rtde_packages_per_s", "emulator_sent_per_s", "rtde_received_pct",
              "decision_ms_p99", "samples_expected", "samples_recorded", "cpu_pct",
              "rss_growth_pct", "pose_ms_p50", "estimate_ms_p50", "perception_cpu_ms_per_frame",
              "targets_met", "page_state")
RECORDING_STATES = {"picking", "selecting", "placing", "waiting_for_boxes"}
ACTIVE = {"homing", "picking", "selecting", "placing", "waiting_for_boxes"}
PERCEPTION = {  # what the gains are measured against (--perception)
    "optimized": {"worker": "process", "schedule": "consumer", "depth_alignment": "patches",
                  "convert_on_read": True},
    "max-rate": {"worker": "process", "schedule": "max_rate", "depth_alignment": "patches",
                 "convert_on_read": True},
    "frame-align": {"worker": "process", "schedule": "max_rate", "depth_alignment": "frame",
                    "convert_on_read": True},
    "eager": {"worker": "process", "schedule": "max_rate", "depth_alignment": "frame",
              "convert_on_read": False},
    "thread": {"worker": "thread", "schedule": "max_rate", "depth_alignment": "frame",
               "convert_on_read": False},
}


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


# --------------------------------------------------------------------------- set-up
def trained_model(cache: Path, minutes: float = 60.0, max_epochs: int | None = None) -> Path:
    """Greedy's model: ``minutes`` of data collected and trained as an operator does
    (`hrc-cell collect`, `hrc-cell train`); ``max_epochs`` (the smoke run's tiny model) trains
    it here with the scenario's epochs capped, which the command does not offer."""
    model = cache / "model"
    if (model / "model.json").exists():
        return model
    data = cache / "data"
    log(f"collecting {minutes:g} min of simulated data and training greedy's model (cached)")
    subprocess.run([PY, "-m", "runtime.cli", "collect", "--scenario", "paper-real",
                    "--minutes", f"{minutes:g}", "--out", str(data), "--seed", "7"],
                   check=True, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    if max_epochs is None:
        subprocess.run([PY, "-m", "runtime.cli", "train", "--data", str(data), "--out",
                        str(model)], check=True, cwd=ROOT, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
        return model
    from dataclasses import replace

    from runtime.learning.train import train_from_dataset

    cfg = load_scenario("paper-real")
    train_from_dataset(data, replace(cfg, learning=replace(cfg.learning, max_epochs=max_epochs)),
                       model)
    return model


def recording(cache: Path, cfg, soak: bool, dwell_s: float = 3.0, walk_speed_mps: float = 0.8):
    """The looping recording of the operator's round, its calibration file and its truth."""
    from sim_backends.synthetic_camera import (
        DEFAULT_T_BASE_CAMERA,  # noqa: F401 - the default the bench replaces
        FrameSpec,
        SyntheticCameraSpec,
        look_at,
        operator_round,
        write_recording,
    )

    stops = [a.position_m for a in cfg.human.areas]
    hidden = tuple(j for j, a in enumerate(cfg.human.areas) if not a.shared) if soak else ()
    rnd = operator_round(stops, dwell_s=dwell_s, walk_speed_mps=walk_speed_mps,
                         out_of_view=hidden)
    name = "round-soak" if soak else "round"
    path = cache / f"{name}.db3"
    cal = cache / f"{name}-camera-to-robot.json"
    # a camera 3 m in front of the robot, 1.05 m up, that sees the three areas
    T = look_at([3.0, 0.0, 1.05], [0.0, 0.0, 1.05])
    if not path.exists() or not cal.exists():
        log(f"writing the {len(rnd.frames) / 30:.1f} s looping recording {path.name}")
        first = rnd.frames[0] if rnd.frames[0].people else FrameSpec()
        truth = write_recording(path, rnd.frames, SyntheticCameraSpec(), T_base_camera=T,
                                seed=3, compress=False, retime=True, lead_in=first,
                                write_truth=False)
        truth.extrinsics.save(cal)
    return path, cal, rnd


def _r(v: float | None) -> float | None:
    return None if v is None else round(float(v), 2)


# --------------------------------------------------------------------------- /proc
def _proc_children() -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
                kids.setdefault(ppid, []).append(int(d))
            except (OSError, ValueError, IndexError):
                pass
    return kids


def _descendants(pid: int) -> list[int]:
    kids = _proc_children()
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(kids.get(p, []))
    return out


def cpu_s(pid: int) -> float | None:
    """CPU seconds of a process since it started (the cell's CPU watch reads them)."""
    got = read_process(pid)
    return None if got is None else got[0]


def rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def classify(pids: dict[str, int | None]) -> dict[str, list[int]]:
    """Process groups: the named pids, and chromium = this bench's other descendants."""
    named = {k: [v] for k, v in pids.items() if v}
    taken = {v for v in pids.values() if v}
    me = os.getpid()
    rest = [p for p in _descendants(me) if p not in taken and p != me
            and p not in set(_descendants(pids.get("hrc_cell") or -1))
            and p not in set(_descendants(pids.get("emulator") or -1))]
    named["chromium"] = rest
    named["bench"] = [me]
    return named


def children_cpu_s(pids: dict[str, int | None]) -> float | None:
    """CPU seconds of the controller's other child processes: the ur_rtde interfaces
    (receiver, control; drivers/ur/remote.py) and a retraining when one runs. A reconnect
    replaces the interfaces' processes: the ended ones count through the controller's
    cutime/cstime (the driver waits for them), the live ones through their own."""
    hrc = pids.get("hrc_cell")
    if not hrc:
        return None
    try:
        with open(f"/proc/{hrc}/stat") as f:
            v = f.read().rsplit(")", 1)[1].split()
        reaped = (int(v[13]) + int(v[14])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError):
        return None
    perception = set(_descendants(pids.get("perception") or -1))
    live = [p for p in _descendants(hrc) if p != hrc and p not in perception]
    return reaped + sum(c for c in (cpu_s(p) for p in live) if c is not None)


def cpu_of(groups: dict[str, list[int]], pids: dict[str, int | None]) -> dict[str, float]:
    out = {k: sum(c for c in (cpu_s(p) for p in v) if c is not None) for k, v in groups.items()}
    kids = children_cpu_s(pids)
    if kids is not None:
        out["hrc_cell_children"] = kids
    return out


# --------------------------------------------------------------------------- the run
class Run:
    def __init__(self, args) -> None:
        self.args = args
        self.cfg = load_scenario("paper-real")
        self.status: dict = {}
        self.status_t = 0.0
        self.stop = threading.Event()
        self.faults: list[dict] = []
        self.controller_faults: list[str] = []
        self.errors: list[str] = []
        # (t, packages the driver saw, ticks the emulator sent), every second of the window:
        # the RTDE share outside the faults' windows (received_outside_faults)
        self.counters: list[tuple[float, int, int]] = []

    def get_status(self) -> dict:
        with urllib.request.urlopen(self.url + "api/status", timeout=5) as r:
            st = json.loads(r.read())
        self.status, self.status_t = st, time.monotonic()
        return st

    def press(self, button: str) -> None:
        req = urllib.request.Request(self.url + "api/button", method="POST",
                                     data=json.dumps({"button": button}).encode(),
                                     headers={"Content-Type": "application/json",
                                              "Origin": self.url.split("/?")[0].rstrip("/")})
        urllib.request.urlopen(req, timeout=5).read()

    # the operator: where the recording shows them, and their buttons
    def feed_operator(self, emu: EmulatorProcess, rnd, lead_in: int) -> None:
        n_loop = len(rnd.frames) + lead_in
        last_stop = None
        di = {j: j for j in range(len(self.cfg.human.areas))}  # DI j = operation j
        while not self.stop.is_set():
            t = self.status.get("timing") or {}
            fn = t.get("frame_index")
            if fn is not None:
                k = int(fn + (time.monotonic() - self.status_t) * 30.0) % n_loop
                i = max(0, k - lead_in)
                try:
                    emu.control.set_human(rnd.positions_m[i].tolist())
                    stop = rnd.stop[i]
                    if stop is not None and stop != last_stop:
                        emu.control.set_digital_input(di[stop], True, duration_s=0.3)
                        last_stop = stop
                except Exception as e:  # noqa: BLE001 - a dropped control channel recovers
                    self.errors.append(f"operator feed: {e}")
            self.stop.wait(0.05)

    def poll(self) -> None:
        while not self.stop.is_set():
            try:
                self.get_status()
            except Exception as e:  # noqa: BLE001
                self.errors.append(f"status: {e}")
            self.stop.wait(0.2)

    def count_packages(self, emu: EmulatorProcess) -> None:
        try:
            got = self.get_status()["timing"]["rtde_packages"]
            sent = emu.control.status()["stats"]["sent_ticks"]
        except Exception:  # noqa: BLE001 - a gap in the series, not a figure
            return
        if got is not None:
            self.counters.append((time.monotonic(), int(got), int(sent)))

    def received_outside_faults(self, before_s: float = 2.0, after_s: float = 5.0
                                ) -> tuple[float | None, float]:
        """(percent of the emulator's packages the driver saw, over the seconds of the window
        that no fault touched: from ``before_s`` before its injection to ``after_s`` after
        its recovery; the share of the window that is)."""
        spans = [(f["t"] - before_s, f["t"] + (f["recovered_s"] or 120.0) + after_s)
                 for f in self.faults]
        got = sent = 0
        t_in = t_all = 0.0
        for (ta, ga, sa), (tb, gb, sb) in zip(self.counters, self.counters[1:], strict=False):
            t_all += tb - ta
            if any(a < tb and ta < b for a, b in spans):
                continue
            got, sent, t_in = got + gb - ga, sent + sb - sa, t_in + tb - ta
        return (round(100.0 * got / sent, 2) if sent else None,
                round(t_in / t_all, 3) if t_all else 0.0)

    def operator_resets(self) -> None:
        """A fault (not a pause) needs the operator: count it, reset and start again, so that
        the rest of a soak still measures."""
        while not self.stop.wait(1.0):
            st = self.status
            if st.get("state") != "faulted":
                continue
            self.controller_faults.append(str(st.get("fault")))
            log(f"controller fault: {st.get('fault')}; the operator resets and starts")
            try:
                self.press("reset")
                self.stop.wait(1.0)
                self.press("start")
            except Exception as e:  # noqa: BLE001
                self.errors.append(f"reset: {e}")
            self.stop.wait(3.0)

    def inject_faults(self, emu: EmulatorProcess, rng: random.Random) -> None:
        kinds = ("protective_stop", "drop", "freeze")
        every = self.args.fault_every_s
        while not self.stop.wait(rng.uniform(0.5 * every, 1.5 * every)):
            st = self.status
            if st.get("state") not in ACTIVE or st.get("pause_reasons"):
                continue
            kind = rng.choice(kinds)
            t0 = time.monotonic()
            log(f"fault: {kind}")
            try:
                if kind == "protective_stop":
                    emu.control.protective_stop()
                elif kind == "drop":
                    emu.control.drop(refuse_s=rng.uniform(0.5, 3.0))
                else:
                    emu.control.freeze()
                    self.stop.wait(rng.uniform(1.0, 4.0))
                    emu.control.unfreeze()
            except Exception as e:  # noqa: BLE001
                self.errors.append(f"fault {kind}: {e}")
            f = {"kind": kind, "t": t0, "recovered_s": None}
            self.faults.append(f)
            seen_pause = False
            deadline = time.monotonic() + 120.0
            last_ack = 0.0
            while time.monotonic() < deadline and not self.stop.is_set():
                st = self.status
                reasons = st.get("pause_reasons") or []
                if reasons or st.get("state") == "paused":
                    seen_pause = True
                    if ({"protective_stop", "robot_not_running"} & set(reasons)
                            and time.monotonic() - last_ack > 2.0):
                        try:
                            self.press("ack")  # the operator acknowledges on the web page
                        except Exception as e:  # noqa: BLE001
                            self.errors.append(f"ack: {e}")
                        last_ack = time.monotonic()
                elif seen_pause and st.get("state") in ACTIVE:
                    f["recovered_s"] = round(time.monotonic() - t0, 2)
                    log(f"recovered from {kind} in {f['recovered_s']} s")
                    break
                elif not seen_pause and time.monotonic() - t0 > 10.0:
                    f["recovered_s"] = round(time.monotonic() - t0, 2)  # never paused
                    f["no_pause"] = True
                    break
                time.sleep(0.1)

    def run(self) -> dict:
        a = self.args
        cache = Path(a.cache)
        cache.mkdir(parents=True, exist_ok=True)
        if a.smoke:
            model = Path(a.model) if a.model else trained_model(cache, 3.0, max_epochs=3)
            rec, cal, rnd = recording(cache, self.cfg, a.soak, dwell_s=0.3, walk_speed_mps=2.0)
        else:
            model = Path(a.model) if a.model else trained_model(cache)
            rec, cal, rnd = recording(cache, self.cfg, a.soak)
        from sim_backends.synthetic_camera import LEAD_IN_FRAMES

        out = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="realtime-cell-"))
        out.mkdir(parents=True, exist_ok=True)
        host = free_loopback_host(200 + os.getpid() % 50)
        port = _free_port()
        station = out / "station.toml"
        perc = PERCEPTION[a.perception]
        station.write_text(
            f'[robot]\nhost = "{host}"\nreader_nice = {a.reader_nice}\n\n'
            f'[perception]\ncalibration = "{cal}"\n'
            f'recording = "{rec}"\nrecording_loop = true\nworker = "{perc["worker"]}"\n'
            f'schedule = "{perc["schedule"]}"\n'
            f'depth_alignment = "{perc["depth_alignment"]}"\n'
            f'convert_on_read = {str(perc["convert_on_read"]).lower()}\n'
            f'nice = {a.perception_nice}\n\n'
            f'[buttons]\nkeyboard = false\n\n[hmi]\nport = {port}\n\n'
            f'[controller]\nphase_lock = {str(a.phase_lock == "on").lower()}\n'
            f'phase_lock_wait_s = {a.phase_lock_wait_s}\n'
            f'phase_lock_quantile = {a.phase_lock_quantile}\n')
        load0 = os.getloadavg()
        emu = EmulatorProcess(host, scenario="paper-real", log_path=out / "emulator.log",
                              extra_args=["--human", "fed"])
        emu.start()
        cmd = [PY, "-m", "runtime.cli", "run", "--config", "paper-real", "--station",
               str(station), "--backend", "real", "--mode", "execute", "--policy", "greedy",
               "--model", str(model), "--out", str(out / "data"), "--record-streams",
               str(out / "streams"), "--summary-json", str(out / "summary.json"),
               "--autostart"]
        log(f"hrc-cell run ({a.perception}, phase lock {a.phase_lock}) -> {out}")
        logf = open(out / "run.log", "w")  # noqa: SIM115
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=logf, text=True)
        self.url = f"http://127.0.0.1:{port}/"
        threads = []
        browser = pw = None
        try:
            # generous bounds for starting (a loaded machine starts slowly), not figures
            deadline = time.monotonic() + 300
            while True:
                try:
                    self.get_status()
                    break
                except Exception:  # noqa: BLE001 - not listening yet
                    if proc.poll() is not None or time.monotonic() > deadline:
                        raise SystemExit(f"hrc-cell run did not start: see "
                                         f"{_log_tail(out)}") from None
                    time.sleep(0.5)
            for fn, fargs in ((self.poll, ()),
                              (self.feed_operator, (emu, rnd, LEAD_IN_FRAMES))):
                th = threading.Thread(target=fn, args=fargs, daemon=True)
                th.start()
                threads.append(th)
            if not a.no_browser:
                from playwright.sync_api import sync_playwright

                pw = sync_playwright().start()
                browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=[
                    "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                    "--disable-component-update", "--disable-sync", "--no-first-run"])
                page = browser.new_page()
                page.goto(self.url)
            # warm-up: the robot works and the first estimate is used
            deadline = time.monotonic() + 300
            while not (self.status.get("x_h_m") and self.status.get("state") in ACTIVE):
                if self.status.get("state") == "faulted":  # needs an operator: say why now
                    raise SystemExit(f"the cell faulted before it started working: "
                                     f"{self.status.get('fault')}: see {_log_tail(out)}")
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise SystemExit(f"the cell did not start working (state "
                                     f"{self.status.get('state')!r}, x_h "
                                     f"{self.status.get('x_h_m')}): see {_log_tail(out)}")
                time.sleep(0.2)
            pids = {"hrc_cell": proc.pid, "emulator": emu.proc.pid,
                    "perception": (self.status.get("timing") or {}).get("perception_pid")}
            groups = classify(pids)
            t1 = time.monotonic()
            cpu1 = cpu_of(groups, pids)
            st1 = self.get_status()["timing"]
            emu1 = emu.control.status()["stats"]
            if a.soak:
                for fn, fargs in ((self.inject_faults, (emu, random.Random(a.seed))),
                                  (self.operator_resets, ())):
                    th = threading.Thread(target=fn, args=fargs, daemon=True)
                    th.start()
                    threads.append(th)
            window = a.minutes * 60.0
            ref_t = min(60.0, window / 3.0)
            rss_ref = None
            page_state = None
            while time.monotonic() - t1 < window:
                if proc.poll() is not None:
                    raise SystemExit(f"hrc-cell run ended early: see {_log_tail(out)}")
                if rss_ref is None and time.monotonic() - t1 >= ref_t:
                    rss_ref = {k: rss_mb(v) for k, v in pids.items() if v}
                self.count_packages(emu)
                time.sleep(1.0)
            if page is not None:
                page_state = page.inner_text("#state")
            t2 = time.monotonic()
            cpu2 = cpu_of(groups, pids)
            st2 = self.get_status()["timing"]
            emu2 = emu.control.status()["stats"]
            rss_end = {k: rss_mb(v) for k, v in pids.items() if v}
            self.stop.set()
            proc.send_signal(signal.SIGINT)
            proc.wait(120)
        finally:
            self.stop.set()
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
            logf.close()
            if browser is not None:
                browser.close()
            if pw is not None:
                pw.stop()
            emu.stop()
        summary = json.loads((out / "summary.json").read_text())
        return self.figures(out, summary, t2 - t1, cpu1, cpu2, st1, st2, emu1, emu2, rss_ref,
                            rss_end, load0, page_state)

    # ------------------------------------------------------------------ figures
    def figures(self, out, summary, dt, cpu1, cpu2, st1, st2, emu1, emu2, rss_ref, rss_end,
                load0, page_state) -> dict:
        from runtime.dataset import read_events

        tm = summary["timing"]
        perc = tm.get("perception") or {}
        events = read_events(out / "data")
        decisions = [e["policy_wall_s"] * 1000.0 for e in events
                     if e["kind"] == "decision" and "policy_wall_s" in e]
        expected, recorded = samples(out / "data" / "samples.csv")
        sent = (emu2["sent_ticks"] - emu1["sent_ticks"]) / dt
        got = (st2["rtde_packages"] - st1["rtde_packages"]) / dt
        arrived = (st2["frames_arrived"] or 0) - (st1["frames_arrived"] or 0)
        processed = (st2["frames_processed"] or 0) - (st1["frames_processed"] or 0)
        pose = perc.get("pose_ms_p50")
        cpu_frame = perc.get("cpu_ms_per_frame")
        age99 = tm["x_h_age_ms"]["p99"]
        over99 = tm["tick_overrun_ms"]["p99"]
        growth = {k: round(100.0 * (rss_end[k] - rss_ref[k]) / rss_ref[k], 2)
                  for k in rss_end if rss_ref and rss_ref.get(k) and rss_end.get(k)}
        res = {
            "minutes": round(dt / 60.0, 2),
            "perception_mode": self.args.perception,
            "phase_lock": self.args.phase_lock,
            "phase_lock_wait_s": self.args.phase_lock_wait_s,
            "phase_lock_quantile": self.args.phase_lock_quantile,
            "reader_nice": self.args.reader_nice,
            "perception_nice": self.args.perception_nice,
            "tick_overrun_ms_p99": over99,
            "tick_ms_p99": tm["tick_ms"]["p99"],
            "x_h_age_ms_p50": tm["x_h_age_ms"]["p50"],
            "x_h_age_ms_p99": age99,
            "frames_processed_pct": round(100.0 * processed / arrived, 1) if arrived else None,
            "camera_recoveries": perc.get("camera_recoveries"),  # camera reopened after a stall
            "rtde_packages_per_s": round(got, 1),
            "emulator_sent_per_s": round(sent, 1),
            "rtde_received_pct": round(100.0 * got / sent, 2) if sent else None,
            "decision_ms_p99": (round(float(np.percentile(decisions, 99)), 2)
                                if decisions else None),
            "decisions": len(decisions),
            "samples_expected": expected,
            "samples_recorded": recorded,
            "cpu_pct": {k: round(100.0 * (cpu2[k] - cpu1.get(k, 0.0)) / dt, 1) for k in cpu2},
            "rss_mb": {k: round(v, 1) for k, v in rss_end.items() if v},
            "rss_growth_pct": growth,
            "pose_ms_p50": None if pose is None else round(pose, 2),
            # what the x_h age is made of: the frame's arrival in the perception process to its
            # estimate (pose, centroid, filter), the rest is the camera's delivery, the pipe to
            # the controller and the tick's wait for it
            "estimate_ms_p50": _r(perc.get("estimate_ms_p50")),
            "estimate_ms_p99": _r(perc.get("estimate_ms_p99")),
            "perception_cpu_ms_per_frame": None if cpu_frame is None else round(cpu_frame, 2),
            "tasks": summary.get("tasks"),
            "late_ticks": tm.get("late_ticks"),
            "tick_period_ms": tm.get("tick_period_ms"),
            "tick_shift_ms": tm.get("tick_shift_ms"),
            "phase_lock_figures": tm.get("phase_lock"),
            "overload_warnings": sum(1 for e in events if e["kind"] == "warning"
                                     and str(e.get("warning", "")).startswith("overload")),
            # the cell's own CPU watch (runtime/controller/cpuwatch.py, what the operator
            # sees): per process the most it waited for a core in any 2 s interval
            "cpu_watch_max_wait_pct": (summary.get("cpu") or {}).get("max_wait_pct"),
            "page_state": page_state,
            "fault": summary.get("fault"),
            "cpu_cores": os.cpu_count(),
            "load_avg_1min_before": round(load0[0], 2),
            "load_avg_1min_after": round(os.getloadavg()[0], 2),
        }
        if pose:
            res["x_h_age_p99_over_pose_p50"] = round(age99 / pose, 2) if age99 else None
            res["perception_cpu_over_pose"] = round(cpu_frame / pose, 2) if cpu_frame else None
        res["targets_met"] = {
            "x_h_age_p99_le_1.5x_pose_p50": (res.get("x_h_age_p99_over_pose_p50") or 99) <= 1.5,
            "perception_cpu_le_1.3x_pose": (res.get("perception_cpu_over_pose") or 99) <= 1.3,
            "rtde_received_ge_95pct": (res["rtde_received_pct"] or 0) >= 95.0,
            "tick_overrun_p99_le_20ms": (over99 if over99 is not None else 99) <= 20.0,
            "no_sample_lost": recorded >= expected,
            "rss_growth_lt_5pct": bool(growth) and max(growth.values()) < 5.0,
        }
        if self.args.soak:
            rec = [f for f in self.faults if f["recovered_s"] is not None]
            res["faults_injected"] = len(self.faults)
            res["faults_recovered"] = len(rec)
            res["max_recovery_s"] = max((f["recovered_s"] for f in rec), default=None)
            res["faults"] = {k: sum(1 for f in self.faults if f["kind"] == k)
                             for k in ("protective_stop", "drop", "freeze")}
            res["controller_faults"] = self.controller_faults
            # what the driver saw of the stream apart from the faults (a dropped connection,
            # a frozen stream lose packages by design)
            pct, share = self.received_outside_faults()
            res["rtde_received_pct_outside_faults"] = pct
            res["window_share_outside_faults"] = share
            res["targets_met"]["every_fault_recovered"] = (len(rec) == len(self.faults)
                                                           and not self.controller_faults)
        res["bench_errors"] = self.errors[-5:]
        res["out"] = str(out)
        return res


def samples(csv_path: Path) -> tuple[int, int]:
    """(10 Hz slots while recording, rows written): per recording span (``run`` id), the slots
    from its first row to its last; a late or lost tick shows as a gap."""
    import csv

    spans: dict[str, list[float]] = {}
    rows = 0
    with open(csv_path) as f:
        for r in csv.DictReader(f):
            spans.setdefault(r["run"], []).append(float(r["t_s"]))
            rows += 1
    expected = sum(int(round((max(t) - min(t)) / 0.1)) + 1 for t in spans.values())
    return expected, rows


def _log_tail(out: Path, lines: int = 8) -> str:
    """``run.log``'s path and its last lines (a smoke run's directory is removed after it)."""
    try:
        tail = (out / "run.log").read_text(errors="replace").splitlines()[-lines:]
    except OSError:
        tail = []
    return "\n".join([str(out / "run.log"), *(ln[:400] for ln in tail)])


def _free_port() -> int:
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=None,
                    help="measurement window, wall time (default 10; --soak: 120)")
    ap.add_argument("--soak", action="store_true", help="inject faults; the operator leaves "
                    "the camera's view at the refill shelf")
    ap.add_argument("--perception", choices=tuple(PERCEPTION), default="optimized")
    ap.add_argument("--phase-lock", choices=("on", "off"), default="on",
                    help="the 10 Hz tick phase-locked to the camera's frames (station "
                    "[controller] phase_lock; runtime/controller/phase.py)")
    ap.add_argument("--phase-lock-wait-s", type=float, default=0.015,
                    help="how long a phase-locked tick waits at most for its frame's estimate")
    ap.add_argument("--phase-lock-quantile", type=float, default=0.9,
                    help="the quantile of the estimates' latency a phase-locked tick is planned "
                    "at (the rest it waits for)")
    ap.add_argument("--reader-nice", type=int, default=0,
                    help="[robot] reader_nice: the RTDE receiver process's nice value (below 0 "
                    "needs root or CAP_SYS_NICE)")
    ap.add_argument("--perception-nice", type=int, default=0,
                    help="[perception] nice: the perception worker's nice value (below 0 needs "
                    "root or CAP_SYS_NICE)")
    ap.add_argument("--model", help="greedy's model (default: trained here, cached)")
    ap.add_argument("--out", help="keep the run's files here (default: a temporary directory)")
    ap.add_argument("--cache", default=str(CACHE))
    ap.add_argument("--seed", type=int, default=14, help="fault injection's seed")
    ap.add_argument("--fault-every-s", type=float, default=100.0,
                    help="--soak: mean time between faults (uniform in 0.5x-1.5x)")
    ap.add_argument("--no-browser", action="store_true")
    ap.add_argument("--smoke", action="store_true", help="a tiny model, a short round, 15 s "
                    "(temporary cache)")
    args = ap.parse_args()
    if args.minutes is None:
        args.minutes = 0.25 if args.smoke else 120.0 if args.soak else 10.0
    tmp = None
    if args.smoke:
        tmp = tempfile.TemporaryDirectory(prefix="realtime-cell-smoke-")
        args.cache = tmp.name
        args.out = args.out or str(Path(tmp.name) / "run")
    try:
        res = Run(args).run()
    finally:
        if tmp is not None:
            tmp.cleanup()
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
