"""`aca replay`: rerun the services on a recording's inputs and compare, byte for byte.

Like PX4's replay and copper-rs's resimulation: the recorded inputs of a
stage (default: the truth, so perception onward reruns; ``detections`` for
a real flight's sensor log) are fed, in recorded order, to the same
services — separate processes over Zenoh, or the memory bus with
``in_process`` — in lockstep: the inputs of the next stamp go out only once
every rerun service has answered the previous one. Every output is compared
with the recorded one; recorded outputs are never republished as if they
had been computed. The services run in a namespace of their own, so a
replay never talks to a live system.
"""

from __future__ import annotations

import json
import threading
import time
import tomllib
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import msgspec

from schemas import Scenario, key, split_key, stamp_of
from services.graph import Core, instances, make_core

STAGES = ("truth", "detections", "tracks", "assessment")
PACE_TIMEOUT_S = 30.0


class ReplayError(RuntimeError):
    pass


@dataclass
class Recording:
    """What replay needs from an MCAP file: its messages, scenario text and namespace."""

    path: Path
    namespace: str
    scenario_text: str
    messages: list[tuple[str, int, bytes]]  # (key, log_time_ns, data) in file order

    @classmethod
    def read(cls, path: str | Path) -> "Recording":
        from mcap.exceptions import McapError
        from mcap.reader import make_reader

        path = Path(path)
        try:
            with open(path, "rb") as f:
                reader = make_reader(f)
                messages = [(ch.topic, msg.log_time, msg.data) for _, ch, msg in reader.iter_messages(log_time_order=False)]
                f.seek(0)
                attachments = [a for a in make_reader(f).iter_attachments() if a.name.endswith(".toml")]
                f.seek(0)
                meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
        except (McapError, OSError, ValueError) as exc:
            raise ReplayError(f"{path}: not a readable recording ({exc})") from None
        if not attachments:
            raise ReplayError(f"{path}: no scenario attachment; record with --scenario")
        namespace = meta.get("aca", {}).get("namespace") or messages[0][0].split("/")[0]
        return cls(path, namespace, attachments[0].data.decode(), messages)


def apply_overrides(scenario_text: str, overrides: list[str]) -> Scenario:
    """The scenario with ``section.field=value`` overrides applied (values in TOML syntax)."""
    data = tomllib.loads(scenario_text)
    for item in overrides:
        path, sep, raw = item.partition("=")
        if not sep:
            raise ReplayError(f"--config {item!r}: expected section.field=value")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw  # a bare string
        node = data
        *parents, leaf = path.strip().split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    try:
        return msgspec.convert(data, Scenario)
    except msgspec.ValidationError as exc:
        raise ReplayError(f"--config: {exc}") from None


def rerun_instances(scenario: Scenario, stage: str) -> tuple[list[Core], set[str]]:
    """The cores downstream of ``stage`` and the topics to feed them from the recording."""
    if stage not in STAGES:
        raise ReplayError(f"--from {stage!r}: one of {', '.join(STAGES)}")
    cores = [make_core(s, scenario, v) for s, v in instances(scenario) if s != "sim"]
    produced = {stage}
    rerun: list[Core] = []
    changed = True
    while changed:  # transitive closure, graph order preserved
        changed = False
        for core in cores:
            if core not in rerun and any(slot.topic in produced for slot in core.inputs) \
                    and stage not in core.outputs:
                rerun.append(core)
                produced |= set(core.outputs)
                changed = True
    rerun.sort(key=cores.index)
    outputs = {t for core in rerun for t in core.outputs}
    fed = {slot.topic for core in rerun for slot in core.inputs} - outputs
    return rerun, fed


def first_difference(a, b, path: str = "$") -> str | None:
    """The JSON path of the first difference between two decoded messages, with both values."""
    if type(a) is not type(b):
        return f"{path}: {a!r} != {b!r}"
    if isinstance(a, dict):
        for k in list(a) + [k for k in b if k not in a]:
            if k not in a or k not in b:
                return f"{path}.{k}: {'absent' if k not in a else a[k]!r} != {'absent' if k not in b else b[k]!r}"
            d = first_difference(a[k], b[k], f"{path}.{k}")
            if d:
                return d
        return None
    if isinstance(a, list):
        for i, (x, y) in enumerate(zip(a, b)):
            d = first_difference(x, y, f"{path}[{i}]")
            if d:
                return d
        return None if len(a) == len(b) else f"{path}: {len(a)} items != {len(b)} items"
    return None if a == b else f"{path}: {a!r} != {b!r}"


