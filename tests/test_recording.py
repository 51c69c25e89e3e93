"""Recordings end to end: the golden replay, determinism, divergence, schemas of every channel."""

import json
import math
import os
import subprocess
import sys
import uuid
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from uav_aca.services.provenance import numerics_differ
from uav_aca.services.replay import Recording, compare, replay

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "golden" / "paper_radar_12s.mcap"
GOLDEN_SCENARIO = GOLDEN.with_suffix(".toml")


def aca(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "uav_aca.services.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def channels(path):
    """{topic: [message bytes in order]} of a recording, health beats left out (they carry wall time)."""
    out: dict[str, list[bytes]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if "/health/" not in channel.topic:
                out.setdefault(channel.topic, []).append(message.data)
    return out


GOLDEN_PLATFORM_DIFFERS = numerics_differ(Recording.read(GOLDEN).platform)
"""Empty on the platform that made the golden file: there its replays must be identical."""


def check_golden_report(report: dict, capsys, how: str) -> None:
    """Identical on the golden file's platform, nothing diverged anywhere; the classification printed."""
    with capsys.disabled():
        print(f"\ngolden replay {how}: {report['identical']} identical, {report['within']} within "
              f"{report['bound_ulp']:g} ulp (largest {report['max_ulp']:g}), {report['diverged']} diverged; "
              f"platform differs in: {', '.join(GOLDEN_PLATFORM_DIFFERS) or 'nothing'}")
    assert report["compared"] > 1000 and report["missing"] == 0 and report["diverged"] == 0, report
    if not GOLDEN_PLATFORM_DIFFERS:
        assert report["result"] == "identical" and report["identical"] == report["compared"], report


def test_golden_replays_identically_in_process(capsys):
    check_golden_report(replay(GOLDEN, in_process=True).to_dict(), capsys, "in-process")


@pytest.mark.timeout(300)
def test_golden_replays_identically_across_processes(capsys, tmp_path):
    result = subprocess.run([sys.executable, "-m", "uav_aca.services.cli", "replay", str(GOLDEN), "--json"], cwd=ROOT,
                            capture_output=True, text=True, timeout=300, env={**os.environ, "TMPDIR": str(tmp_path)})
    assert result.returncode == 0, result.stdout + result.stderr[-2000:]
    assert not list(tmp_path.glob("aca-replay-*"))  # its temporary logs go once it succeeded
    check_golden_report(json.loads(result.stdout.strip().splitlines()[-1]), capsys, "across processes")


def test_golden_replay_on_an_emulated_platform_diverges_nowhere(capsys, emulated_replay):
    """Another OpenBLAS kernel and numba's generic CPU target, as on another machine (run beside the collection:
    ``conftest.emulated_replay``)."""
    code, out, err = emulated_replay
    assert code == 0, out + err[-2000:]
    report = json.loads(out.strip().splitlines()[-1])
    assert {"blas", "llvm.cpu", "env.OPENBLAS_CORETYPE", "env.NUMBA_CPU_NAME"} <= set(report["platform_differs"])
    with capsys.disabled():
        print(f"\ngolden replay under OPENBLAS_CORETYPE=Prescott NUMBA_CPU_NAME=generic: {report['identical']} "
              f"identical, {report['within']} within {report['bound_ulp']:g} ulp (largest {report['max_ulp']:g}), "
              f"{report['diverged']} diverged")
    assert report["compared"] > 1000 and report["missing"] == 0 and report["diverged"] == 0, report


def test_replay_comparison_tells_identical_within_and_diverged():
    assert compare({"a": [1.0, 2]}, {"a": [1.0, 2]}) == (0.0, None)
    assert compare(1.0, 1.0 + 2.0 ** -52) == (1.0, None)  # one ulp
    assert compare(0.0, 1e-300) == (pytest.approx(1e-300 / 2.0 ** -52), None)  # near zero: the floor of 1.0
    worst, where = compare({"x": 1e6}, {"x": 1e6 + 65 * math.ulp(1e6)})
    assert where == "$.x: 1000000.0 != 1000000.0000000076 (65 ulp)" and worst == 65
    assert compare({"mode": "avoid"}, {"mode": "nominal"})[1] == "$.mode: 'avoid' != 'nominal'"
    assert compare({"id": 3}, {"id": 4})[1] == "$.id: 3 != 4"
    assert compare([1.0], [1.0, 2.0])[1] == "$: 1 items != 2 items"
    assert compare({"a": 1.0}, {"b": 1.0})[1] == "$.a: 1.0 != absent"
    # A field added since the recording was made (with its default): compared on the fields it has.
    assert compare({"a": 1.0}, {"a": 1.0, "command_crc32": 7}) == (0.0, None)
    assert compare(1.0, 1.0 + 2.0 ** -52, bound=0)[1] is not None  # --strict


def test_replay_from_detections_reruns_estimation_onward():
    report = replay(GOLDEN, stage="detections", in_process=True)
    assert report.identical_run
    assert report.compared < replay(GOLDEN, in_process=True).compared  # detections are inputs now


def test_changed_reserve_diverges_at_the_first_assessed_track():
    with open(GOLDEN, "rb") as f:
        first = min(m.log_time for _, c, m in make_reader(f).iter_messages()
                    if c.topic.endswith("/conflict/assessment") and json.loads(m.data)["assessments"])
    result = aca("replay", str(GOLDEN), "--in-process", "--config", "reserve.extra_m=50", "--json")
    assert result.returncode == 0, result.stderr  # a divergence was asked for: it is the result
    d = json.loads(result.stdout.strip().splitlines()[-1])["first_divergence"]
    assert d["topic"] == "assessment" and d["vehicle"] == "uav2" and d["stamp_ns"] == first
    assert d["field"].startswith("$.assessments[0].reserve_m:")
    assert "first diverged: assessment of uav2" in result.stdout


@pytest.mark.timeout(600)
def test_recording_twice_gives_identical_outputs_and_both_replay_identically(tmp_path):
    paths, namespaces = [], []
    for run in ("a", "b"):
        path, ns = tmp_path / f"{run}.mcap", f"test/{uuid.uuid4().hex[:8]}"
        result = aca("up", str(GOLDEN_SCENARIO), "--namespace", ns, "--record", str(path))
        assert result.returncode == 0, result.stderr[-3000:]
        paths.append(path)
        namespaces.append(ns)

    def strip(path, ns):  # the same keys under different namespaces
        return {t.removeprefix(ns + "/"): msgs for t, msgs in channels(path).items()}

    a, b = (strip(p, ns) for p, ns in zip(paths, namespaces))
    assert a == b and len(a) == 9  # 2 truths, detections, tracks, assessment, command, scene, log, frame
    golden = strip(GOLDEN, "aca")  # and the golden file is what this code records today:
    if GOLDEN_PLATFORM_DIFFERS:  # elsewhere the same within the ulp bound
        assert a.keys() == golden.keys()
        for topic, msgs in a.items():
            assert len(msgs) == len(golden[topic])
            for x, y in zip(msgs, golden[topic]):
                assert compare(json.loads(x), json.loads(y))[1] is None, topic
    else:
        assert a == golden
    for path in paths:
        assert replay(path, in_process=True).identical_run


def test_every_golden_message_validates_against_its_channel_schema():
    with open(GOLDEN, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        validators = {sid: jsonschema.Draft202012Validator(json.loads(s.data))
                      for sid, s in summary.schemas.items()}
        seen = set()
        for schema, channel, message in reader.iter_messages():
            assert schema is not None and schema.encoding == "jsonschema" and channel.message_encoding == "json"
            validators[schema.id].validate(json.loads(message.data))
            seen.add(schema.name)
    assert {"VehicleState", "Detections", "Tracks", "ConflictAssessment", "AvoidanceCommand", "Health",
            "foxglove.SceneUpdate", "foxglove.Log", "foxglove.FrameTransform"} <= seen


def test_inspect_reports_the_golden_file():
    result = aca("inspect", str(GOLDEN))
    assert result.returncode == 0
    assert "aca/uav2/viz/scene" in result.stdout and "foxglove.SceneUpdate" in result.stdout
    assert "scenario = paper" in result.stdout


def test_garbage_and_truncated_files_give_a_clear_error(tmp_path):
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not an mcap file at all" * 10)
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(GOLDEN.read_bytes()[: GOLDEN.stat().st_size // 2])
    for path in (garbage, truncated):
        result = aca("inspect", str(path))
        assert result.returncode == 1 and "Traceback" not in result.stderr
        assert str(path) in result.stderr
        if path == truncated:
            assert f"aca inspect {path} --recover OUT.mcap" in result.stderr
        result = aca("replay", str(path), "--in-process")
        assert result.returncode == 2 and "Traceback" not in result.stderr
        if path == truncated:
            assert "--recover" in result.stderr
