"""`python -m sitl.rotorpy_plant`: RotorPy's `PX4Multirotor` (an outside plant) served on PX4's simulator interface.

RotorPy 3.0.0 (`pip install 'attctl[rotorpy]'`) models a rigid body with motor lag (`tau_m`) and, with
`aero=True` (always here), parasitic drag, rotor drag, induced inflow and translational lift. Its
`PX4Multirotor` listens on TCP (its `mavlink_url`, `tcpin:localhost:4560` by default), waits for a HEARTBEAT,
then per step sends HIL_STATE_QUATERNION and HIL_SENSOR and takes HIL_ACTUATOR_CONTROLS `controls[i]` ·
`rotor_speed_max` as rotor i's commanded speed in RotorPy's own rotor order. This launcher:

- builds it for RotorPy's AscTec Hummingbird (`rotorpy.vehicles.hummingbird_params`; attctl's airframe
  `preset: rotorpy_hummingbird` lists its rotors in that order) with aerodynamics and motor dynamics on,
  `enable_ground=True`, starting `--altitude` m up at `--attitude` (roll, pitch, yaw rad, FRD in NED) turning at
  `--rates` (p, q, r rad/s, body FRD), rotors at hover speed, not moving;
- listens on `--host`:`--port` (0: an OS-chosen port) by passing `mavlink_url=tcpin:HOST:PORT` and reports the
  bound port on its ready line (`sitl: ready {"host", "port", ...}` on stderr, as `attctl sitl`) before
  RotorPy blocks waiting for the HEARTBEAT;
- steps `--dt` s (4 ms: PX4's Gazebo rate) until `--duration` s of sim time, SIGINT or SIGTERM, then prints
  `sitl: exit t=<s>s steps=N missed=M stale=K` and exits 0;
- counts RotorPy's lockstep misses: it waits `--answer-timeout` wall seconds (RotorPy's own 10 ms unless
  told otherwise) for the answer and otherwise steps with the rotors commanded to zero (`missed`). Unlike
  RotorPy, which takes the oldest queued answer (so after one miss every later step flies the answer to the
  step before), answers stamped before the current step are dropped and counted (`stale`); an answer with a
  non-finite control steps with the rotors at zero (`bad`); controls are clipped to [0, 1]. After
  `--give-up` wall seconds without any answer it exits 1 (the controller went away).

Frames (docs/airframes.md): HIL_STATE_QUATERNION's body rates are RotorPy's FLU `w` (pitch and yaw rate
signs flipped for MAVLink's FRD), HIL_SENSOR's gyro is FRD: fly it with `links.sim_rates: sensor`.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from collections.abc import Sequence
from types import FrameType
from typing import Any

import numpy as np

from attctl.core.angles import euler_to_quat_scalar

#: RotorPy's own wait for an answer (rotorpy/vehicles/px4_multirotor.py, `_fetch_latest_px4_control`), s.
ROTORPY_ANSWER_TIMEOUT = 0.01
#: scipy solve_ivp settings per --integrator: RK45 is RotorPy's `Multirotor` default (None: its own), Radau
#: `PX4Multirotor`'s own (about 4x slower per step here: ~5 ms against ~1.3 ms).
INTEGRATORS: dict[str, dict | None] = {"rk45": None,
                                       "radau": {"method": "Radau", "rtol": 1e-3, "atol": 1e-6, "max_step": 0.01}}
#: Wall seconds the launcher waits for the controller's HEARTBEAT before it gives up.
CONNECT_TIMEOUT = 60.0


class _Stop(Exception):
    """SIGINT / SIGTERM / SIGALRM received."""


def _stop(signum: int, _frame: FrameType | None) -> None:
    raise _Stop(signal.Signals(signum).name)


def rotorpy_quaternion(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """RotorPy's attitude quaternion [x, y, z, w] (body FLU → world ENU) for Euler ZYX angles (rad) of
    body FRD in NED: the inverse of RotorPy's own `Ardupilot._quaternion_rotorpy_to_aerospace`."""
    from rotorpy.vehicles.ardupilot_multirotor import Ardupilot
    from scipy.spatial.transform import Rotation

    frd2ned = Rotation.from_quat(euler_to_quat_scalar(roll, pitch, yaw), scalar_first=True)
    glu2enu = Ardupilot.M_enu2ned.inv() * frd2ned * Ardupilot.M_glu2frd.inv()
    return np.asarray(glu2enu.as_quat(scalar_first=False), dtype=float)