@dataclass
class Report:
    """The outcome of a replay: counts and the first divergence (recorded vs replayed)."""

    compared: int = 0
    identical: int = 0
    not_recorded: int = 0
    missing: int = 0
    first_divergence: dict | None = None

    @property
    def identical_run(self) -> bool:
        return self.compared > 0 and self.compared == self.identical and self.missing == 0

    def to_dict(self) -> dict:
        return {"compared": self.compared, "identical": self.identical, "not_recorded": self.not_recorded,
                "missing": self.missing, "first_divergence": self.first_divergence,
                "result": "identical" if self.identical_run else "diverged"}


@dataclass
class _Outputs:
    """Replayed outputs by (topic, vehicle, stamp), in arrival order."""

    namespace: str
    got: dict[tuple[str, str, int], bytes] = field(default_factory=dict)
    order: list[tuple[str, str, int]] = field(default_factory=list)

    def handle(self, k: str, payload: bytes) -> None:
        parts = split_key(k, self.namespace)
        ident = (parts.topic.name, parts.vehicle, stamp_of(payload)[0])
        self.got[ident] = payload
        self.order.append(ident)


def _compare(recorded: list[tuple[tuple[str, str, int], bytes]], replayed: _Outputs) -> Report:
    report = Report()
    recorded_ids = set()
    for ident, data in recorded:
        recorded_ids.add(ident)
        got = replayed.got.get(ident)
        if got is None:
            report.missing += 1
            if report.first_divergence is None:
                report.first_divergence = {"topic": ident[0], "vehicle": ident[1], "stamp_ns": ident[2],
                                           "field": "message not reproduced"}
            continue
        report.compared += 1
        if got == data:
            report.identical += 1
        elif report.first_divergence is None:
            rec, rep = json.loads(data), json.loads(got)
            report.first_divergence = {
                "topic": ident[0], "vehicle": ident[1], "stamp_ns": ident[2],
                "t_s": ident[2] * 1e-9, "seq": rec.get("header", {}).get("seq"),
                "field": first_difference(rec, rep) or "encoding differs",
            }
    report.not_recorded = sum(1 for i in replayed.order if i not in recorded_ids)
    return report


def replay(path: str | Path, *, stage: str = "truth", overrides: list[str] = (), in_process: bool = False,
           record: str | Path | None = None, log=None) -> Report:
    """Replay ``path`` from ``stage``; the comparison report (ReplayError if it cannot run)."""
    rec = Recording.read(path)
    scenario = apply_overrides(rec.scenario_text, list(overrides))
    cores, fed = rerun_instances(scenario, stage)
    outputs_topics = {t for c in cores for t in c.outputs}
    inputs: dict[int, list[tuple[str, str, bytes]]] = {}
    recorded_outputs: list[tuple[tuple[str, str, int], bytes]] = []
    for k, log_time, data in rec.messages:
        try:
            parts = split_key(k, rec.namespace)
        except ValueError:
            continue  # not a registry key (viz, health of something else)
        topic = parts.topic.name
        if topic in fed:
            inputs.setdefault(log_time, []).append((topic, parts.vehicle, data))
        elif topic in outputs_topics:
            recorded_outputs.append(((topic, parts.vehicle, log_time), data))
    if not inputs:
        raise ReplayError(f"{path}: no recorded {', '.join(sorted(fed))} messages to replay from")
    produced = {(t, c.vehicle) for c in cores for t in c.outputs}
    expected = {(t, c.vehicle) for c in cores for t in c.outputs if t not in c.optional_outputs}
    namespace = f"replay/{uuid.uuid4().hex[:8]}"
    replayed = _Outputs(namespace)
    runner = _run_in_process if in_process else _run_distributed
    runner(scenario, cores, inputs, produced, expected, replayed, namespace)
    if record:
        _write_replay(record, rec, inputs, replayed, list(overrides), stage)
    return _compare(recorded_outputs, replayed)


