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

from uav_aca.schemas.encounter import EncounterError, decode_encounter
from uav_aca.services import encounters
from uav_aca.services.encounters import process_lines, run
from uav_aca.services.kernels.resolution import detect_and_resolve, reserve_radius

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
    code = "import sys; from uav_aca.services.encounters import run; sys.exit(run(sys.stdin.buffer, sys.stdout.buffer))"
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


# --- Several intruders ------------------------------------------------------------------------

SINGLE_LINES = [
    enc("given", reserve_m=200.0),
    enc("cyl", p_i=(4000.0, 0.0, 300.0), v_o=(40.0, 0.0, 6.0), volume={"kind": "cylinder", "half_height_m": 5.0}),
    enc("slow", p_i=(3000.0, 40.0, 10.0), reserve_m=500.0, speed_limits_mps=[0.0, 30.0]),
    enc("far", v_o=[31.25, -7.5, 1.125], p_i=(-4000.0, 3000.0, 0.0), v_i=(-10.0, 10.0, 0.0)),
]
# The output of these lines before multi-intruder support, byte for byte.
SINGLE_OUTPUT = [
    b'{"id":"given","conflict":true,"t_cpa_s":50.0,"d_cpa_m":0.0,"t_in_s":48.125,"t_out_s":51.875,'
    b'"resolution":{"mode":"tangent","velocity":[39.8,-3.994996871087636,0.0],"deviation_mps":4.0}}',
    b'{"id":"cyl","conflict":true,"t_cpa_s":50.0,"d_cpa_m":0.0,"t_in_s":49.166666666666664,'
    b'"t_out_s":50.833333333333336,"resolution":{"mode":"tangent","velocity":[39.84773151025479,'
    b'-3.4966675403171754,5.988579863269109],"deviation_mps":3.500000000000001}}',
    b'{"id":"slow","conflict":true,"t_cpa_s":37.5,"d_cpa_m":41.23105625617661,"t_in_s":35.69722436226801,'
    b'"t_out_s":39.30277563773199,"resolution":{"mode":"tangent","velocity":[28.084853004191316,'
    b'-10.23217677872241,-2.5580441946806025],"deviation_mps":15.912628936310115}}',
    b'{"id":"far","conflict":false,"t_cpa_s":0.0,"d_cpa_m":5000.0,"t_in_s":null,"t_out_s":null,'
    b'"resolution":{"mode":"none","velocity":[31.25,-7.5,1.125],"deviation_mps":0.0}}',
]


def multi(id="m", p_o=(0.0, 0.0, 0.0), v_o=(40.0, 0.0, 0.0), intruders=(), sep=150.0, look=60.0, **extra):
    d = {"id": id, "own": {"position": list(p_o), "velocity": list(v_o)},
         "intruders": [{"position": list(p), "velocity": list(v)} for p, v in intruders],
         "separation_m": sep, "lookahead_s": look}
    d.update(extra)
    return json.dumps(d)


HEAD_ON = ((4000.0, 0.0, 0.0), (-40.0, 0.0, 0.0))
FROM_RIGHT = ((2000.0, -2000.0, 0.0), (0.0, 40.0, 0.0))


def test_single_intruder_lines_keep_their_exact_output():
    _, _, raw = tool(*SINGLE_LINES)
    assert raw == SINGLE_OUTPUT
    # Mixed with multi-intruder lines in one chunk, and chunked differently: still the same bytes.
    mixed = [SINGLE_LINES[0], multi("m1", intruders=[HEAD_ON, FROM_RIGHT]), SINGLE_LINES[1],
             multi("m2", intruders=[FROM_RIGHT]), SINGLE_LINES[2], SINGLE_LINES[3]]
    for chunk_lines in (1, 2, 1000):
        rc, out, raw = tool(*mixed, chunk_lines=chunk_lines)
        assert rc == 0
        assert [raw[0], raw[2], raw[4], raw[5]] == SINGLE_OUTPUT
        assert "intruders" in out[1] and "intruders" in out[3]