def build_vehicle(args: argparse.Namespace, log: Any = sys.stderr) -> Any:
    """The PX4Multirotor subclass instance, connected (blocks until the controller's HEARTBEAT)."""
    from rotorpy.vehicles.hummingbird_params import quad_params
    from rotorpy.vehicles.px4_multirotor import PX4Multirotor, _compute_hover_rotor_speeds

    class CountingPX4Multirotor(PX4Multirotor):  # type: ignore[misc]
        """PX4Multirotor reporting its bound port and counting lockstep misses (module docstring)."""

        steps = 0
        missed = 0
        stale = 0
        bad = 0
        last_answer = time.monotonic()

        @property
        def conn(self) -> Any:
            return self._conn

        @conn.setter
        def conn(self, value: Any) -> None:  # PX4Multirotor.__init__ sets it, then waits for a HEARTBEAT
            self._conn = value
            port = int(value.listen.getsockname()[1])
            log.write("sitl: ready " + json.dumps({"host": args.host, "port": port, "plant": "rotorpy",
                                                   "vehicle": "hummingbird", "dt": args.dt,
                                                   "integrator": args.integrator}) + "\n")
            log.flush()

        def _fetch_latest_px4_control(self, blocking: bool = True) -> dict | None:
            stamp = int(self.t * 1e6)
            end = time.monotonic() + args.answer_timeout
            self.steps += 1
            while True:
                left = end - time.monotonic()
                msg = self.conn.recv_match(type="HIL_ACTUATOR_CONTROLS", blocking=left > 0, timeout=max(left, 0))
                if msg is None:
                    self.missed += 1
                    if time.monotonic() - self.last_answer > args.give_up:
                        raise TimeoutError(f"no HIL_ACTUATOR_CONTROLS for {args.give_up:g} s: the controller "
                                           "went away")
                    return None
                self.last_answer = time.monotonic()
                controls = np.asarray(msg.controls[:self.num_rotors], dtype=float)
                if not np.all(np.isfinite(controls)):  # never fly a non-finite command: rotors at zero, counted
                    self.bad += 1
                    return None
                if msg.time_usec >= stamp:
                    return {"cmd_motor_speeds": list(np.clip(controls, 0.0, 1.0) * self.rotor_speed_max)}
                self.stale += 1

    q = rotorpy_quaternion(*args.attitude)
    hover = _compute_hover_rotor_speeds(quad_params["mass"], quad_params["k_eta"], quad_params["num_rotors"])
    p, q_rate, r = args.rates  # body FRD → RotorPy's FLU
    state = {"x": np.array([0.0, 0.0, args.altitude]), "v": np.zeros(3), "q": q, "w": np.array([p, -q_rate, -r]),
             "wind": np.zeros(3), "rotor_speeds": hover}
    integrator = INTEGRATORS[args.integrator]
    return CountingPX4Multirotor(quad_params, initial_state=state, aero=True, enable_ground=True,
                                 mavlink_url=f"tcpin:{args.host}:{args.port}", lockstep=True,
                                 integrator_kwargs=dict(integrator) if integrator else None)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sitl.rotorpy_plant", description=__doc__.splitlines()[0])
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=4560, help="TCP port to listen on, 0 = OS-chosen (default 4560)")
    p.add_argument("--dt", type=float, default=0.004, help="sim step, s (default 0.004)")
    p.add_argument("--duration", type=float, default=20.0, help="sim time to run, s (default 20)")
    p.add_argument("--attitude", type=float, nargs=3, default=[0.0, 0.0, 0.0], metavar=("ROLL", "PITCH", "YAW"),
                   help="initial attitude, rad (Euler ZYX, body FRD in NED)")
    p.add_argument("--rates", type=float, nargs=3, default=[0.0, 0.0, 0.0], metavar=("P", "Q", "R"),
                   help="initial body rates, rad/s (body FRD)")
    p.add_argument("--altitude", type=float, default=100.0, help="initial height above the ground, m")
    p.add_argument("--answer-timeout", type=float, default=ROTORPY_ANSWER_TIMEOUT,
                   help="wall s to wait for each answer before stepping with the rotors at zero (RotorPy: 0.01)")
    p.add_argument("--integrator", choices=tuple(INTEGRATORS), default="rk45",
                   help="ODE method: rk45 (RotorPy Multirotor's default) | radau (PX4Multirotor's own, slower)")
    p.add_argument("--give-up", type=float, default=5.0, help="wall s without any answer before exiting 1")
    return p


