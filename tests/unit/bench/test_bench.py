"""`attctl bench`: the JSON shape of issue 7 with finite figures (one slow end-to-end run), and its helpers.

No speed is asserted anywhere: only that every figure is measured, finite and of the documented shape.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from attctl.bench import cli, floor, measure, report
from attctl.bench.closed_loop import STOP_MARK, daemon_stats, server_available, steal_s

ROOT = Path(__file__).resolve().parents[3]
SPREAD_KEYS = {"median", "p99", "max"}
TOP_KEYS = {"law_step_us", "allocation_us", "tick_us", "lockstep", "realtime", "telemetry_us_per_tick",
            "offline_runs_per_s", "montecarlo_runs_per_s", "montecarlo_paired_runs_per_law_per_min", "baseline",
            "realtime_timing_1khz", "tick_as_wired_us", "tick_as_wired_numba_us", "demo", "floor"}
FLOOR_KEYS = {"udp_rtt_us", "udp_rtt_us_same_cpu", "max_steps_per_s", "cpus", "message_bytes", "round_trips"}


def _finite(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _check_spread(d, what: str) -> None:
    assert isinstance(d, dict) and set(d) == SPREAD_KEYS, f"{what}: {d!r}"
    assert all(_finite(d[k]) and d[k] >= 0 for k in SPREAD_KEYS), f"{what}: {d!r}"
    assert d["median"] <= d["p99"] <= d["max"], f"{what}: {d!r}"


def test_spread_of_samples() -> None:
    s = measure.spread(list(range(1, 101)))
    assert s == {"median": 50.5, "p99": pytest.approx(99.01), "max": 100.0}
    assert measure.spread([]) is None
    assert measure.spread([1.0, float("nan")]) is None  # never a NaN in the JSON


def test_daemon_stats_line_is_parsed() -> None:
    err = ("[attctl 01:02:03] Armed (auto_arm)\n[attctl 01:02:04] stopped: rotors commanded to zero; "
           '{"ticks": 12, "overruns": 1, "lateness_us": {"p50": 3.0, "p99": 9.0, "max": 11.0}}\n')
    assert daemon_stats(err) == {"ticks": 12, "overruns": 1,
                                        "lateness_us": {"p50": 3.0, "p99": 9.0, "max": 11.0}}
    assert daemon_stats("no such line\n") is None
    assert daemon_stats(STOP_MARK + "{not json\n") is None


@pytest.mark.skipif(not Path("/proc/stat").exists(), reason="no /proc/stat (not Linux)")
def test_steal_time_is_read_per_cpu() -> None:
    st = steal_s()
    assert "cpu" in st and "cpu0" in st
    assert all(math.isfinite(v) and v >= 0.0 for v in st.values())
    assert st["cpu"] >= max(v for c, v in st.items() if c != "cpu") - 0.01  # the total line holds every CPU's


def test_table_renders_missing_figures() -> None:
    doc = {"law_step_us": {law: None for law in measure.LAWS}, "allocation_us": None, "tick_us": None,
           "lockstep": None, "realtime": {"250": None, "500": None, "1000": None}, "telemetry_us_per_tick": None,
           "offline_runs_per_s": None, "montecarlo_runs_per_s": None,
           "montecarlo_paired_runs_per_law_per_min": None, "baseline": {},
           "meta": {"quick": True, "errors": ["closed loop: sitl/server.py is not there"]}}
    text = report.render_table(doc)
    assert "law step NFTBSC" in text and "1000 Hz" in text
    assert "not measured: closed loop" in text


def test_json_into_missing_directory_is_a_usage_error(tmp_path: Path) -> None:
    assert cli.main(["--json", str(tmp_path / "nope" / "b.json"), "--quick"]) == 2


def _check_floor(fl) -> None:
    """The floor section: two ways of waiting on two placements, sane positive finite figures (no speed asserted)."""
    assert isinstance(fl, dict) and set(fl) >= FLOOR_KEYS, fl
    for key in ("udp_rtt_us", "udp_rtt_us_same_cpu"):
        assert set(fl[key]) == set(floor.MODES), fl[key]
        for mode in floor.MODES:
            _check_spread(fl[key][mode], f"floor.{key}.{mode}")
            assert fl[key][mode]["median"] > 0
    for mode in floor.MODES:
        top = fl["max_steps_per_s"][mode]
        assert _finite(top) and top > 0
        assert top == pytest.approx(1e6 / fl["udp_rtt_us"][mode]["median"])
    assert fl["message_bytes"] == floor.lockstep_message_bytes()
    assert isinstance(fl["round_trips"], int) and fl["round_trips"] > 0
    assert set(fl["cpus"]) == {"two_cpus", "same_cpu"}


def test_lockstep_message_sizes_are_the_wire_sizes() -> None:
    # ATTITUDE (28 B payload) + HIL_STATE_QUATERNION (its zero position, speed and acceleration fields truncated
    # away: 36 B) and HIL_ACTUATOR_CONTROLS (81 B), 12 B of MAVLink 2 framing each
    assert floor.lockstep_message_bytes() == {"state": (12 + 28) + (12 + 36), "controls": 12 + 81}


def test_floor_between_two_processes() -> None:
    fl = floor.floor_figures(1, 200)
    _check_floor(fl)
    assert fl["round_trips"] == 200
    assert floor.fraction_of_floor(fl["max_steps_per_s"]["busy"] / 4, fl) == pytest.approx(0.25)
    rtt = fl["udp_rtt_us"]["busy"]["median"]
    assert floor.in_floor_rtts(rtt / 2, fl) == pytest.approx(0.5)
    assert floor.fraction_of_floor(None, fl) is None and floor.fraction_of_floor(1000.0, None) is None
    assert floor.in_floor_rtts(None, fl) is None
    with pytest.raises(ValueError):
        floor.udp_rtt_us("sleepy", 10)


def test_host_names_the_cpu() -> None:
    h = floor.host()
    assert h["cpus"] is None or h["cpus"] >= 1
    if Path("/proc/cpuinfo").exists() and "model name" in Path("/proc/cpuinfo").read_text():
        assert isinstance(h["cpu_model"], str) and h["cpu_model"]


def test_table_renders_the_floor() -> None:
    fl = {"udp_rtt_us": {m: {"median": 20.0, "p99": 30.0, "max": 40.0} for m in floor.MODES},
          "udp_rtt_us_same_cpu": {m: {"median": 21.0, "p99": 31.0, "max": 41.0} for m in floor.MODES},
          "max_steps_per_s": {m: 50000.0 for m in floor.MODES}, "cpus": {"two_cpus": [0, 1], "same_cpu": [0, 0]},
          "message_bytes": {"state": 88, "controls": 93}, "round_trips": 100,
          "in_floor_rtts": {"tick_us": 0.9, "tick_as_wired_numba_us": None}}
    ls = {"ticks_per_s": 12500.0, "realtime_factor_1khz": 12.5, "pinned_realtime_factor_1khz": None,
          "fraction_of_floor": {"realtime_factor_1khz": 0.25}}
    text = report.render_table({"floor": fl, "lockstep": ls, "meta": {"cpu_model": "Test CPU", "cpus": 2}})
    assert "Test CPU, 2 CPUs" in text
    assert "88 B there, 93 B back" in text and "busy, CPUs 0+1" in text and "blocking, CPUs 0+0" in text
    assert "at most 50,000 steps/s" in text and "tick_us 0.90" in text
    assert "12.50× real time (0.250 of the floor)" in text
    assert "floor (UDP round trip" in report.render_table({"meta": {}})


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess, dict]:
    """One `attctl bench --quick --json FILE` for the tests of its output: (the process, the JSON document)."""
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    proc = subprocess.run([sys.executable, "-m", "attctl", "bench", "--quick", "--json", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=240, stdin=subprocess.DEVNULL)
    assert out.exists(), proc.stderr[-2000:]
    return proc, json.loads(out.read_text())


@pytest.mark.slow
def test_bench_quick_has_the_floor(quick_run: tuple[subprocess.CompletedProcess, dict]) -> None:
    proc, doc = quick_run
    _check_floor(doc["floor"])
    rel = doc["floor"]["in_floor_rtts"]
    assert set(rel) == {"tick_us", "tick_as_wired_us", "tick_as_wired_numba_us"}
    assert all(v is None or (_finite(v) and v > 0) for v in rel.values()), rel
    assert _finite(rel["tick_us"]) and _finite(rel["tick_as_wired_us"])
    assert doc["meta"]["cpus"] >= 1 and "cpu_model" in doc["meta"]
    assert "floor: UDP round trip between two processes" in proc.stdout
    if server_available():
        frac = doc["lockstep"]["fraction_of_floor"]
        assert set(frac) == set(cli.LOCKSTEP_FACTORS)
        for key, f in frac.items():
            factor = doc["lockstep"][key]
            assert (f is None) == (factor is None), key
            if f is not None:
                assert _finite(f) and f > 0
                assert f == pytest.approx(factor * 1000.0 / doc["floor"]["max_steps_per_s"]["busy"])
        assert "of the floor)" in proc.stdout


@pytest.mark.slow
def test_bench_quick_writes_the_issue_shape(quick_run: tuple[subprocess.CompletedProcess, dict]) -> None:
    proc, doc = quick_run
    closed_loop = server_available()
    assert set(doc) == TOP_KEYS | {"meta"}, set(doc) ^ TOP_KEYS
    errors = doc["meta"]["errors"]
    if closed_loop:
        assert proc.returncode == 0, (errors, proc.stderr[-2000:])
        assert errors == []

    assert set(doc["law_step_us"]) == set(measure.LAWS)
    for law in measure.LAWS:
        _check_spread(doc["law_step_us"][law], f"law_step_us.{law}")
        _check_spread(doc["baseline"]["law_step_us"][law], f"baseline.law_step_us.{law}")
        assert _finite(doc["baseline"]["ratio"][f"law_{law}"])
    for key in ("allocation_us", "tick_us"):
        _check_spread(doc[key], key)
        _check_spread(doc["baseline"][key], f"baseline.{key}")
    _check_spread(doc["baseline"]["daemon_tick_us"], "baseline.daemon_tick_us")
    assert _finite(doc["telemetry_us_per_tick"]) and doc["telemetry_us_per_tick"] > 0
    assert _finite(doc["offline_runs_per_s"]) and doc["offline_runs_per_s"] > 0
    mc = doc["montecarlo_runs_per_s"]
    mcp = doc["montecarlo_paired_runs_per_law_per_min"]
    assert mc is None or (_finite(mc) and mc > 0)
    assert mcp is None or (_finite(mcp) and mcp > 0)
    try:
        import sitl.montecarlo  # noqa: F401
    except ImportError:
        pass
    else:
        assert mc is not None, doc["meta"]["montecarlo"]
        assert mcp is not None, doc["meta"]["montecarlo_paired"]

    assert set(doc["realtime"]) == {"250", "500", "1000"}
    if not closed_loop:
        pytest.skip("closed-loop figures not measured: sitl/server.py (the SITL server) is missing")
    ls = doc["lockstep"]
    assert set(ls) == {"ticks_per_s", "realtime_factor_1khz", "pinned_realtime_factor_1khz",
                       "realtime_factor_1khz_numba", "pinned_realtime_factor_1khz_numba", "fraction_of_floor"}
    assert _finite(ls["pinned_realtime_factor_1khz"]) and ls["pinned_realtime_factor_1khz"] > 0
    numba = doc["meta"]["numba"] == "installed"
    for key in ("realtime_factor_1khz_numba", "pinned_realtime_factor_1khz_numba"):
        assert (_finite(ls[key]) and ls[key] > 0) if numba else ls[key] is None, key
    assert _finite(ls["ticks_per_s"]) and ls["ticks_per_s"] > 0
    assert ls["realtime_factor_1khz"] == pytest.approx(ls["ticks_per_s"] / 1000.0)
    for hz, rt in doc["realtime"].items():
        assert set(rt) == {"lateness_us", "overruns_per_min", "cpu_percent"}, hz
        _check_spread(rt["lateness_us"], f"realtime.{hz}.lateness_us")
        assert _finite(rt["overruns_per_min"]) and rt["overruns_per_min"] >= 0
        assert _finite(rt["cpu_percent"]) and 0 < rt["cpu_percent"] <= 100.0 * (doc["meta"]["cpus"] or 1)
        assert doc["meta"]["realtime_ticks"][hz] > 0
    assert set(doc["realtime_timing_1khz"]) == {"sleep", "hybrid", "spin"}
    for mode, rt in doc["realtime_timing_1khz"].items():
        _check_spread(rt["lateness_us"], f"realtime_timing_1khz.{mode}.lateness_us")
        assert _finite(rt["overruns_per_min"]) and _finite(rt["cpu_percent"]) and rt["ticks"] > 0, mode
        assert f"controller.timing={mode}" in rt["settings"]
        assert all(_finite(v) and v >= 0.0 for v in rt["steal_ms"].values()), rt["steal_ms"]
    _check_spread(doc["tick_as_wired_us"], "tick_as_wired_us")
    if numba:
        _check_spread(doc["tick_as_wired_numba_us"], "tick_as_wired_numba_us")
        assert "compiled (controller.kernel: numba)" in proc.stdout
    else:
        assert doc["tick_as_wired_numba_us"] is None
    dm = doc["demo"]
    assert set(dm) == {"duration_s", "flight_realtime_factor", "command_wall_s"}
    assert dm["flight_realtime_factor"] > 0 and dm["command_wall_s"] > 0
    table = proc.stdout
    assert "law step CBSC" in table and "lockstep daemon+SITL" in table and "1000 Hz" in table
    assert "1 kHz spin" in table and "attctl demo --duration" in table
