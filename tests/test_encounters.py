"""The batch encounter tool: hand-worked lines, error lines, ordering, streaming memory."""

import io
import json
import math
import random
import subprocess
import sys
import tracemalloc
from pathlib import Path

import msgspec
import numpy as np
import pytest

from schemas.encounter import EncounterError, decode_encounter
from services import encounters
from services.encounters import process_lines, run
from services.kernels.resolution import detect_and_resolve, reserve_radius

ROOT = Path(__file__).resolve().parents[1]


def enc(id="e", p_o=(0.0, 0.0, 0.0), v_o=(40.0, 0.0, 0.0), p_i=(4000.0, 0.0, 0.0),
        v_i=(-40.0, 0.0, 0.0), sep=150.0, look=60.0, volume=None, **extra):
    d = {"id": id, "own": {"position": list(p_o), "velocity": list(v_o)},
         "intruder": {"position": list(p_i), "velocity": list(v_i)},
         "separation_m": sep, "lookahead_s": look}
    if volume is not None:
        d["volume"] = volume
    d.update(extra)
    return json.dumps(d)


def tool(*lines, chunk_lines=encounters.DEFAULT_CHUNK_LINES):
    """(exit status, decoded output records, raw output lines) of ``run`` on ``lines``."""
    out = io.BytesIO()
    data = "".join(line if line.endswith("\n") else line + "\n" for line in lines).encode()
    rc = run(io.BytesIO(data), out, chunk_lines=chunk_lines)
    raw = out.getvalue().splitlines()
    return rc, [json.loads(r) for r in raw], raw


def test_head_on_hand_worked():
    # r = (4000, 0, 0), u = (80, 0, 0): t_cpa = 4000/80 = 50, d_cpa = 0,
    # t_in = (4000 - 150)/80 = 48.125, t_out = (4000 + 150)/80 = 51.875.
    # beta = 0, so the deviation is |u| sin(alpha) = 80 S'/4000.
    rc, out, raw = tool(enc("given", reserve_m=200.0), enc("default"))
    assert rc == 0
    for rec, s_res in zip(out, (200.0, 150.0 + 0.5 * 2.0 * 5.0**2)):
        assert rec["conflict"] is True
        assert rec["t_cpa_s"] == pytest.approx(50.0, abs=1e-12)
        assert rec["d_cpa_m"] == pytest.approx(0.0, abs=1e-9)
        assert rec["t_in_s"] == pytest.approx(48.125, abs=1e-12)
        assert rec["t_out_s"] == pytest.approx(51.875, abs=1e-12)
        res = rec["resolution"]
        assert res["mode"] == "tangent"
        assert res["deviation_mps"] == pytest.approx(80.0 * s_res / 4000.0, rel=1e-12)
        dv = np.subtract(res["velocity"], [40.0, 0.0, 0.0])
        assert np.linalg.norm(dv) == pytest.approx(res["deviation_mps"], rel=1e-12)
        assert res["velocity"][1] < 0.0  # turns right (south) when flying east
    assert [r["id"] for r in out] == ["given", "default"]
    assert list(json.loads(raw[0])) == ["id", "conflict", "t_cpa_s", "d_cpa_m", "t_in_s", "t_out_s",
                                        "resolution"]
    assert list(out[0]["resolution"]) == ["mode", "velocity", "deviation_mps"]


def test_no_conflict_gives_nulls_and_the_velocity_unchanged():
    v_o = [31.25, -7.5, 1.125]
    rc, out, raw = tool(enc("far", v_o=v_o, p_i=(-4000.0, 3000.0, 0.0), v_i=(-10.0, 10.0, 0.0)))
    assert rc == 0
    rec = out[0]
    assert rec["conflict"] is False
    assert rec["t_in_s"] is None and rec["t_out_s"] is None
    assert b'"t_in_s":null' in raw[0] and b'"t_out_s":null' in raw[0]
    assert rec["t_cpa_s"] == 0.0  # diverging: closest approach now
    assert rec["d_cpa_m"] == pytest.approx(5000.0, rel=1e-12)
    assert rec["resolution"] == {"mode": "none", "velocity": v_o, "deviation_mps": 0.0}


