"""One message must never decide a flight: the stamp attacks of issue 12 against running stacks.

Each run is `aca up` (its own router, one process per service) with an
attacker: a Zenoh session of its own (under ``--secure``, one holding the
certificate of a service, publishing on that service's own key) that
watches the sim's ticks and, at a chosen one, publishes forged messages.
Each run must fly safely (no loss of separation; in lockstep exactly the
clean flight), its report must say what came that the sim never sent
(exit 1) or fly on silently where nothing reached the report's keys, and
the health of every service must count what it refused.
"""

from __future__ import annotations

import csv
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import msgspec
import numpy as np
import pytest

from uav_aca.schemas import (MAX_TRACKS, AvoidanceCommand, Detections, Header, Health, Track, Tracks, VehicleState,
                             key, load_scenario, wildcard)
from uav_aca.services.report import write_report
from uav_aca.services.graph import UNANSWERED
from uav_aca.services.runtime.node import future_reason, stale_reason, unawaited_reason
from uav_aca.services.runtime.zenoh_bus import ZenohBus, zenoh_config
from uav_aca.services.secure import VIEWER, identity
from uav_aca.services.simulate import fly

ROOT = Path(__file__).resolve().parents[1]
PAPER = (ROOT / "deploy" / "scenarios" / "paper.toml").read_text()
DT_NS = 50_000_000
S = 1_000_000_000


def paper(tmp_path, duration_s: float, intruder_x: float = 4000.0) -> Path:
    """The paper encounter, ``duration_s`` long, the intruder starting at ``intruder_x`` (closest approach
    at ``intruder_x / 80`` s)."""
    path = tmp_path / "paper.toml"
    path.write_text(PAPER.replace("duration_s = 260.0", f"duration_s = {duration_s}")
                    .replace("position = [4000.0, 30.0", f"position = [{intruder_x}, 30.0"))
    return path


TRACKS_OVER_LIMIT = f"decode tracks: Expected `array` of length <= {MAX_TRACKS} - at `$.tracks`"