def _write_replay(path, rec: Recording, inputs, replayed: _Outputs, overrides: list[str], stage: str) -> None:
    """The replay as a recording of its own: each stamp's fed inputs, then what the services answered.

    Keys are those of the original namespace, so the file reads, inspects and
    replays like the original.
    """
    from services.recorder import RecordingWriter

    by_stamp: dict[int, list[tuple[str, str, int]]] = {}
    for ident in replayed.order:
        by_stamp.setdefault(ident[2], []).append(ident)
    with open(path, "wb") as f:
        writer = RecordingWriter(f, rec.namespace)
        writer.start()
        writer.add_attachment(rec.path.stem + ".toml", "application/toml", rec.scenario_text.encode(), log_time=0)
        writer.add_metadata("aca", {"namespace": rec.namespace, "replay_of": str(rec.path), "from": stage,
                                    "overrides": ",".join(overrides)})
        for stamp in sorted(inputs):
            for topic, vehicle, data in inputs[stamp]:
                writer.write(key(topic, vehicle, rec.namespace), data, stamp)
            for topic, vehicle, _ in by_stamp.get(stamp, []):
                writer.write(key(topic, vehicle, rec.namespace), replayed.got[(topic, vehicle, stamp)], stamp)
        writer.finish()


def _feed(publish, inputs, expected, replayed, namespace, wait) -> None:
    """Publish each stamp's inputs, then wait until every expected output of that stamp is in."""
    for stamp in sorted(inputs):
        for topic, vehicle, data in inputs[stamp]:
            publish(key(topic, vehicle, namespace), data)
        wait(lambda: all((t, v, stamp) in replayed.got for t, v in expected), stamp)


def _run_in_process(scenario, cores, inputs, produced, expected, replayed, namespace) -> None:
    from services.runtime.bus import MemoryBus
    from services.runtime.node import Node

    bus = MemoryBus()
    for t, v in sorted(produced):
        bus.subscribe(key(t, v, namespace), replayed.handle)
    for core in cores:
        Node(core, bus, namespace)

    def wait(done, stamp):
        if not done():
            raise ReplayError(f"the services gave no complete output for stamp {stamp}")

    _feed(bus.publish, inputs, expected, replayed, namespace, wait)


def _run_distributed(scenario, cores, inputs, produced, expected, replayed, namespace) -> None:
    import tempfile

    from services.launch import aca, loopback_endpoint, peer_config, spawn, start_router, stop_all
    from services.runtime.serve import wait_until_up
    from services.runtime.zenoh_bus import ZenohBus

    log_dir = Path(tempfile.mkdtemp(prefix="aca-replay-"))
    scenario_path = log_dir / "scenario.json"
    scenario_path.write_bytes(msgspec.json.encode(scenario))
    children: list = []
    bus = None
    try:
        router = start_router(log_dir, children)
        for core in cores:
            argv = aca("service", core.service, "--vehicle", core.vehicle, "--scenario", str(scenario_path),
                       "--connect", router, "--listen", loopback_endpoint(), "--namespace", namespace)
            children.append(spawn(f"{core.service}-{core.vehicle}", argv, log_dir))
        bus = ZenohBus(peer_config(router))
        for t, v in sorted(produced):
            bus.subscribe(key(t, v, namespace), replayed.handle)
        if not wait_until_up(bus, namespace, {(c.service, c.vehicle) for c in cores}, threading.Event(),
                             timeout_s=180.0):
            raise ReplayError(f"services did not come up; logs in {log_dir}")
        time.sleep(0.2)  # our own subscriptions reach the services' sessions

        def wait(done, stamp):
            deadline = time.monotonic() + PACE_TIMEOUT_S
            while True:
                with bus.lock:
                    if done():
                        return
                for c in children:
                    if c.proc.poll() is not None:
                        raise ReplayError(f"{c.name} exited with status {c.proc.returncode}:\n{c.tail()}")
                if time.monotonic() > deadline:
                    raise ReplayError(f"no complete output for stamp {stamp} after {PACE_TIMEOUT_S:.0f} s")
                time.sleep(0.0005)

        _feed(bus.publish, inputs, expected, replayed, namespace, wait)
    finally:
        stop_all(children)
        if bus is not None:
            bus.close()
