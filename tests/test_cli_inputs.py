"""Bad input at every CLI entry that reads a user's file: one line naming the field and the rule, never a traceback.

Each class of issue 12's list has a test; the last test fuzzes the three
inputs (encounter lines, scenario files, recordings) with seeded mutations.
Calls are in-process (``cli.main``), and nothing valid is flown: a scenario
that decodes, or a recording that reads, stops at a sentinel where the run
would start, so no kernel compiles for input handling.
"""

import contextlib
import io
import json
import random
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from uav_aca.schemas.scenario import MAX_ROUTE_POINTS, MAX_VEHICLES
from uav_aca.services import cli, replay as replay_module
from uav_aca.services.recorder import RecordingWriter
from uav_aca.services.replay import ReplayError, Recording, _decode_and_compare, apply_overrides

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "golden" / "paper_radar_12s.mcap"
PAPER = (ROOT / "deploy" / "scenarios" / "paper.toml").read_text()
GOOD_LINE = (b'{"id":"g%d","own":{"position":[0,0,0],"velocity":[40,0,0]},'
             b'"intruder":{"position":[4000,0,0],"velocity":[-40,0,0]},"separation_m":150,"lookahead_s":60}')
MULTI_LINE = (b'{"id":"m","own":{"position":[0,0,0],"velocity":[40,0,0]},"intruders":['
              b'{"position":[4000,0,0],"velocity":[-40,0,0]},{"position":[2000,-2000,0],"velocity":[0,40,0]}],'
              b'"separation_m":150,"lookahead_s":60,"speed_limits_mps":[20,60]}')


class Started(BaseException):
    """Raised where a valid input would start a run: the input was accepted (a BaseException, so that
    ``cli.main``'s guard against unexpected errors lets it through)."""


def run_cli(*argv) -> tuple[int, bytes, str]:
    """(exit status, stdout bytes, stderr text) of ``aca argv`` in this process."""
    out = io.TextIOWrapper(io.BytesIO(), encoding="utf-8")
    err = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli.main([str(a) for a in argv])
        except SystemExit as exc:  # as the interpreter does: None is 0, a message goes to stderr with 1
            rc = exc.code if isinstance(exc.code, int) else 0 if exc.code is None else 1
            if not isinstance(exc.code, (int, type(None))):
                print(exc.code, file=err)
    out.flush()
    return rc, out.buffer.getvalue(), err.getvalue()


def assert_one_line(rc: int, err: str, code: int, *needles: str) -> None:
    """Exit ``code``, exactly one line on stderr holding every needle, no traceback, no internal error."""
    assert rc == code, (rc, err)
    assert "Traceback" not in err and "internal error" not in err, err
    assert err.count("\n") == 1 and err.endswith("\n"), err
    for needle in needles:
        assert needle in err, (needle, err)


@pytest.fixture
def no_flight(monkeypatch):
    """Valid scenarios and recordings raise :class:`Started` instead of flying or replaying."""
    def started(*args, **kwargs):
        raise Started

    monkeypatch.setattr(cli, "_fly_and_report", started)
    monkeypatch.setattr(replay_module, "_run_in_process", started)


