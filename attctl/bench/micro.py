"""The in-process figures: law step, allocation and tick compute (scalar fast path and the vectorised
numpy baseline), Daemon.tick as wired, telemetry publishing, offline and Monte Carlo throughput."""

from __future__ import annotations

import contextlib
import importlib
import os
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from attctl import procs
from attctl.bench.measure import LAWS, spread, time_calls


def _states(n: int, seed: int = 1) -> list[tuple]:
    """n tracking situations (angles, rates, ref, ref rate, ref accel) as tuples of floats, typical of flight."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        ref = rng.uniform(-1.0, 1.0, 3)
        ang = ref + rng.normal(0.0, 0.2, 3)
        out.append((tuple(ang.tolist()), tuple(rng.normal(0.0, 1.0, 3).tolist()), tuple(ref.tolist()),
                    tuple(rng.normal(0.0, 0.5, 3).tolist()), tuple(rng.normal(0.0, 2.0, 3).tolist())))
    return out


def micro_figures(samples: int) -> dict[str, Any]:
    """Law step, allocation and tick compute, scalar fast path and vectorised core."""
    from attctl.core.allocation import Mixer, ScalarMixer
    from attctl.core.laws import AttitudeState, BacksteppingLaw, LawParams, Reference, ScalarBacksteppingLaw
    from attctl.core.model import Airframe
    from attctl.core.reference import FilterParams, ScalarFilter, SetpointFilter
    from attctl.mavlink.codec import MavCodec

    af, lp, fp = Airframe(), LawParams(), FilterParams()
    states = _states(256)
    m = len(states)
    arr = [tuple(np.array(v) for v in s) for s in states]
    refs = [Reference(a[2], a[3], a[4]) for a in arr]
    sstates = [(AttitudeState(s[0], s[1]), Reference(s[2], s[3], s[4])) for s in states]
    astates = [AttitudeState(a[0], a[1]) for a in arr]
    fast_law, vec_law, vec_step = {}, {}, {}
    law_fast, law_vec = {}, {}
    for name in LAWS:
        sl = ScalarBacksteppingLaw(name, lp, af)
        vl = BacksteppingLaw(name, lp, af)
        fast_law[name], vec_law[name] = sl, vl

        def f_fast(i: int, sl=sl) -> None:
            st, ref = sstates[i % m]
            sl.step(0.0, st, ref)

        def f_vec(i: int, vl=vl) -> None:
            vl.step(0.0, astates[i % m], refs[i % m])

        law_fast[name] = time_calls(f_fast, samples)
        law_vec[name] = time_calls(f_vec, samples)
        vec_step[name] = vl

    hover = af.hover_thrust
    mixer = Mixer(af.arm_length, af.thrust_coeff, af.yaw_ratio, af.rotor_speed_min, af.rotor_speed_max)
    smixer = ScalarMixer.from_airframe(af)
    # Demands: the torques the NFTBSC law asks for in these situations (some saturate).
    torques = [fast_law["nftbsc"].step(0.0, *s)[0] for s in sstates]
    torques_arr = [np.array(t) for t in torques]
    alloc_fast = time_calls(lambda i: smixer.allocate(hover, torques[i % m]), samples)
    alloc_vec = time_calls(lambda i: mixer.allocate(hover, torques_arr[i % m]), samples)

    # The tick's compute (HOLD-like: filter → law → allocation → normalised controls → encode).
    codec_f, codec_v = MavCodec(1, 1), MavCodec(1, 1)
    w_max = af.rotor_speed_max
    sfilt, vfilt = ScalarFilter(fp), SetpointFilter(fp)
    target_f, target_v = (0.1, -0.1, 0.3), np.array([0.1, -0.1, 0.3])
    zeros12 = [0.0] * 12
    sl, vl = fast_law["nftbsc"], vec_law["nftbsc"]

    def tick_fast(i: int) -> bytes:
        ref = sfilt.update(1e-3, target_f)
        u, _, _ = sl.step(0.0, sstates[i % m][0], ref)
        w, _, _, _ = smixer.allocate(hover, u)
        ctl = [w[0] / w_max, w[1] / w_max, w[2] / w_max, w[3] / w_max] + zeros12
        return codec_f.encode("hil_actuator_controls", i * 1000, ctl, 128, 1)

    def tick_vec(i: int) -> bytes:
        ref = vfilt.update(1e-3, target_v)
        out = vl.step(0.0, astates[i % m], ref)
        al = mixer.allocate(hover, out.torque)
        ctl = (al.rotor_speed / w_max).tolist() + zeros12
        return codec_v.encode("hil_actuator_controls", i * 1000, ctl, 128, 1)

    tick_f = time_calls(tick_fast, samples)
    tick_v = time_calls(tick_vec, samples)
    encode = time_calls(lambda i: codec_f.encode("hil_actuator_controls", i, [0.5] * 4 + zeros12, 128, 1), samples)

    law_step = {n: spread(law_fast[n]) for n in LAWS}
    base_law = {n: spread(law_vec[n]) for n in LAWS}
    allocation, base_alloc = spread(alloc_fast), spread(alloc_vec)
    tick, base_tick = spread(tick_f), spread(tick_v)

    def ratio(v: dict | None, f: dict | None) -> float | None:
        return None if not v or not f or f["median"] <= 0 else v["median"] / f["median"]

    return {
        "law_step_us": law_step,
        "allocation_us": allocation,
        "tick_us": tick,
        "encode_us": spread(encode),
        "baseline": {
            "what": "vectorised numpy core called once per tick (BacksteppingLaw.step, Mixer.allocate, "
                    "SetpointFilter.update); ratio = baseline median / fast-path median",
            "law_step_us": base_law,
            "allocation_us": base_alloc,
            "tick_us": base_tick,
            "ratio": {**{f"law_{n}": ratio(base_law[n], law_step[n]) for n in LAWS},
                      "allocation": ratio(base_alloc, allocation), "tick": ratio(base_tick, tick)},
        },
    }


def daemon_tick_figure(ticks: int, kernel: str = "python", sets: Sequence[str] = ()) -> dict[str, float] | None:
    """The daemon's tick as wired (HOLD, armed, no telemetry, links to sockets held here), µs per tick, with
    `controller.kernel` = `kernel`: one pass of attctl.daemon.tick.Tick (commander, controller, the
    HIL_ACTUATOR_CONTROLS send, the certificate), its sample recorded (Reporter.record) and the pass's queue
    drained (Tick.drain), as the daemon's loop does for each state. `sets`: more config overrides (e.g. the
    airframe)."""
    from attctl.config.schema import load_config
    from attctl.config.sections import AttctlConfig
    from attctl.control.vehicle import VehicleState
    from attctl.daemon.service import Daemon

    # the three links send to sockets held here for the measurement (nobody else can have those ports)
    with contextlib.ExitStack() as held, open(os.devnull, "w") as null, contextlib.redirect_stderr(null), \
            contextlib.redirect_stdout(null):
        sim, gcs, off = (f"udpout:127.0.0.1:{procs.port_of(held.enter_context(procs.udp_socket()))}"
                         for _ in range(3))
        cfg = load_config(AttctlConfig, None, [
            "telemetry.enabled=false", "links.gcs_local_port=0", "links.offboard_local_port=0",
            f"links.sim={sim}", f"links.gcs={gcs}", f"links.offboard={off}", "mode=HOLD", "params.store=false",
            f"controller.kernel={kernel}", *sets])
        d = Daemon(cfg)
        try:
            d.open()
            # as the daemon builds it from a state message: tuples of floats, the µs time stamp
            tick, rep = d.tick, d.reporter
            tick.state = VehicleState(0.0, (0.1, 0.2, 0.3), (0.1, 0.1, 0.1), time.monotonic(), 0)
            tick.commander.armed = True

            def one(k: int) -> None:
                now = time.monotonic()
                st = tick.state
                assert st is not None
                st.t, st.t_us, st.received = k * 1e-3, k * 1000, now
                rep.record(tick.step(now, k * 1e-3, k * 1000))
                tick.drain()

            us = time_calls(one, ticks)
        finally:
            with contextlib.suppress(Exception):
                d.shutdown()
    return spread(us)


# ------------------------------------------------------------------------------------ throughput


def offline_runs_per_s(reps: int, run_s: float) -> float:
    """Paper runs per second: (run_s / 10 s) per wall second of simulate_paper (NFTBSC, 1 ms), median of reps."""
    from attctl.core.laws import LawParams
    from attctl.core.model import Airframe
    from sitl.experiments import simulate_paper

    af, lp = Airframe(), LawParams()
    simulate_paper("nftbsc", lp, af, 1e-3, 0.05)  # warm up
    rates = []
    for _ in range(reps):
        t0 = time.perf_counter()
        simulate_paper("nftbsc", lp, af, 1e-3, run_s)
        rates.append((run_s / 10.0) / (time.perf_counter() - t0))
    return float(np.median(rates))


def montecarlo_runs_per_s(runs: int, duration: float) -> tuple[float | None, str]:
    """sitl.montecarlo.run_study on one worker: NFTBSC, `runs` runs of `duration` s with the default draws.

    Returned as runs per second of the study's default 10 s horizon (cost is linear in the horizon), or
    None with the reason when sitl.montecarlo is not there or has no `run_study`."""
    try:
        mc = importlib.import_module("sitl.montecarlo")
        from attctl.config.schema import build
        from sitl.montecarlo.config import MonteCarloConfig
    except ImportError as exc:
        return None, f"sitl.montecarlo not available ({exc})"
    run_study = getattr(mc, "run_study", None)
    if not callable(run_study):
        return None, "sitl.montecarlo has no run_study(cfg, workers)"
    cfg = build(MonteCarloConfig, {"runs": runs, "duration": duration, "batch_size": runs, "laws": ["nftbsc"],
                                   "spec": {"settle_within": min(3.0, duration)}})
    t0 = time.perf_counter()
    run_study(cfg, 1)
    wall = time.perf_counter() - t0
    return runs * (duration / 10.0) / wall, (f"run_study: {runs} NFTBSC runs x {duration:g} s, default draws, "
                                             f"1 worker, {wall:.1f} s wall; as 10-s runs per second")


def montecarlo_paired_per_law_per_min(runs: int, duration: float, workers: int) -> tuple[float | None, str]:
    """The paired study as `attctl montecarlo --runs N` runs it (the paper's three laws, default draws and
    batch size, the local engine on `workers` processes): runs per law per minute of the study's 10 s
    horizon (cost is linear in the horizon), or None with the reason when sitl.montecarlo is not there."""
    try:
        from attctl.config.schema import build
        from sitl.montecarlo.config import MonteCarloConfig
        from sitl.montecarlo.study import run_study
    except ImportError as exc:
        return None, f"sitl.montecarlo not available ({exc})"
    cfg = build(MonteCarloConfig, {"runs": runs, "duration": duration, "spec": {"settle_within": min(3.0, duration)}})
    study = run_study(cfg, workers)
    rate = runs * (duration / 10.0) / study.wall_s * 60.0
    return rate, (f"run_study: {runs} runs x {duration:g} s x {len(cfg.laws)} laws (paired), default draws, "
                  f"{study.workers} worker(s), {study.wall_s:.1f} s wall; as 10-s runs per law per minute")


def telemetry_us_per_tick(samples: int) -> tuple[float | None, dict[str, Any]]:
    """Median µs of Telemetry.publish_state per call, listening on an OS-chosen loopback port (every call
    published)."""
    try:
        from attctl.telemetry import Telemetry, TelemetrySettings
    except ImportError as exc:
        return None, {"error": f"attctl.telemetry not available ({exc})"}
    msgs: list[str] = []
    tm = Telemetry(TelemetrySettings(listen=("tcp/127.0.0.1:0",), key_prefix="attctl/bench", state_hz=0.0),
                   log=msgs.append).open()
    try:
        if not tm.active:
            return None, {"error": "telemetry did not start: " + "; ".join(msgs)}
        v3 = [0.1, 0.2, 0.3]
        n_total = samples + 200
        dicts = [{"t": i * 1e-3, "seq": i, "law": "nftbsc", "armed": True, "mode": "HOLD", "attitude": v3,
                  "rates": v3, "ref": v3, "ref_rate": v3, "z1": v3, "z2": v3, "torque": v3, "torque_applied": v3,
                  "thrust": 5.1, "rotor_speed": [200.0] * 4, "saturated": False} for i in range(n_total)]
        # Bursts well inside the publisher's queue, each drained before the next, so that every call takes the
        # publishing path (a full queue would make publish_state a cheap drop and flatter the figure).
        burst = 100
        clock = time.perf_counter_ns
        us = np.empty(n_total)
        c0 = time.process_time()
        w0 = time.perf_counter()
        for start in range(0, n_total, burst):
            for i in range(start, min(start + burst, n_total)):
                t0 = clock()
                tm.publish_state(i * 1e-3, dicts[i])
                us[i] = clock() - t0
            deadline = time.monotonic() + 5.0
            while tm.stats().get("queued", 0) and time.monotonic() < deadline:
                time.sleep(0.0005)
        cpu = time.process_time() - c0
        st = tm.stats()
        published = st.get("published") or 0
        us = us[200:] / 1000.0  # the first calls warm up
        return float(np.median(us)), {
            "publish_state_us": spread(us), "wall_s": time.perf_counter() - w0,
            # process CPU (caller + publisher thread: JSON encoding, zenoh put) per published sample
            "cpu_us_per_sample": cpu / max(published, 1) * 1e6,
            "published": published, "dropped": st.get("dropped")}
    finally:
        tm.close()
