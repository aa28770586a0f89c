"""`attctl bench --estimator`: the laws flown on the truth vs on the AHRS estimate, with sensor noise.

Each law flies our SITL over PX4's simulator interface (`attctl sitl --set sim.protocol=px4`, the rigid-body
plant, lockstep as fast as possible) from a tilt (roll 0.3, pitch −0.2 rad) to level in HOLD, twice on the same
seeded noise — gyro white noise and bias, accelerometer and magnetometer white noise on HIL_SENSOR (`NOISE`) —
once with `estimator.kind: truth` (the attitude of HIL_STATE_QUATERNION, rates from the noisy gyro) and once with
`estimator.kind: ahrs` (attitude from x-io's Fusion on the IMU). The figures come from the daemon's state record
and are of the TRUE attitude (the record's roll_truth.. with the AHRS): settle time per axis (|ξ − ξ_target| ≤
0.02 rad for good, the target HOLD's: level at the yaw held; attctl.core.metrics), the RMS of the true error over
the last `TAIL_S` s (all axes together) and, with the AHRS, the RMS of the estimate's error. Lockstep and seeded
noise: the same figures on every machine.
"""

from __future__ import annotations

import csv
import math
import signal
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from attctl import procs
from attctl.core.metrics import CHANNELS, metrics_from_arrays
from attctl.core.registry import LAW_NAMES

#: HIL_SENSOR's errors (sitl `faults.noise.*`): gyro 0.01 rad/s white + a bias, accelerometer 0.2 m/s², mag 0.005 G.
NOISE = ("faults.noise.rate_std=[0.01,0.01,0.01]", "faults.noise.rate_bias=[0.002,-0.002,0.001]",
         "faults.noise.accel_std=0.2", "faults.noise.mag_std=0.005", "faults.seed=1")
INITIAL = "initial.attitude=[0.3,-0.2,0.0]"
KINDS = ("truth", "ahrs")
TAIL_S = 2.0


#: The plants: ours (`attctl sitl`, px4 protocol, rigid body, the NOISE above) and RotorPy's PX4Multirotor
#: (`python -m sitl.rotorpy_plant`: its Hummingbird with its own IMU model, no magnetometer; the rotorpy extra).
PLANTS = ("attctl", "rotorpy")


def _plant_argv(plant: str, duration: float) -> list[str]:
    if plant == "rotorpy":
        roll, pitch, yaw = INITIAL.split("=", 1)[1].strip("[]").split(",")
        return procs.python_argv("sitl.rotorpy_plant", "--port", "0", "--duration", f"{duration:g}",
                                 "--attitude", roll, pitch, yaw, "--answer-timeout", "1.0")
    return procs.python_argv("attctl", "sitl", *procs.set_args([
        "sim.protocol=px4", "sim.speed=max", "sim.port=0", "sim.status_period=0", f"sim.duration={duration:g}",
        "plant.model=rigid_body", INITIAL, *NOISE]))


def fly(workdir: Path, law: str, kind: str, duration: float, plant: str = "attctl") -> dict[str, np.ndarray]:
    """One flight (module docstring) in `workdir` on `plant` (PLANTS): the state record's numeric columns."""
    csv_path = workdir / f"state_{plant}_{law}_{kind}.csv"
    airframe = ["airframe.preset=rotorpy_hummingbird"] if plant == "rotorpy" else []
    with procs.ChildGroup(workdir, grace=5.0, sig=signal.SIGINT) as group:
        sitl = group.start(f"sitl_{law}_{kind}", _plant_argv(plant, duration))
        try:
            port = sitl.wait_ready()["port"]
        except procs.ChildError as exc:
            raise RuntimeError(f"SITL did not start: {exc}") from None
        gcs, off = group.udp_socket(), group.udp_socket()
        daemon = group.start(f"run_{law}_{kind}", procs.python_argv("attctl", "run", *procs.set_args([
            f"links.sim=tcp:127.0.0.1:{port}", f"links.gcs=udpout:127.0.0.1:{procs.port_of(gcs)}",
            f"links.offboard=udpout:127.0.0.1:{procs.port_of(off)}", "links.gcs_local_port=0",
            "links.offboard_local_port=0", "telemetry.enabled=false", "params.store=false", "record.flight_logs=false",
            "safety.auto_arm=true", "mode=HOLD", f"controller.law={law}", f"estimator.kind={kind}",
            f"record.state_file={csv_path}", *airframe])))
        limit = time.monotonic() + 60.0 + 10.0 * duration
        while sitl.alive() and daemon.alive() and time.monotonic() < limit:  # the SITL stops at sim.duration
            time.sleep(0.05)
        if sitl.alive() or sitl.returncode != 0:
            raise RuntimeError(f"{law}/{kind}: the SITL did not finish its {duration:g} s:\n{sitl.tail()}\n"
                               f"{daemon.tail()}")
        daemon.stop()
    with open(csv_path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise RuntimeError(f"{law}/{kind}: empty state record")
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if k != "mode"}