class Attack:
    """`aca up` on ``path`` and an attacker session that calls ``inject(attack, tick)`` on each new tick of the
    own UAV's truth (from the Zenoh thread), knowing the latest truth of every vehicle and the latest
    command (``truths``, ``commands``), and collecting every service's health."""

    def __init__(self, tmp_path, path: Path, inject, *args: str, as_identity: str | None = None):
        """``as_identity``: under ``--secure``, the attacker holds that identity's certificate (and a
        viewer's session watches)."""
        self.ns = f"test/{uuid.uuid4().hex[:10]}"
        self.out = tmp_path / "up"
        self.scenario = load_scenario(path)
        self.inject, self.as_identity = inject, as_identity
        self.health: dict[tuple[str, str], Health] = {}
        self.truths: dict[str, VehicleState] = {}
        self.commands: dict[str, AvoidanceCommand] = {}
        self.bus = self.watch = None
        self.proc = subprocess.Popen([sys.executable, "-m", "uav_aca.services.cli", "up", str(path), "--namespace",
                                      self.ns, "--out", str(self.out), *args], cwd=ROOT, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        self.output: list[str] = []
        self._reader = threading.Thread(target=lambda: self.output.extend(self.proc.stdout), daemon=True)
        self._reader.start()
        self._tick = -1

    def run(self, timeout_s: float) -> tuple[int, str]:
        """Attack until ``aca up`` ends: its exit status and output (stdout and stderr)."""
        try:
            deadline = time.monotonic() + timeout_s
            while not any(" router " in line for line in self.output):
                assert self.proc.poll() is None and time.monotonic() < deadline, "".join(self.output)[-3000:]
                time.sleep(0.05)
            router = next(line for line in self.output if " router " in line).split(" router ")[1].split(",")[0]
            self.bus = self._session(router, self.as_identity)
            self.watch = self._session(router, VIEWER) if self.as_identity else self.bus
            decode = {t: msgspec.json.Decoder(c).decode for t, c in
                      (("health", Health), ("truth", VehicleState), ("command", AvoidanceCommand))}
            self.watch.subscribe(wildcard("health", self.ns), lambda k, p: self._on_health(decode["health"](p)))
            self.watch.subscribe(wildcard("command", self.ns), lambda k, p: self._on_command(decode["command"](p)))
            self.watch.subscribe(wildcard("truth", self.ns), lambda k, p: self._on_truth(decode["truth"](p)))
            self.proc.wait(timeout=max(1.0, deadline - time.monotonic()))
            self._reader.join(timeout=10)
            return self.proc.returncode, "".join(self.output)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
            for bus in {self.bus, self.watch} - {None}:
                bus.close()

    def _session(self, router: str, name: str | None) -> ZenohBus:
        """A plain client of ``router``, or under ``--secure`` a TLS client with ``name``'s certificate."""
        if name is None:
            return ZenohBus(zenoh_config(mode="client", connect=[router]))
        return ZenohBus(zenoh_config(mode=None, connect=[router], file=self.out / "zenoh" / f"{name}.json5"))

    def _on_health(self, h: Health) -> None:
        self.health[(h.service, h.vehicle)] = h

    def _on_command(self, c: AvoidanceCommand) -> None:
        self.commands[c.vehicle] = c

    def _on_truth(self, t: VehicleState) -> None:
        tick = t.header.stamp_ns // DT_NS
        if self._tick >= 0 and tick > self._tick + 1:  # the attacker hears its own forged truths too
            return
        self.truths[t.vehicle] = t
        if t.vehicle == "uav2" and (tick == self._tick + 1 or self._tick < 0) and len(self.truths) == 2:
            self._tick = tick
            self.inject(self, tick)

    def forge(self, topic: str, vehicle: str, msg, stamp_ns: int) -> None:
        """Publish ``msg`` on ``topic`` of ``vehicle``, re-stamped at ``stamp_ns``."""
        msg = msgspec.structs.replace(msg, header=msgspec.structs.replace(msg.header, stamp_ns=stamp_ns))
        self.bus.publish(key(topic, vehicle, self.ns), msgspec.json.encode(msg))

    def rejected(self, service: str, vehicle: str, reason: str) -> int:
        h = self.health[(service, vehicle)]
        return next((r.count for r in h.rejects_by_reason if r.reason == reason), 0)

    def trajectory(self) -> bytes:
        return (self.out / "trajectory.csv").read_bytes()


def clean_trajectory(tmp_path, scenario) -> bytes:
    flight = fly(scenario)
    write_report(tmp_path / "clean", scenario, flight.truths, flight.consumed_commands())
    return (tmp_path / "clean" / "trajectory.csv").read_bytes()


def min_separation(trajectory: bytes) -> float:
    by_tick: dict[str, dict[str, tuple[float, ...]]] = {}
    for r in csv.DictReader(trajectory.decode().splitlines()):
        by_tick.setdefault(r["t_s"], {})[r["vehicle"]] = tuple(float(r[c]) for c in ("x", "y", "z"))
    return min(sum((a - b) ** 2 for a, b in zip(v["uav1"], v["uav2"])) ** 0.5 for v in by_tick.values())


@pytest.mark.timeout(300)
def test_lockstep_forged_ticks_fly_nothing_and_the_report_says_what_came(tmp_path):
    """Truths of every vehicle 59 s ahead at t = 10 s; truths and a command stamped at the scenario's end at
    t = 25 s; commands for ticks 2 to 41 ahead pre-published at t = 30 s; three tracks messages of 1,000
    tracks each at t = 15 s: the flight is the clean one to
    the last bit and to its last tick, the run fails (exit 1) naming them (a command for the last tick,
    which no sim flies, is no evidence either way), and every service counts them."""
    path = paper(tmp_path, 60.0)
    scenario = load_scenario(path)
    clean = clean_trajectory(tmp_path, scenario)
    end = round(scenario.duration_s * S)

    def inject(a: Attack, tick: int) -> None:
        now = tick * DT_NS
        if now == 10 * S:
            for v in ("uav1", "uav2"):
                a.forge("truth", v, a.truths[v], now + 59 * S)
        elif now == 25 * S:
            for v in ("uav1", "uav2"):
                a.forge("truth", v, a.truths[v], end)
            a.forge("command", "uav2", a.commands["uav2"], end)
        elif now == 30 * S:
            # Ahead of the attacker's tick and of the command it copies: under load it may have heard later
            # commands than truths, and one re-stamped at its own stamp would be a replay, not a forgery.
            base = max(now, a.commands["uav2"].header.stamp_ns)
            for k in range(2, 42):
                a.forge("command", "uav2", a.commands["uav2"], base + k * DT_NS)
        elif now == 15 * S:  # three tracks messages of 1,000 tracks (they hung the solver): over the limit
            intruder = a.truths["uav1"]
            flood = [Track(track_id=f"t{i}", status="confirmed", position=intruder.position,
                           velocity=intruder.velocity, covariance=np.eye(6).ravel().tolist()) for i in range(1000)]
            for k in range(3):
                header = Header(stamp_ns=now + k * DT_NS, seq=k, source="estimation")
                a.bus.publish(key("tracks", "uav2", a.ns), msgspec.json.encode(
                    Tracks(header=header, vehicle="uav2", tracks=flood)))

    attack = Attack(tmp_path, path, inject)
    code, err = attack.run(timeout_s=240)
    assert code == 1 and "exited with status" not in err, err[-3000:]
    assert attack.trajectory() == clean  # every tick flown, none forged: the clean flight bit for bit
    assert ("the report is not evidence of the run: messages outside the sim's tick sequence: "
            "40 command not flown, 4 truth ahead of the sequence") in err, err[-3000:]
    assert "truth of uav1 at t = 69.00 s after t = " in err, err[-3000:]  # the collector had seen t = 10 s or so
    assert attack.rejected("perception", "uav2", unawaited_reason("truth")) == 4
    for service in ("conflict", "avoidance"):
        assert attack.rejected(service, "uav2", unawaited_reason("truth")) == 2
    # The attacker hears the ticks late: of its commands ahead, some are behind the sim by then, one may be
    # of the tick the sim awaits; every one is refused (none answers a truth the sim sent).
    assert sum(attack.rejected("sim", "world", r) for r in (stale_reason("command"), unawaited_reason("command"),
                                                           UNANSWERED)) == 41
    for service in ("conflict", "avoidance"):
        assert attack.rejected(service, "uav2", TRACKS_OVER_LIMIT) == 3
    print(f"lockstep attacked: min separation {min_separation(attack.trajectory()):.1f} m, as clean")


@pytest.mark.timeout(300)
def test_realtime_one_command_and_two_truths_ahead_are_refused_by_the_clock(tmp_path):
    """Real time, at t = 5 s: one command stamped 59.5 s ahead (once flown and kept as the last, it had the
    sim refuse the next 1,191 true ones: 31.6 m) and the truths of both vehicles 59 s ahead. The sim, and
    every service, refuses them by its own clock; the flight avoids as the clean one does; the run fails
    (exit 1) naming them."""
    path = paper(tmp_path, 22.0, intruder_x=1200.0)  # closest approach at 15 s
    clean = min_separation(clean_trajectory(tmp_path, load_scenario(path)))

    def inject(a: Attack, tick: int) -> None:
        if tick * DT_NS == 5 * S:
            a.forge("command", "uav2", a.commands["uav2"], tick * DT_NS + 59_500_000_000)
            for v in ("uav1", "uav2"):
                a.forge("truth", v, a.truths[v], tick * DT_NS + 59 * S)

    attack = Attack(tmp_path, path, inject, "--realtime")
    code, err = attack.run(timeout_s=240)
    assert code == 1 and "exited with status" not in err, err[-3000:]
    assert ("messages outside the sim's tick sequence: 1 command ahead of the sequence, "
            "2 truth ahead of the sequence") in err, err[-3000:]
    attacked = min_separation(attack.trajectory())
    print(f"real time: min separation {attacked:.1f} m attacked, {clean:.1f} m clean (lockstep)")
    assert abs(attacked - clean) < REALTIME_BOUND_M and attacked > 150.0
    assert attack.rejected("sim", "world", future_reason("command")) == 1
    assert attack.rejected("perception", "uav2", future_reason("truth")) == 2
    for service in ("conflict", "avoidance"):
        # The forged truth, and on a loaded host a few true ones: a node's live clock is the newest stamp it
        # took plus the wall time since, so a true message taken late sets it back by its delay and the next,
        # on time, can look ahead by more than the lead (4 more in one of them in a CI dry run of 1,530 s,
        # where the flight still kept within REALTIME_BOUND_M of the clean one, checked above).
        assert 1 <= attack.rejected(service, "uav2", future_reason("truth")) <= 10


REALTIME_BOUND_M = 5.0
"""A real-time run is paced by the wall clock (a command may miss its tick), so its minimum separation is
the lockstep one's within this much, attacked or not."""


@pytest.mark.timeout(300)
def test_secure_a_compromised_perception_s_detections_ahead_cost_one_message(tmp_path):
    """Under ``--secure``, the certificate of ``perception.uav2`` publishes on its own key, at t = 10 s, one
    ``Detections`` stamped 59 s ahead (taken, it had estimation refuse 1,180 true ones: 30.9 m): estimation
    refuses it as a tick it does not await and counts it, and the flight is the clean one bit for bit."""
    path = paper(tmp_path, 20.0)
    scenario = load_scenario(path)
    clean = clean_trajectory(tmp_path, scenario)

    def inject(a: Attack, tick: int) -> None:
        if tick * DT_NS == 10 * S:
            own = a.truths["uav2"]
            ahead = Detections(header=Header(stamp_ns=tick * DT_NS + 59 * S, seq=tick, source="perception"),
                               vehicle="uav2", detections=[], observer_position=own.position,
                               observer_velocity=own.velocity)
            a.bus.publish(key("detections", "uav2", a.ns), msgspec.json.encode(ahead))

    attack = Attack(tmp_path, path, inject, "--secure", as_identity=identity("perception", "uav2"))
    code, err = attack.run(timeout_s=240)
    assert code == 0, err[-3000:]  # nothing reached the report's keys: the run is what the sim flew
    assert attack.trajectory() == clean
    assert attack.rejected("estimation", "uav2", unawaited_reason("detections")) == 1