def test_cylinder_lines():
    cyl = {"kind": "cylinder", "half_height_m": 30.0}
    # 50 m above on a head-on course: a sphere conflict (d_cpa = 50 < 150), not a cylinder one.
    rc, out, _ = tool(enc("sphere", p_i=(4000.0, 0.0, 50.0)),
                      enc("above", p_i=(4000.0, 0.0, 50.0), volume=cyl),
                      enc("tall", p_i=(4000.0, 0.0, 50.0), volume={"kind": "cylinder", "half_height_m": 60.0}),
                      # r = (4000, 0, 300), u = (80, 0, 6), H = 5: horizontal (48.125, 51.875),
                      # vertical |300 - 6t| < 5 -> (295/6, 305/6): the vertical slab decides.
                      enc("slab", p_i=(4000.0, 0.0, 300.0), v_o=(40.0, 0.0, 6.0),
                          volume={"kind": "cylinder", "half_height_m": 5.0}))
    assert rc == 0
    sphere, above, tall, slab = out
    assert sphere["conflict"] is True
    assert above["conflict"] is False and above["t_in_s"] is None
    assert above["d_cpa_m"] == pytest.approx(50.0, rel=1e-12)
    # The resolution is always against the reserve sphere (175 m), which the 50 m offset enters.
    assert above["resolution"]["mode"] == "tangent"
    assert tall["conflict"] is True
    assert (tall["t_in_s"], tall["t_out_s"]) == pytest.approx((48.125, 51.875), abs=1e-12)
    assert slab["conflict"] is True
    assert slab["t_cpa_s"] == pytest.approx(50.0, abs=1e-12)  # r.u/|u|^2 = 321800/6436
    assert slab["d_cpa_m"] == pytest.approx(0.0, abs=1e-9)
    assert (slab["t_in_s"], slab["t_out_s"]) == pytest.approx((295 / 6, 305 / 6), abs=1e-12)


def test_speed_limits_line():
    free, slow, inside = tool(
        enc("free", reserve_m=500.0),
        enc("slow", reserve_m=500.0, speed_limits_mps=[0.0, 30.0]),
        enc("inside", p_i=(100.0, 0.0, 0.0), speed_limits_mps=[20.0, 55.0]),
    )[1]
    v_i = np.array([-40.0, 0.0, 0.0])
    cos_a = math.sqrt(1 - (500.0 / 4000.0) ** 2)
    for rec in (free, slow):
        assert rec["resolution"]["mode"] == "tangent"
        # On the tangent of the reserve cone: angle alpha from the line of sight.
        w = np.array(rec["resolution"]["velocity"]) - v_i
        assert w[0] / np.linalg.norm(w) == pytest.approx(cos_a, rel=1e-12)
    assert np.linalg.norm(free["resolution"]["velocity"]) > 30.0
    assert np.linalg.norm(slow["resolution"]["velocity"]) == pytest.approx(30.0, rel=1e-12)
    assert slow["resolution"]["deviation_mps"] > free["resolution"]["deviation_mps"]
    # Inside the reserve (100 m < 175 m): emergency, V_max straight away from the intruder.
    assert inside["resolution"]["mode"] == "emergency"
    assert inside["resolution"]["velocity"] == pytest.approx([-55.0, 0.0, 0.0], abs=1e-12)


