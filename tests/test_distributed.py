"""The stack as real processes on a real Zenoh: `aca up` against `aca simulate`.

Every run starts its own router on a free loopback port (multicast scouting
off) under a unique namespace, and every test has a timeout.
"""

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "deploy" / "scenarios"


def aca(*args):
    return [sys.executable, "-m", "uav_aca.services.cli", *args]


def namespace():
    return f"test/{uuid.uuid4().hex[:10]}"


def scenario(tmp_path, name, *, duration=None, sensors=None):
    text = (SCENARIOS / f"{name}.toml").read_text()
    if duration is not None:
        text = text.replace(text.split("duration_s = ")[1].split("\n")[0], f"{duration}", 1)
    if sensors is not None:
        text += f"\n[sensors]\nkind = \"{sensors}\"\n"
    path = tmp_path / f"{name}-{sensors or 'perfect'}.toml"
    path.write_text(text)
    return path


def run(args, timeout):
    return subprocess.run(aca(*args), cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def up_and_simulate(tmp_path, path):
    up = run(["up", str(path), "--namespace", namespace(), "--out", str(tmp_path / "up")], timeout=240)
    assert up.returncode == 0, up.stderr[-3000:]
    sim = run(["simulate", str(path), "--out", str(tmp_path / "sim")], timeout=240)
    assert sim.returncode == 0, sim.stderr[-3000:]
    return tmp_path / "up", tmp_path / "sim"


@pytest.mark.timeout(300)
@pytest.mark.parametrize("sensors", [None, "radar"])
def test_up_is_byte_identical_to_simulate(tmp_path, sensors):
    path = scenario(tmp_path, "paper", duration=70.0, sensors=sensors)
    up, sim = up_and_simulate(tmp_path, path)
    assert (up / "trajectory.csv").read_bytes() == (sim / "trajectory.csv").read_bytes()
    summary = json.loads((up / "summary.json").read_text())
    assert not summary["loss_of_separation"] and summary["vehicles"]["uav2"]["time_in_mode_s"]["avoid"] > 10
    assert summary == json.loads((sim / "summary.json").read_text())
    for name in ("router", "sim-world", "perception-uav2", "estimation-uav2", "conflict-uav2", "avoidance-uav2"):
        assert (up / "logs" / f"{name}.log").exists()
    for service in ("sim", "perception", "estimation", "conflict", "avoidance", "viz"):
        vehicle = "world" if service == "sim" else "uav2"
        log = (up / "logs" / f"{service}-{vehicle}.log").read_text()
        name = f"{service}[{vehicle}]"  # how far it got, what it compiled, what it rejected: in its log
        assert f"{name}: uav-aca " in log and "(sha256 " in log and "; in: " in log and "; out: " in log, log
        assert f"{name}: first output " in log and (service == "sim" or f"{name}: first input " in log), log
        assert f"{name}: 0 kernel functions compiled in this process" in log, log  # the launcher compiled them
        assert f"{name}: 0 rejected of " in log, log


@pytest.mark.timeout(300)
def test_up_flies_jsbsim_as_simulate_does(tmp_path):
    """The sim process flies the JSBSim vehicle: the same trajectory as in-process, byte for byte."""
    up, sim = up_and_simulate(tmp_path, scenario(tmp_path, "paper_jsbsim", duration=60.0))
    assert (up / "trajectory.csv").read_bytes() == (sim / "trajectory.csv").read_bytes()
    summary = json.loads((up / "summary.json").read_text())
    assert not summary["loss_of_separation"] and summary["vehicles"]["uav2"]["dynamics"] == "jsbsim"


@pytest.mark.timeout(300)
def test_two_equipped_vehicles_both_avoid(tmp_path):
    path = scenario(tmp_path, "two_equipped", duration=110.0)
    out = tmp_path / "up"
    up = run(["up", str(path), "--namespace", namespace(), "--out", str(out)], timeout=240)
    assert up.returncode == 0, up.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["loss_of_separation"]
    for vehicle in ("east", "north"):
        assert summary["vehicles"][vehicle]["time_in_mode_s"]["avoid"] > 10, summary["vehicles"]


def children_of(pid):
    """Pids whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry))
    return out


def cmdline(pid):
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


@pytest.mark.timeout(240)
def test_killed_service_without_a_restart_left_fails_the_launch_loudly(tmp_path):
    path = scenario(tmp_path, "paper")
    out = tmp_path / "up"
    proc = subprocess.Popen(aca("up", str(path), "--namespace", namespace(), "--out", str(out), "--max-restarts", "0"),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        victim = None
        deadline = time.monotonic() + 180
        while victim is None and time.monotonic() < deadline:
            for pid in children_of(proc.pid):
                if "service avoidance" in cmdline(pid):
                    victim = pid
            time.sleep(0.2)
        assert victim is not None, "avoidance process never started"
        log = out / "logs" / "avoidance-uav2.log"  # services up, the sim stepping: avoidance has answered
        while "first output" not in (log.read_text() if log.exists() else "") and time.monotonic() < deadline:
            time.sleep(0.05)
        assert proc.poll() is None
        os.kill(victim, signal.SIGKILL)
        _, stderr = proc.communicate(timeout=60)
        assert proc.returncode == 1
        assert "FAILED" in stderr and "avoidance-uav2 exited with status -9" in stderr
        assert (out / "logs" / "avoidance-uav2.log").exists()
        for pid in children_of(proc.pid):
            pytest.fail(f"left a child behind: {cmdline(pid)}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.timeout(240)
def test_realtime_run_paces_on_the_wall_clock_and_measures_latency(tmp_path):
    path = scenario(tmp_path, "paper", duration=6.0)
    out, rec = tmp_path / "rt", tmp_path / "rt.mcap"
    started = time.monotonic()
    up = run(["up", str(path), "--realtime", "--namespace", namespace(), "--out", str(out), "--record", str(rec)],
             timeout=200)
    assert up.returncode == 0, up.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["loss_of_separation"]
    wall_s = time.monotonic() - started
    assert wall_s >= 6.0  # 6 s of scenario took at least 6 s of wall time
    with open(rec, "rb") as f:
        sim_health = [json.loads(m.data) for _, c, m in make_reader(f).iter_messages()
                      if c.topic.endswith("/world/health/sim")]
    last = sim_health[-1]
    # How fast the loop closes is a benchmark's question (`aca bench`), not a test's on a shared machine:
    # here the figures only have to be measured, ordered and in microseconds (no sample outlives the run).
    assert 0 < last["latency_p50_us"] <= last["latency_p99_us"] < wall_s * 1e6


@pytest.mark.timeout(400)
def test_two_coordinating_vehicles_announce_over_zenoh_and_fly_as_in_process(tmp_path):
    """Both cooperative UAVs `coordinate`: the leader's announcements cross Zenoh, the follower flies their
    complement, the recording holds them, and the run is byte-identical to the in-process one."""
    path = scenario(tmp_path, "two_equipped", duration=30.0)
    path.write_text(path.read_text().replace("cooperative = true", "cooperative = true\ncoordinates = true"))
    rec = tmp_path / "up.mcap"
    up = run(["up", str(path), "--namespace", namespace(), "--out", str(tmp_path / "up"), "--record", str(rec)],
             timeout=300)
    assert up.returncode == 0, up.stderr[-3000:]
    sim = run(["simulate", str(path), "--out", str(tmp_path / "sim")], timeout=240)
    assert sim.returncode == 0, sim.stderr[-3000:]
    assert (tmp_path / "up" / "trajectory.csv").read_bytes() == (tmp_path / "sim" / "trajectory.csv").read_bytes()
    with open(rec, "rb") as f:
        told = [json.loads(m.data) for _, c, m in make_reader(f).iter_messages()
                if c.topic.endswith("/avoidance/coordination")]
    bases = {v: [t["basis"] for t in told if t["vehicle"] == v] for v in ("east", "north")}
    assert len(bases["east"]) == len(bases["north"]) == 601  # every tick, so that the follower can wait for it
    assert set(bases["east"]) == {"clear", "lead"} and bases["east"].count("lead") > 500  # the lower id leads
    assert set(bases["north"]) <= {"clear", "announced", "no announcement"}
    assert bases["north"].count("announced") >= bases["east"].count("lead") - 1  # each heeded a tick later