def test_multi_intruder_line_clears_every_cone_and_reports_each_intruder():
    from uav_aca.services.kernels.multi import resolve_many
    from uav_aca.services.kernels.geometry import detect, in_collision_cone

    rc, out, raw = tool(multi("two", intruders=[HEAD_ON, FROM_RIGHT], reserve_m=200.0, look=120.0))
    assert rc == 0
    rec = out[0]
    assert list(json.loads(raw[0])) == ["id", "conflict", "t_cpa_s", "d_cpa_m", "t_in_s", "t_out_s",
                                        "resolution", "intruders"]
    p_i = np.array([HEAD_ON[0], FROM_RIGHT[0]])
    v_i = np.array([HEAD_ON[1], FROM_RIGHT[1]])
    dets = [detect([0.0, 0, 0], [40.0, 0, 0], p_i[k], v_i[k], 150.0, 120.0) for k in range(2)]
    for d, per in zip(dets, rec["intruders"]):
        assert list(per) == ["conflict", "t_cpa_s", "d_cpa_m", "t_in_s", "t_out_s"]
        assert per["conflict"] == bool(d.conflict[0])
        assert per["t_cpa_s"] == d.t_cpa_s[0] and per["d_cpa_m"] == d.d_cpa_m[0]
        assert per["t_in_s"] == d.t_in_s[0] and per["t_out_s"] == d.t_out_s[0]
    # Both in conflict; the crossing one (t_in = (2828 - 150)/56.6 ~ 47.4 s) is entered before the
    # head-on one (48.125 s): it is the most urgent and gives the top-level fields.
    assert rec["intruders"][1]["t_in_s"] < rec["intruders"][0]["t_in_s"]
    assert {k: rec[k] for k in rec["intruders"][1]} == rec["intruders"][1]
    mode, v, dev, _ = resolve_many([0.0, 0, 0], [40.0, 0, 0], p_i, v_i, 200.0, 120.0)
    assert rec["resolution"] == {"mode": "tangent", "velocity": v.tolist(), "deviation_mps": dev}
    for k in range(2):
        assert not in_collision_cone([0.0, 0, 0], v, p_i[k], v_i[k], 200.0 * (1 - 1e-9))[0]


def test_most_urgent_without_conflict_is_the_closest_approach():
    far = ((-4000.0, 3000.0, 0.0), (-10.0, 10.0, 0.0))  # diverging, d_cpa = 5000
    near = ((4000.0, 900.0, 0.0), (-40.0, 0.0, 0.0))  # passes 900 m abeam
    rec = tool(multi("none", intruders=[far, near]))[1][0]
    assert rec["conflict"] is False and rec["t_in_s"] is None
    assert rec["d_cpa_m"] == pytest.approx(900.0, rel=1e-12)
    assert rec["resolution"] == {"mode": "none", "velocity": [40.0, 0.0, 0.0], "deviation_mps": 0.0}


def test_a_one_element_intruders_list_resolves_like_the_single_intruder_line():
    one = tool(enc("a", reserve_m=200.0, speed_limits_mps=[10.0, 45.0]))[1][0]
    lst = tool(multi("a", intruders=[HEAD_ON], reserve_m=200.0, speed_limits_mps=[10.0, 45.0]))[1][0]
    assert lst.pop("intruders") == [{k: one[k] for k in ("conflict", "t_cpa_s", "d_cpa_m", "t_in_s", "t_out_s")}]
    assert lst == one