def scenario_file(tmp_path, text: str, name="s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def edited(old: str, new: str) -> str:
    assert old in PAPER
    return PAPER.replace(old, new, 1)


# --- scenario files -------------------------------------------------------------------------------

def test_aca_up_rejects_a_missing_or_invalid_scenario_before_anything_starts(tmp_path):
    rc, _, err = run_cli("up", tmp_path / "missing.toml")
    assert_one_line(rc, err, 2, "missing.toml", "cannot read scenario")
    rc, _, err = run_cli("up", scenario_file(tmp_path, edited("seed = 11", "sede = 11")))
    assert_one_line(rc, err, 2, "unknown field `sede`")


@pytest.mark.parametrize("verb", ["up", "simulate"])
def test_toml_nested_50000_deep_is_one_line(tmp_path, verb):
    path = scenario_file(tmp_path, "x = " + "[" * 50_000 + "]" * 50_000 + "\n" + PAPER)
    rc, _, err = run_cli(verb, path, *(["--out", tmp_path] if verb == "simulate" else []))
    assert_one_line(rc, err, 2, "invalid TOML", "nested deeper")


@pytest.mark.parametrize("vid", ["world", "@uav", "a/b", "*", "uav$", "x" * 65])
def test_a_vehicle_id_outside_the_one_pattern_is_rejected(tmp_path, vid):
    path = scenario_file(tmp_path, edited('id = "uav1"', f"id = {json.dumps(vid)}"))
    rc, _, err = run_cli("up", path)
    assert_one_line(rc, err, 2, "`$.vehicles[1].id`")


SIZE_CASES = {
    "dt": (("dt_s = 0.05", "dt_s = 1e-12"), "`$.dt_s`", ">= 0.001"),
    "duration": (("duration_s = 260.0", "duration_s = 1e6"), "`$.duration_s`", "<= 86400"),
    "ticks": (("duration_s = 260.0\ndt_s = 0.05", "duration_s = 80000.0\ndt_s = 0.01"), "(8000000 ticks) x 2",
              "1000000 vehicle-ticks"),
    "false alarms": (("seed = 11", 'seed = 11\n[sensors]\nkind = "radar"\nfalse_alarms_per_scan = 1000.0'),
                     "`$.sensors.false_alarms_per_scan`", "<= 100"),
    "position": (("position = [0.0, 0.0, 1000.0]", "position = [1e300, 0.0, 1000.0]"),
                 "`$.vehicles[0].position[0]`", "<= 100000000"),
    "velocity": (("velocity = [40.0, 0.0, 0.0]", "velocity = [-1e300, 0.0, 0.0]"),
                 "`$.vehicles[0].velocity[0]`", ">= -10000"),
    "minimum": (("minimum_m = 150.0", "minimum_m = 1e300"), "`$.separation.minimum_m`", "beyond ±1e+08 m"),
    "lookahead": (("lookahead_s = 60.0", "lookahead_s = 1e300"), "`$.separation.lookahead_s`", "beyond ±1e+07 s"),
    "reach": (("position = [4000.0, 30.0, 1010.0]", "position = [99990000.0, 30.0, 1010.0]"), "`$.vehicles[1]`",
              "could fly 100,000,400 m", "beyond ±1e+08 m"),
    "route": (("route = [[8000.0, 0.0, 1000.0]]", "route = [" + ", ".join(["[1.0, 2.0, 3.0]"] * (MAX_ROUTE_POINTS + 1))
               + "]"), "`$.vehicles[0].route`", f"<= {MAX_ROUTE_POINTS}"),
}


@pytest.mark.parametrize("case", SIZE_CASES)
def test_scenario_sizes_and_numbers_are_bounded(tmp_path, case):
    (old, new), *needles = SIZE_CASES[case]
    rc, _, err = run_cli("simulate", scenario_file(tmp_path, edited(old, new)), "--out", tmp_path)
    assert_one_line(rc, err, 2, *needles)


def test_the_number_of_vehicles_is_bounded(tmp_path):
    block = '\n[[vehicles]]\nid = "v{i}"\nposition = [{x}.0, 5000.0, 1000.0]\nvelocity = [0.0, 10.0, 0.0]\n'
    extra = "".join(block.format(i=i, x=100 * i) for i in range(MAX_VEHICLES - 1))
    rc, _, err = run_cli("simulate", scenario_file(tmp_path, PAPER + extra), "--out", tmp_path)
    assert_one_line(rc, err, 2, "`$.vehicles`", f"<= {MAX_VEHICLES}")


def test_a_valid_scenario_passes_the_bounds(tmp_path, no_flight):
    with pytest.raises(Started):
        run_cli("simulate", scenario_file(tmp_path, PAPER), "--out", tmp_path)


def test_a_run_that_stalls_is_one_line_and_exit_1(tmp_path, monkeypatch):
    from uav_aca.services import simulate

    def stalls(scenario):
        raise RuntimeError(f"{scenario.name}: the run stalled before its last tick")

    monkeypatch.setattr(simulate, "fly", stalls)
    rc, _, err = run_cli("simulate", scenario_file(tmp_path, PAPER), "--out", tmp_path)
    assert_one_line(rc, err, 1, "aca simulate: FAILED: paper: the run stalled")


def test_an_unexpected_error_is_one_line_exit_1_and_its_traceback_on_request(tmp_path, monkeypatch):
    def broken(scenario, out):
        raise KeyError("nobody expected this\nsecond line")

    monkeypatch.setattr(cli, "_fly_and_report", broken)
    rc, _, err = run_cli("simulate", scenario_file(tmp_path, PAPER), "--out", tmp_path)
    assert rc == 1 and err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("aca simulate: internal error: KeyError: 'nobody expected this") and cli.TRACEBACK_ENV in err
    monkeypatch.setenv(cli.TRACEBACK_ENV, "1")
    with pytest.raises(KeyError):
        run_cli("simulate", scenario_file(tmp_path, PAPER), "--out", tmp_path)


@pytest.mark.parametrize("verb", ["router", "view"])
def test_a_zenoh_config_file_zenoh_cannot_read_is_one_line(tmp_path, verb):
    for path, needle in ((tmp_path / "none.json5", "No such file"), (scenario_file(tmp_path, "{bad", "z.json5"), "1:1")):
        rc, _, err = run_cli(verb, "--zenoh", path)
        assert_one_line(rc, err, 2, f"--zenoh {path}", needle)


def test_montecarlo_options_out_of_range_are_one_line():
    for argv, needle in ((["--intruders", "100"], "`$.encounters.max_intruders`"), (["--n", "0"], "`$.n`"),
                         (["--manoeuvring", "2"], "`$.encounters.manoeuvring_fraction`"),
                         (["--batch-size", "0"], "`$.batch_size`"), (["--well-clear", "TCAS"], "`$.well_clear`"),
                         (["--fov-azimuth-deg", "181"], "`$.encounters.sensors.fov_azimuth_deg`"),
                         (["--fov-elevation-deg", "nan"], "`$.encounters.sensors.fov_elevation_deg`"),
                         (["--fov-elevation-deg", "0"], "`$.encounters.sensors.fov_elevation_deg`"),
                         (["--sensors", "perfect", "--fov-azimuth-deg", "180"], "a field of view is the radar's")):
        rc, _, err = run_cli("montecarlo", *argv)
        assert_one_line(rc, err, 2, needle)


# --- aca encounters -------------------------------------------------------------------------------

def encounters(tmp_path, *lines: bytes) -> tuple[int, list[dict], str]:
    path = tmp_path / "in.jsonl"
    path.write_bytes(b"".join(line + b"\n" for line in lines))
    rc, out, err = run_cli("encounters", path)
    return rc, [json.loads(line) for line in out.splitlines()], err


def test_a_line_nested_100000_deep_is_an_error_line_and_its_neighbours_are_answered(tmp_path):
    deep = b'{"id":"deep","own":' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    deeper = b'{"id":"d2","own":{"position":' + b"[" * 100_000 + b"]" * 100_000 + b"}}"
    rc, out, err = encounters(tmp_path, GOOD_LINE % 1, deep, deeper, GOOD_LINE % 2)
    assert rc == 1 and err == "" and len(out) == 4
    assert out[0]["id"] == "g1" and out[3]["id"] == "g2" and "conflict" in out[0] and "conflict" in out[3]
    # The typed decoder stops at the first field of the wrong type, however deep the rest; the id is found.
    assert [(o["id"], o["error"].split(" - at ")[1]) for o in out[1:3]] == [("deep", "`$.own`"),
                                                                            ("d2", "`$.own.position[0]`")], out


@pytest.mark.parametrize("field,value", [("own.position[0]", b"1e300"), ("intruder.velocity[2]", b"-1e300"),
                                         ("separation_m", b"1e300"), ("lookahead_s", b"1e300")])
def test_numbers_beyond_the_bounds_of_flight_are_error_lines_not_null_times(tmp_path, field, value):
    line = {"own.position[0]": GOOD_LINE.replace(b'"position":[0,', b'"position":[' + value + b","),
            "intruder.velocity[2]": GOOD_LINE.replace(b"[-40,0,0]", b"[-40,0," + value + b"]"),
            "separation_m": GOOD_LINE.replace(b'"separation_m":150', b'"separation_m":' + value),
            "lookahead_s": GOOD_LINE.replace(b'"lookahead_s":60', b'"lookahead_s":' + value)}[field]
    rc, out, _ = encounters(tmp_path, line % 1, GOOD_LINE % 2)
    assert rc == 1 and out[0]["id"] == "g1" and f"`$.{field}`" in out[0]["error"], out
    assert out[1]["resolution"]["mode"] == "tangent"


def test_a_line_above_the_byte_limit_is_an_error_line(tmp_path):
    from uav_aca.services.encounters import MAX_LINE_BYTES

    big = b'{"id":"big","own":{"position":[' + b"1.0," * (MAX_LINE_BYTES // 4) + b"1.0]}}"
    rc, out, err = encounters(tmp_path, GOOD_LINE % 1, big, GOOD_LINE % 2)
    assert rc == 1 and err == ""
    assert [o["id"] for o in out] == ["g1", "big", "g2"]
    assert f"longer than the limit of {MAX_LINE_BYTES} bytes" in out[1]["error"]


class Trickle(io.BytesIO):
    """A stream whose reads return 1 to 40 bytes, so lines run across reads."""

    def __init__(self, data: bytes, rng: random.Random):
        super().__init__(data)
        self.rng = rng

    def read1(self, n: int = -1) -> bytes:
        return super().read1(self.rng.randint(1, 40))


def test_reading_in_pieces_gives_the_lines_of_the_file_and_only_a_head_of_a_long_one():
    from uav_aca.services.encounters import _chunks, _Oversized, _stream_blocks

    rng = random.Random(5)
    for _ in range(1000):
        lines = [bytes(rng.choice(b'ab{}"\r ') for _ in range(rng.choice([0, 1, 5, 50, 300])))
                 for _ in range(rng.randint(0, 30))]
        data = b"\n".join(lines) + rng.choice([b"", b"\n"])
        limit = rng.choice([10, 100, 1000])
        got = [line for chunk in _chunks(_stream_blocks(Trickle(data, rng), limit), rng.randint(1, 7),
                                         chunk_bytes=rng.choice([5, 10**6])) for line in chunk]
        want = data.split(b"\n")[:-1] if data.endswith(b"\n") else data.split(b"\n") if data else []
        assert len(got) == len(want)
        for g, w in zip(got, want):
            if len(w) > limit:
                assert type(g) is _Oversized and g.size == len(w) and w.startswith(g.head) and len(g.head) >= limit
            else:
                assert g == w


def test_a_missing_encounters_file_is_one_line(tmp_path):
    rc, _, err = run_cli("encounters", tmp_path / "nope.jsonl")
    assert_one_line(rc, err, 2, "nope.jsonl", "cannot read")


# VmHWM, not ru_maxrss: Linux carries ru_maxrss across exec, so a child would report pytest's own peak.
MAXRSS_CODE = ("import re, sys\nfrom uav_aca.services.cli import main\nrc = main(['encounters', sys.argv[1]])\n"
               "hwm = re.search(r'VmHWM:\\s+(\\d+)', open('/proc/self/status').read()).group(1)\n"
               "sys.stderr.write(f'{rc} {hwm}')")


def peak_rss_kb(path: Path) -> int:
    """Peak RSS (KiB) of a fresh ``aca encounters path`` process; it must exit 1 (an error line)."""
    proc = subprocess.run([sys.executable, "-c", MAXRSS_CODE, str(path)], cwd=ROOT, timeout=120,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    rc, rss = proc.stderr.split()[-2:]
    assert rc == "1", proc.stderr[-2000:]
    return int(rss)


def test_a_50_mb_line_costs_bounded_memory(tmp_path, capsys):
    small, big = tmp_path / "small.jsonl", tmp_path / "big.jsonl"
    small.write_bytes(b'{"id": "s"}\n')
    with big.open("wb") as f:
        f.write(b'{"id":"big","own":{"position":[')
        f.write(b"1.0," * 12_500_000)
        f.write(b"1.0]}}\n")
    base, peak = peak_rss_kb(small), peak_rss_kb(big)
    with capsys.disabled():
        print(f"\naca encounters, a {big.stat().st_size / 1e6:.0f} MB line: peak RSS {peak / 1024:.0f} MiB "
              f"(one small line: {base / 1024:.0f} MiB)")
    assert peak - base < 32 * 1024, (base, peak)  # a line is held to 4 MiB; reading it whole took 500 MiB more


# --- recordings: aca replay and aca inspect --------------------------------------------------------

def recording(tmp_path, attachment: bytes | None, messages: bool = True, name="r.mcap") -> Path:
    """A small recording: ``attachment`` as its scenario (None: none), the golden file's first messages."""
    path = tmp_path / name
    golden = Recording.read(GOLDEN)
    with open(path, "wb") as f:
        writer = RecordingWriter(f, golden.namespace)
        writer.start()
        if attachment is not None:
            writer.add_attachment("s.toml", "application/toml", attachment, log_time=0)
        writer.add_metadata("aca", {"namespace": golden.namespace})
        for k, log_time, data in golden.messages[:200] if messages else []:
            writer.write(k, data, log_time)
        writer.finish()
    return path


@pytest.mark.parametrize("case", ["bad TOML", "not UTF-8", "invalid scenario", "deep TOML", "no attachment",
                                  "no messages"])
def test_replay_of_a_bad_attachment_or_an_empty_recording_is_one_line(tmp_path, case):
    attachment, messages, needle = {
        "bad TOML": (b"name = = 1\n", True, "invalid TOML"),
        "not UTF-8": (b'name = "\xff\xfe"\n', True, "not UTF-8"),
        "invalid scenario": (PAPER.replace("dt_s = 0.05", "dt_s = 1e-12").encode(), True, "`$.dt_s`"),
        "deep TOML": (b"x = " + b"[" * 50_000 + b"]" * 50_000, True, "nested deeper"),
        "no attachment": (None, True, "no scenario attachment"),
        "no messages": (PAPER.encode(), False, "no recorded"),
    }[case]
    rc, _, err = run_cli("replay", recording(tmp_path, attachment, messages), "--in-process")
    assert_one_line(rc, err, 2, needle)


@pytest.mark.parametrize("override,needle", [
    ("reserve.extra_m=abc", "`$.reserve.extra_m`"),
    ("nosuch.field=1", "unknown field `nosuch`"),
    ("name.x=1", "`name` is not a table"),
    ("separation.minimum_m=1e300", "`$.separation.minimum_m`"),
    ("limits", "expected section.field=value"),
])
def test_replay_config_of_a_missing_path_or_a_wrong_type_is_one_line(override, needle):
    rc, _, err = run_cli("replay", GOLDEN, "--in-process", "--config", override)
    assert_one_line(rc, err, 2, needle)


def test_replay_of_a_missing_file_is_one_line(tmp_path):
    rc, _, err = run_cli("replay", tmp_path / "none.mcap", "--in-process")
    assert_one_line(rc, err, 2, "none.mcap", "cannot open")


def flipped(data: bytes, rng: random.Random, flips: int = 1) -> bytes:
    out = bytearray(data)
    for _ in range(flips):
        out[rng.randrange(len(out))] ^= 1 << rng.randrange(8)
    return bytes(out)


def test_150_single_byte_flips_of_the_golden_recording_are_each_a_clear_answer(tmp_path, capsys):
    """Before, these 150 flips gave 47 ZstdError or KeyError tracebacks, and 103 files read without a CRC check."""
    data, rng = GOLDEN.read_bytes(), random.Random(150)
    path = tmp_path / "flip.mcap"
    outcome = {"read": 0, "rejected": 0}
    for _ in range(150):
        path.write_bytes(flipped(data, rng))
        try:
            apply_overrides(Recording.read(path).scenario_text, [])
            outcome["read"] += 1
        except ReplayError as exc:
            outcome["rejected"] += 1
            assert "\n" not in str(exc)
    with capsys.disabled():
        print(f"\n150 single-bit flips of the golden recording: {outcome['rejected']} rejected with one line, "
              f"{outcome['read']} read (bytes no CRC covers)")
    assert outcome["rejected"] > 50  # chunk and attachment CRCs catch most


def test_a_flipped_recording_through_the_cli_is_one_line_and_exit_2(tmp_path):
    data = bytearray(GOLDEN.read_bytes())
    with open(GOLDEN, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0x10  # inside a compressed chunk
    path = tmp_path / "flip.mcap"
    path.write_bytes(bytes(data))
    rc, _, err = run_cli("replay", path, "--in-process")
    assert_one_line(rc, err, 2, str(path), "--recover")


@pytest.mark.parametrize("depth", [10, 900, 100_000])
def test_deep_payloads_in_a_recording_compare_without_recursion_error(depth):
    recorded = b"[" * depth + b"1.0" + b"]" * depth
    replayed = b"[" * depth + b"2.0" + b"]" * depth
    _, _, _, where = _decode_and_compare(recorded, replayed, 0.0)
    assert where is not None and where.startswith("$")


# --- the fuzz test ---------------------------------------------------------------------------------

NUMBERS = [b"1e300", b"-1e308", b"1e-12", b"0", b"-0.0", b"99999999999999999999999", b"nan", b"inf", b"-1", b"true",
           b'"x"', b"[]", b"{}", b"null"]


def mutate(data: bytes, rng: random.Random) -> bytes:
    """One seeded mutation: flips, a truncation, deep nesting spliced in, a number swapped, bytes inserted."""
    kind = rng.randrange(6)
    at = rng.randrange(len(data) + 1)
    if kind == 0:
        return flipped(data, rng, rng.randint(1, 4))
    if kind == 1:
        return data[:at]
    if kind == 2:
        depth = rng.choice([50, 2_000, 60_000])
        opener, closer = rng.choice([(b"[", b"]"), (b'{"a":', b"}"), (b"{a=", b"}")])
        return data[:at] + opener * depth + closer * depth * rng.randint(0, 1) + data[at:]
    if kind == 3:
        digits = [i for i, c in enumerate(data) if 48 <= c <= 57]
        if digits:
            i = rng.choice(digits)
            j = i
            while j < len(data) and data[j] in b"0123456789.eE+-":
                j += 1
            return data[:i] + rng.choice(NUMBERS) + data[j:]
        return data
    if kind == 4:
        return data[:at] + bytes(rng.randrange(256) for _ in range(rng.randint(1, 16))) + data[at:]
    return data[:at] + data[rng.randrange(len(data) + 1):]  # a stretch cut out or repeated


def fuzz_encounters(tmp_path, rng, files: int, lines: int) -> int:
    """Mutated encounter lines, ``lines`` per file: exit 0 or 1, every line answered, nothing on stderr."""
    path = tmp_path / "fuzz.jsonl"
    for _ in range(files):
        batch = [mutate(rng.choice([GOOD_LINE % rng.randrange(100), MULTI_LINE]), rng) for _ in range(lines)]
        data = b"\n".join(batch) + b"\n"
        path.write_bytes(data)
        rc, out, err = run_cli("encounters", path)
        assert rc in (0, 1) and err == "", err[-3000:]
        assert len(out.splitlines()) == sum(1 for line in data.split(b"\n") if line.strip()), "a line unanswered"
    return files * lines


def fuzz_files(tmp_path, rng, cases: int, base: bytes, argv) -> int:
    """Mutated files for the verb ``argv(path)``: accepted (reaches :class:`Started`) or one line, never a
    traceback."""
    path = tmp_path / "fuzz.bin"
    for _ in range(cases):
        path.write_bytes(mutate(base, rng))
        try:
            rc, _, err = run_cli(*argv(path))
        except Started:
            continue
        if rc == 0:  # aca inspect of a file whose flip no check can see
            assert err == "", err[-3000:]
            continue
        assert rc in (1, 2) and "Traceback" not in err and "internal error" not in err, err[-3000:]
        assert err.count("\n") == 1, err[-3000:]
    return cases


def test_fuzz_the_cli_inputs_no_traceback(tmp_path, no_flight, capsys):
    rng = random.Random(12)
    counts = {
        "encounter lines": fuzz_encounters(tmp_path, rng, files=40, lines=500),
        "scenario files (aca simulate)": fuzz_files(tmp_path, rng, 2000, PAPER.encode(),
                                                    lambda p: ("simulate", p, "--out", tmp_path / "out")),
        "recordings (aca replay)": fuzz_files(tmp_path, rng, 400, GOLDEN.read_bytes(),
                                              lambda p: ("replay", p, "--in-process")),
        "recordings (aca inspect)": fuzz_files(tmp_path, rng, 400, GOLDEN.read_bytes(), lambda p: ("inspect", p)),
        "recordings (aca inspect --recover)": fuzz_files(tmp_path, rng, 200, GOLDEN.read_bytes(),
                                                         lambda p: ("inspect", p, "--recover", tmp_path / "r.mcap")),
    }
    with capsys.disabled():
        print(f"\nCLI fuzz: {sum(counts.values())} cases ({', '.join(f'{n} {k}' for k, n in counts.items())}), "
              f"tracebacks 0")


def test_montecarlo_radar_field_of_view_reaches_the_campaign_sensor():
    from uav_aca.services.cli import _campaign_sensors, parser

    args = parser().parse_args(["montecarlo", "--fov-azimuth-deg", "180", "--fov-elevation-deg", "90"])
    assert _campaign_sensors(args) == {"kind": "radar", "range_rate_std_mps": 1.0, "fov_azimuth_deg": 180.0,
                                       "fov_elevation_deg": 90.0}
    assert "fov_azimuth_deg" not in _campaign_sensors(parser().parse_args(["montecarlo"]))
