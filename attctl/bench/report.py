"""The bench figures as a readable text table."""

from __future__ import annotations

from attctl.bench.measure import LAWS, RATES


def _f(d: dict | None, key: str = "median", fmt: str = "{:.1f}") -> str:
    if not d or d.get(key) is None:
        return "—"
    return fmt.format(d[key])


def _row3(d: dict | None, fmt: str = "{:.2f}") -> str:
    return f"{_f(d, 'median', fmt):>9} {_f(d, 'p99', fmt):>9} {_f(d, 'max', fmt):>9}"


def render_table(doc: dict) -> str:
    """The figures as a readable text table."""
    b = doc.get("baseline") or {}
    meta = doc.get("meta", {})
    out = [f"attctl bench ({'quick' if meta.get('quick') else 'full'}) — {meta.get('cpu_model') or 'CPU ?'}, "
           f"{meta.get('cpus')} CPUs, Python {meta.get('python')}, numpy {meta.get('numpy')}, "
           f"load {meta.get('loadavg')}",
           "",
           f"{'per call (µs)':34} {'median':>9} {'p99':>9} {'max':>9} | {'numpy median':>12} {'ratio':>6}"]

    def line(label: str, fast: dict | None, base: dict | None, ratio: float | None) -> None:
        r = "—" if ratio is None else f"{ratio:.1f}×"
        out.append(f"{label:34} {_row3(fast)} | {_f(base, 'median', '{:.2f}'):>12} {r:>6}")

    ratio = b.get("ratio", {})
    for law in LAWS:
        line(f"law step {law.upper()} (scalar)", (doc.get("law_step_us") or {}).get(law),
             (b.get("law_step_us") or {}).get(law), ratio.get(f"law_{law}"))
    line("allocation eq. 4 (scalar)", doc.get("allocation_us"), b.get("allocation_us"), ratio.get("allocation"))
    line("tick: filter+law+alloc+encode", doc.get("tick_us"), b.get("tick_us"), ratio.get("tick"))
    line("  of which encode", meta.get("encode_us"), None, None)
    line("Daemon.tick as wired now", b.get("daemon_tick_us"), None, None)
    tel = doc.get("telemetry_us_per_tick")
    tmeta = meta.get("telemetry", {})
    out.append(f"{'telemetry publish_state (caller)':34} {_row3(tmeta.get('publish_state_us'))} | "
               f"CPU incl. publisher thread {tmeta.get('cpu_us_per_sample', float('nan')):.1f} µs/sample"
               if tel is not None else f"{'telemetry publish_state':34} {'—':>9}")
    out.append("")
    out += _throughput_and_loops(doc, meta)
    out.append(f"load average at start {meta.get('loadavg')}, at end {meta.get('loadavg_end', '—')}")
    if meta.get("errors"):
        out.append("")
        out += [f"not measured: {e}" for e in meta["errors"]]
    return "\n".join(out)