def test_multi_intruder_defaults_and_emergency():
    # Default reserve (175 m) for both; the second intruder is inside it: emergency at V_max, away from it.
    rec = tool(multi("inside", intruders=[HEAD_ON, ((0.0, 100.0, 0.0), (0.0, 0.0, 0.0))],
                     speed_limits_mps=[20.0, 55.0]))[1][0]
    assert rec["resolution"]["mode"] == "emergency"
    assert rec["resolution"]["velocity"] == pytest.approx([0.0, -55.0, 0.0], abs=1e-12)
    assert rec["intruders"][1]["conflict"] is True and rec["intruders"][1]["t_in_s"] == 0.0


MULTI_MALFORMED = [
    (enc("both").replace('"separation_m"', '"intruders": [{"position": [1, 2, 3], "velocity": [0, 0, 0]}], '
                                            '"separation_m"'), "$.intruder`/`$.intruders", "both"),
    (multi("neither").replace('"intruders": [], ', ""), "$.intruder`/`$.intruders", "neither"),
    (multi("empty"), "$.intruders", "empty"),
    (multi("short", intruders=[((1.0, 2.0), (0.0, 0.0, 0.0))]), "$.intruders[0].position", "short"),
    (multi("extra").replace('"intruders": []', '"intruders": [{"position": [1, 2, 3], "velocity": [0, 0, 0], '
                                               '"colour": 1}]'), "colour", "extra"),
]


@pytest.mark.parametrize("line,needle,expected_id", MULTI_MALFORMED, ids=[m[2] for m in MULTI_MALFORMED])
def test_malformed_intruders_give_an_error_line_naming_the_field(line, needle, expected_id):
    rc, out, _ = tool(enc("before"), line, multi("after", intruders=[HEAD_ON]))
    assert rc == 1
    assert [r["id"] for r in out] == ["before", expected_id, "after"]
    assert set(out[1]) == {"id", "error"} and needle in out[1]["error"]
    assert "intruders" in out[2]


def test_multi_lines_across_chunks_match_the_batched_kernel():
    from uav_aca.services.kernels.multi import resolve_many

    rng = random.Random(13)
    lines = []
    for k in range(60):
        v_o = [rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-3, 3)]
        intr = []
        for _ in range(rng.randint(1, 4)):
            v_i = [rng.uniform(-40, 40), rng.uniform(-40, 40), rng.uniform(-3, 3)]
            t_c = rng.uniform(5, 100)
            intr.append(([(a - b) * t_c + rng.gauss(0, 150) for a, b in zip(v_o, v_i)], v_i))
        extra = {"reserve_m": rng.uniform(100, 400)} if k % 3 == 0 else {}
        if k % 4 == 0:
            extra["speed_limits_mps"] = [rng.uniform(0, 20), rng.uniform(30, 70)]
        lines.append(multi(f"m{k}", v_o=v_o, intruders=intr, look=rng.uniform(20, 120), **extra)
                     if k % 5 else enc(f"s{k}", v_o=v_o, p_i=intr[0][0], v_i=intr[0][1], **extra))
    rc, out, raw = tool(*lines, chunk_lines=7)
    assert rc == 0 and raw == tool(*lines, chunk_lines=1000)[2]
    modes = set()
    for line, rec in zip(lines, out):
        e = decode_encounter(line)
        if e.intruders is msgspec.UNSET:
            assert "intruders" not in rec
            continue
        reserve = e.reserve_m if e.reserve_m is not msgspec.UNSET else float(reserve_radius(e.separation_m))
        v_min, v_max = (0.0, np.inf) if e.speed_limits_mps is msgspec.UNSET else e.speed_limits_mps
        mode, v, dev, _ = resolve_many(e.own.position, e.own.velocity, [i.position for i in e.intruders],
                                       [i.velocity for i in e.intruders], reserve, e.lookahead_s, v_min, v_max)
        assert rec["resolution"]["mode"] == ("none", "tangent", "emergency")[mode]
        assert rec["resolution"]["velocity"] == v.tolist() and rec["resolution"]["deviation_mps"] == dev
        assert len(rec["intruders"]) == len(e.intruders)
        modes.add(mode)
    assert len(modes) >= 2
