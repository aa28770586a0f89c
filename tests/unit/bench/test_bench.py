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

from attctl.bench import cli, measure, report
from attctl.bench.closed_loop import STOP_MARK, daemon_stats, server_available, steal_s

ROOT = Path(__file__).resolve().parents[3]
SPREAD_KEYS = {"median", "p99", "max"}
TOP_KEYS = {"law_step_us", "allocation_us", "tick_us", "lockstep", "realtime", "telemetry_us_per_tick",
            "offline_runs_per_s", "montecarlo_runs_per_s", "montecarlo_paired_runs_per_law_per_min", "baseline",
            "realtime_timing_1khz", "tick_as_wired_us", "tick_as_wired_numba_us", "demo"}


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


@pytest.mark.slow
def test_bench_quick_writes_the_issue_shape(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, "-m", "attctl", "bench", "--quick", "--json", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=240, stdin=subprocess.DEVNULL)
    closed_loop = server_available()
    assert out.exists(), proc.stderr[-2000:]
    doc = json.loads(out.read_text())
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
                       "realtime_factor_1khz_numba", "pinned_realtime_factor_1khz_numba"}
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