MALFORMED = [
    ('{"id": "trunc", "own": ', "invalid JSON", "trunc"),
    (enc("nolook").replace(', "lookahead_s": 60.0', ""), "lookahead_s", "nolook"),
    (enc("inf").replace("4000.0", "1e999", 1), "$.intruder.position[0]", "inf"),
    (enc("neg", sep=-5.0), "$.separation_m", "neg"),
    (enc("zero_look", look=0.0), "$.lookahead_s", "zero_look"),
    (enc("short", p_o=(0.0, 0.0)), "$.own.position", "short"),
    (enc("str").replace("150.0", '"150"'), "$.separation_m", "str"),
    (enc("limits", speed_limits_mps=[50.0, 20.0]), "$.speed_limits_mps", "limits"),
    (enc("vol", volume={"kind": "cone"}), "$.volume", "vol"),
    (enc("cyl", volume={"kind": "cylinder"}), "half_height_m", "cyl"),
    (enc("extra", colour="red"), "colour", "extra"),
    (enc("res", reserve_m=-1.0), "$.reserve_m", "res"),
    ('[1, 2, 3]', "invalid encounter", ""),
    ('{"own": {}}', "", ""),
    (b'{"id": "bin\xff", "own"'.decode("latin-1"), "invalid JSON", None),
]


@pytest.mark.parametrize("line,needle,expected_id", MALFORMED, ids=[m[2] or "noid" for m in MALFORMED])
def test_malformed_line_gives_an_error_line_and_the_tool_goes_on(line, needle, expected_id):
    rc, out, _ = tool(enc("before"), line, enc("after"))
    assert rc == 1
    assert [r["id"] for r in out[::2]] == ["before", "after"]
    assert "conflict" in out[0] and "conflict" in out[2]
    err = out[1]
    assert set(err) == {"id", "error"}
    assert needle in err["error"]
    if expected_id is not None:
        assert err["id"] == expected_id
    # The message is the canonical one of schemas.encounter.decode_encounter.
    with pytest.raises(EncounterError) as info:
        decode_encounter(line.encode() if isinstance(line, str) else line)
    assert err["error"] == str(info.value)


def test_blank_lines_are_skipped():
    data = (enc("a") + "\n\n   \n" + enc("b") + "\r\n\t\n").encode()
    out = io.BytesIO()
    assert run(io.BytesIO(data), out) == 0
    assert [json.loads(r)["id"] for r in out.getvalue().splitlines()] == ["a", "b"]
    assert process_lines([b"\n", b"  \n"]) == ([], 0)


def random_line(rng, k):
    """A varied valid line, or every 7th a malformed one."""
    if k % 7 == 3:
        return enc(f"bad{k}", sep=-1.0)
    v_o = [rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-3, 3)]
    v_i = [rng.uniform(-40, 40), rng.uniform(-40, 40), rng.uniform(-3, 3)]
    if k % 2:  # on the relative path (r = u t_c + noise): mostly in conflict
        t_c = rng.uniform(5, 100)
        p_i = [(a - b) * t_c + rng.gauss(0, 60) for a, b in zip(v_o, v_i)]
    else:
        p_i = [rng.uniform(-3000, 3000), rng.uniform(-3000, 3000), rng.uniform(-200, 200)]
    extra = {}
    if k % 4 < 2:
        extra["volume"] = {"kind": "cylinder", "half_height_m": rng.uniform(10, 100)}
    if k % 3 == 0:
        extra["reserve_m"] = rng.uniform(100, 400)
    if k % 5 == 0:
        lo = rng.uniform(0, 30)
        extra["speed_limits_mps"] = [lo, lo + rng.uniform(0, 40)]
    return enc(f"id{k}", v_o=v_o, p_i=p_i, v_i=v_i,
               sep=rng.uniform(50, 300), look=rng.uniform(10, 120), **extra)


def test_chunk_boundaries_keep_count_order_and_results():
    rng = random.Random(7)
    lines = [random_line(rng, k) for k in range(41)]
    rc_small, small, raw_small = tool(*lines, chunk_lines=4)
    rc_big, _, raw_big = tool(*lines, chunk_lines=1000)
    assert rc_small == rc_big == 1
    assert len(small) == len(lines)
    assert [r["id"] for r in small] == [json.loads(line)["id"] for line in lines]
    assert raw_small == raw_big  # chunking changes nothing
    assert all(("error" in r) == r["id"].startswith("bad") for r in small)