def _throughput_and_loops(doc: dict, meta: dict) -> list[str]:
    """The throughput and closed-loop part of the table."""
    out: list[str] = []
    off = doc.get("offline_runs_per_s")
    mc = doc.get("montecarlo_runs_per_s")
    out.append(f"offline paper runs/s (1 law, 10 s @ 1 ms): {'—' if off is None else f'{off:.2f}'}")
    out.append(f"Monte Carlo runs/s: {'—' if mc is None else f'{mc:.2f}'}  ({meta.get('montecarlo', '')})")
    mcp = doc.get("montecarlo_paired_runs_per_law_per_min")
    out.append(f"Monte Carlo paired study, runs per law per minute: {'—' if mcp is None else f'{mcp:,.0f}'}  "
               f"({meta.get('montecarlo_paired', '')})")
    out += _floor_lines(doc.get("floor"))
    out += _lockstep_lines(doc.get("lockstep"))
    out.append("")
    out.append(f"{'real-time loop':16} {'late p50':>9} {'p99':>9} {'max µs':>9} {'overruns/min':>13} {'CPU %':>7} "
               f"{'compute p50/p99 µs':>19}")
    for hz in (str(r) for r in RATES):
        rt = (doc.get("realtime") or {}).get(hz)
        if not rt:
            out.append(f"{hz + ' Hz':16} {'—':>9}")
            continue
        cpu = rt.get("cpu_percent")
        comp = meta.get("realtime_compute_us", {}).get(hz) or {}
        cs = ("—" if comp.get("median") is None else f"{comp['median']:.0f}/{comp['p99']:.0f}")
        out.append(f"{hz + ' Hz':16} {_row3(rt['lateness_us'], '{:.0f}')} {rt['overruns_per_min']:>13.1f} "
                   f"{'—' if cpu is None else f'{cpu:.1f}':>7} {cs:>19}")
    for hz, counters in (meta.get("realtime_counters") or {}).items():
        if counters:
            out.append(f"  {hz} Hz daemon counters: " + ", ".join(f"{k}={v}" for k, v in counters.items())
                       + ("  (states refused: the vehicle left the valid range, figures are of a loop in failsafe)"
                          if counters.get("state_rejected") else ""))
    for mode, rt in (doc.get("realtime_timing_1khz") or {}).items():
        if rt:
            cpu = rt.get("cpu_percent")
            steal = rt.get("steal_ms") or {}
            st = ", ".join(f"{c} {v:g}" for c, v in steal.items() if c != "cpu")
            out.append(f"{'1 kHz ' + mode:16} {_row3(rt['lateness_us'], '{:.0f}')} {rt['overruns_per_min']:>13.1f} "
                       f"{'—' if cpu is None else f'{cpu:.1f}':>7}" + (f"  hypervisor steal ms: {st}" if st else ""))
    tw = doc.get("tick_as_wired_us")
    if tw:
        out.append(f"daemon tick as wired: median {tw['median']:.1f} µs, p99 {tw['p99']:.1f} µs")
    tn = doc.get("tick_as_wired_numba_us")
    if tn:
        out.append(f"daemon tick as wired, compiled (controller.kernel: numba): median {tn['median']:.1f} µs, "
                   f"p99 {tn['p99']:.1f} µs")
    dm = doc.get("demo")
    if dm:
        out.append(f"attctl demo --duration {dm['duration_s']:g}: flight {dm['flight_realtime_factor']:.1f}× real "
                   f"time, whole command {dm['command_wall_s']:.1f} s wall")
    return out


def _floor_lines(fl: dict | None) -> list[str]:
    """The floor (attctl.bench.floor): the bare UDP round trip between two processes, per way of waiting and
    placement, and the tick figures in units of the busy one on two CPUs."""
    if not fl:
        return ["floor (UDP round trip between two processes on 127.0.0.1): —"]
    size, top, cpus = fl.get("message_bytes") or {}, fl.get("max_steps_per_s") or {}, fl.get("cpus") or {}
    out = [f"floor: UDP round trip between two processes on 127.0.0.1, {size.get('state')} B there, "
           f"{size.get('controls')} B back ({fl.get('round_trips')} of each kind; µs):"]
    for key, where in (("udp_rtt_us", "two_cpus"), ("udp_rtt_us_same_cpu", "same_cpu")):
        for mode in ("blocking", "busy"):
            label = f"{mode}, CPUs {'+'.join(str(c) for c in cpus.get(where, ()))}"
            m = top.get(mode) if key == "udp_rtt_us" else None
            out.append(f"  {label:32} {_row3((fl.get(key) or {}).get(mode))}"
                       + (f"   at most {m:,.0f} steps/s" if m is not None else ""))
    rel = {k: v for k, v in (fl.get("in_floor_rtts") or {}).items() if v is not None}
    if rel:
        out.append("  tick medians in busy two-CPU round trips: " + ", ".join(f"{k} {v:.2f}" for k, v in rel.items()))
    return out


def _lockstep_lines(ls: dict | None) -> list[str]:
    """The lockstep factors, each with its fraction of the floor (attctl.bench.floor.fraction_of_floor)."""
    if not ls:
        return ["lockstep daemon+SITL over UDP @ 1 kHz: —"]
    frac = ls.get("fraction_of_floor") or {}

    def of_floor(key: str) -> str:
        return "" if frac.get(key) is None else f" ({frac[key]:.3f} of the floor)"

    pinned = ls.get("pinned_realtime_factor_1khz")
    out = [f"lockstep daemon+SITL over UDP @ 1 kHz: {ls['ticks_per_s']:.0f} ticks/s = "
           f"{ls['realtime_factor_1khz']:.2f}× real time{of_floor('realtime_factor_1khz')}"
           + (f"; daemon on its own CPU {pinned:.2f}×{of_floor('pinned_realtime_factor_1khz')}"
              if pinned is not None else "")]
    if ls.get("realtime_factor_1khz_numba") is not None:
        pin = ls.get("pinned_realtime_factor_1khz_numba")
        out.append(f"  compiled tick (controller.kernel: numba): {ls['realtime_factor_1khz_numba']:.2f}×"
                   f"{of_floor('realtime_factor_1khz_numba')}"
                   + (f"; daemon on its own CPU {pin:.2f}×{of_floor('pinned_realtime_factor_1khz_numba')}"
                      if pin is not None else ""))
    return out