def _check(args: argparse.Namespace) -> None:
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        raise ValueError(f"--host {args.host!r}: loopback only (127.0.0.1)")
    checks = (("--port", args.port, 0, 65535), ("--dt", args.dt, 1e-4, 0.02), ("--duration", args.duration, 0.01, 3600),
              ("--altitude", args.altitude, 0.0, 1e4), ("--answer-timeout", args.answer_timeout, 1e-3, 10.0),
              ("--give-up", args.give_up, 0.1, 600.0))
    for name, v, lo, hi in checks:
        if not (math.isfinite(v) and lo <= v <= hi):
            raise ValueError(f"{name} {v:g}: out of range [{lo:g}, {hi:g}]")
    if not all(math.isfinite(a) and abs(a) <= math.pi for a in args.attitude):
        raise ValueError(f"--attitude {args.attitude}: each angle finite, |angle| <= pi rad")
    if not all(math.isfinite(w) and abs(w) <= 50.0 for w in args.rates):
        raise ValueError(f"--rates {args.rates}: each rate finite, |rate| <= 50 rad/s")


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        _check(args)
    except ValueError as exc:
        print(f"sitl.rotorpy_plant: {exc}", file=sys.stderr)
        return 2
    try:
        import rotorpy  # noqa: F401
    except ImportError:
        print("sitl.rotorpy_plant: RotorPy is not installed: pip install 'attctl[rotorpy]'", file=sys.stderr)
        return 2
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM):
        signal.signal(s, _stop)
    vehicle = None
    code = 0
    try:
        signal.alarm(int(CONNECT_TIMEOUT))  # bounds RotorPy's wait for the HEARTBEAT
        vehicle = build_vehicle(args)
        signal.alarm(0)
        vehicle.last_answer = time.monotonic()
        n = int(round(args.duration / args.dt))
        state = vehicle.initial_state
        zero = {"cmd_motor_speeds": np.zeros(vehicle.num_rotors)}
        for _ in range(n):
            state = vehicle.step(state, zero, args.dt)
    except _Stop as exc:
        print(f"sitl.rotorpy_plant: {exc} received, stopping", file=sys.stderr)
        code = 1 if vehicle is None else 0
    except TimeoutError as exc:
        print(f"sitl.rotorpy_plant: {exc}", file=sys.stderr)
        code = 1
    finally:
        signal.alarm(0)
    if vehicle is not None:
        print(f"sitl: exit t={vehicle.t:.3f}s steps={vehicle.steps} missed={vehicle.missed} stale={vehicle.stale} "
              f"bad={vehicle.bad}", file=sys.stderr, flush=True)
        vehicle.conn.close()
    return code


if __name__ == "__main__":
    sys.exit(main())