def test_batch_rows_equal_single_pair_kernel_calls():
    """Per-row parameters (reserve default, half-height, limits) reach the vectorised call."""
    rng = random.Random(11)
    lines = [random_line(rng, k) for k in range(200)]
    _, out, _ = tool(*lines, chunk_lines=64)
    checked = 0
    for line, rec in zip(lines, out):
        if "error" in rec:
            continue
        e = decode_encounter(line)
        half = getattr(e.volume, "half_height_m", np.inf)
        reserve = e.reserve_m if e.reserve_m is not msgspec.UNSET else float(reserve_radius(e.separation_m))
        v_min, v_max = (0.0, np.inf) if e.speed_limits_mps is msgspec.UNSET else e.speed_limits_mps
        det, res = detect_and_resolve(e.own.position, e.own.velocity, e.intruder.position,
                                      e.intruder.velocity, e.separation_m, e.lookahead_s, reserve,
                                      half, float(v_min), float(v_max))
        assert rec["conflict"] == bool(det.conflict[0])
        assert rec["t_cpa_s"] == pytest.approx(det.t_cpa_s[0], rel=1e-12, abs=1e-12)
        assert rec["d_cpa_m"] == pytest.approx(det.d_cpa_m[0], rel=1e-12)
        if rec["conflict"]:
            assert [rec["t_in_s"], rec["t_out_s"]] == pytest.approx(
                [det.t_in_s[0], det.t_out_s[0]], rel=1e-12, abs=1e-12)
        assert rec["resolution"]["mode"] == ("none", "tangent", "emergency")[res.mode[0]]
        assert rec["resolution"]["velocity"] == pytest.approx(res.velocity[0].tolist(), rel=1e-12, abs=1e-12)
        checked += 1
    assert checked > 150
    modes = [r["resolution"]["mode"] for r in out if "error" not in r]
    assert sum(r.get("conflict", False) for r in out) > 30  # the mix exercises conflicts,
    assert {"none", "tangent", "emergency"} <= set(modes)  # and every resolution mode


def generated_lines(n, bad_every=0):
    """Lazily generated input lines (bytes), every ``bad_every``-th malformed."""
    for k in range(n):
        if bad_every and k % bad_every == 0:
            yield b'{"id": "bad%d", "separation_m": -1}\n' % k
            continue
        x = 1000.0 + (k % 5000)
        yield (b'{"id":"e%d","own":{"position":[0,0,100],"velocity":[40,%d,0]},'
               b'"intruder":{"position":[%.3f,%d,100],"velocity":[-40,0,0]},'
               b'"separation_m":150,"lookahead_s":60}\n' % (k, k % 7 - 3, x, k % 400 - 200))


def test_subprocess_100k_lines(tmp_path):
    path = tmp_path / "in.jsonl"
    with path.open("wb") as f:
        f.writelines(generated_lines(100_000))
    code = "import sys; from services.encounters import run; sys.exit(run(sys.stdin.buffer, sys.stdout.buffer))"
    with path.open("rb") as stdin:
        proc = subprocess.run([sys.executable, "-c", code], stdin=stdin, capture_output=True,
                              cwd=ROOT, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
                              timeout=240)
    assert proc.returncode == 0, proc.stderr.decode()[-2000:]
    lines = proc.stdout.splitlines()
    assert len(lines) == 100_000
    assert json.loads(lines[0])["id"] == "e0" and json.loads(lines[-1])["id"] == "e99999"
    assert sum(b'"conflict":true' in line for line in lines) > 1000


class CountingSink:
    def __init__(self):
        self.lines = 0

    def write(self, data):
        self.lines += data.count(b"\n")
        return len(data)


def peak_bytes(n):
    sink = CountingSink()
    tracemalloc.start()
    try:
        rc = run(generated_lines(n, bad_every=97), sink, chunk_lines=512)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert rc == 1 and sink.lines == n
    return peak


def test_memory_does_not_grow_with_the_input():
    run(generated_lines(2000, bad_every=97), CountingSink(), chunk_lines=512)  # JIT, caches
    small, large = peak_bytes(10_000), peak_bytes(100_000)
    # Proportional growth would be 10x; the chunk bounds it.
    assert large < 1.5 * small + 256 * 1024, (small, large)