def figures(cols: dict[str, np.ndarray], duration: float) -> dict[str, Any]:
    """Settle time per axis (s, None: not settled), RMS true error over the tail (rad) and the estimate's RMS error
    (rad, None on the truth) of one flight's record."""
    t = cols["t"] - cols["t"][0]
    truth = "roll_truth" in cols
    # the error from HOLD's target: level, at the yaw held (the reference's final yaw; its filter's ramp included)
    target = (0.0, 0.0, float(cols["ref_yaw"][-1]))
    z = np.stack([cols[f"{a}_truth" if truth else a] - target[i] for i, a in enumerate(CHANNELS)], axis=1)
    z = (z + math.pi) % (2 * math.pi) - math.pi
    u = np.stack([cols[f"torque_cmd_{a}"] for a in CHANNELS], axis=1)
    m = metrics_from_arrays(t, z, u, float(np.median(np.diff(t))), duration).as_json()
    tail = t >= t[-1] - TAIL_S
    err = cols.get("estimate_error")
    return {"settle_time_s": {a: m[a]["settle_time_s"] for a in CHANNELS},
            "rms_error_tail_rad": float(np.sqrt(np.mean(np.sum(z[tail] ** 2, axis=1)))),
            "rms_estimate_error_rad": None if err is None else float(np.sqrt(np.mean(err ** 2))),
            "rms_estimate_error_tail_rad": None if err is None else float(np.sqrt(np.mean(err[tail] ** 2))),
            "ticks": int(len(t))}


def estimator_bench(duration: float = 6.0, laws: Sequence[str] = LAW_NAMES,
                    log: Callable[[str], None] = lambda s: None, plant: str = "attctl") -> dict[str, Any]:
    """{"plant", "duration", "noise", "initial", "laws": {law: {"truth"|"ahrs": figures}}}, every law twice on
    `plant` (module docstring; PLANTS)."""
    doc: dict[str, Any] = {"plant": plant, "duration": duration,
                           "noise": list(NOISE) if plant == "attctl" else "RotorPy's own IMU model",
                           "initial": INITIAL, "laws": {}}
    with tempfile.TemporaryDirectory(prefix="attctl-bench-est-") as tmp:
        for law in laws:
            doc["laws"][law] = {}
            for kind in KINDS:
                log(f"estimator bench: {law} on {kind} ...")
                doc["laws"][law][kind] = figures(fly(Path(tmp), law, kind, duration, plant), duration)
    return doc


def _s(v: float | None, fmt: str) -> str:
    return "   —  " if v is None else format(v, fmt)


def render(doc: dict[str, Any]) -> str:
    """The figures as a table."""
    noise = ("HIL_SENSOR noise: gyro 0.01 rad/s + bias [0.002,-0.002,0.001], accel 0.2 m/s², mag 0.005 G"
             if doc.get("plant", "attctl") == "attctl" else "RotorPy's PX4Multirotor with its own IMU, no magnetometer")
    lines = [f"HOLD from {doc['initial'].split('=', 1)[1]} rad to level, {doc['duration']:g} s, rigid body "
             f"({doc.get('plant', 'attctl')}); {noise} (true errors)",
             "law      attitude  settle roll/pitch/yaw (s)   RMS true error last 2 s (rad)  RMS estimate error (rad)",
             "-" * 104]
    for law, by_kind in doc["laws"].items():
        for kind, f in by_kind.items():
            st = f["settle_time_s"]
            lines.append(f"{law:<8} {kind:<8}  {_s(st['roll'], '6.3f')} {_s(st['pitch'], '6.3f')} "
                         f"{_s(st['yaw'], '6.3f')}         {f['rms_error_tail_rad']:.5f}"
                         f"                        {_s(f['rms_estimate_error_rad'], '.5f')}")
    return "\n".join(lines)
