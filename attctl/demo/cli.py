"""`attctl demo` command line: arguments, checks before anything starts, the run, the outputs."""

from __future__ import annotations

import argparse
import contextlib
import errno
import importlib.util
import json
import math
import os
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

from attctl.config.schema import ConfigError, load_config
from attctl.config.sections import AIRFRAME_PRESETS, AttctlConfig
from attctl.core.registry import LAW_NAMES
from attctl.demo.orchestration import ROTORPY_DT, DemoError, Interrupted, SignalGate, fly
from attctl.demo.report import metrics_document, plot_flights, summary_table

#: `--plant` values: attctl's own SITL, or RotorPy's PX4Multirotor (sitl/rotorpy_plant.py).
PLANTS = ("attctl", "rotorpy")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="attctl demo",
        description="The main job: starts `attctl sitl` and `attctl run` on free loopback ports, flies the paper's "
                    "trajectories (mode TRAJECTORY) over MAVLink, shows live progress, writes plots and "
                    "metrics.json.")
    p.add_argument("--duration", type=float, default=20.0, help="sim time to fly per law, s (default 20)")
    p.add_argument("--law", default="nftbsc", choices=(*LAW_NAMES, "all"),
                   help="control law, or 'all' for the three one after another (default nftbsc)")
    p.add_argument("--realtime", action="store_true",
                   help="SITL in real time and the daemon on its own fixed-rate clock (default: lockstep, "
                        "as fast as possible)")
    p.add_argument("--out", default="demo-out", help="output directory (default demo-out/)")
    p.add_argument("--vehicles", type=int, default=1, help="SITL + daemon pairs flying at once, sysid 1..N")
    p.add_argument("--telemetry", action="store_true",
                   help="Zenoh telemetry on (vehicle 1 listens on tcp/127.0.0.1:7447, the others connect to it)")
    p.add_argument("--gcs", metavar="URL",
                   help="point vehicle 1's GCS link here, e.g. udpout:127.0.0.1:14550 to watch the demo in "
                        "QGroundControl (default: a free port nobody listens on)")
    p.add_argument("--airframe", choices=tuple(a for a in AIRFRAME_PRESETS if a != "custom"),
                   help="airframe preset for the daemons and the SITL alike (airframe.preset; default paper_plus, "
                        "or the config's)")
    p.add_argument("--rotor-failure", type=int, metavar="N",
                   help="rotor N (1-based, the airframe's output order) fails from the start: the SITL stops it "
                        "(faults.rotor) and the daemons' allocation leaves it out (controller.failed_rotors)")
    p.add_argument("-c", "--config", help="controller config YAML for the daemons (gains, airframe)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a daemon config key, e.g. --set controller.k1=3")
    p.add_argument("--sitl-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a SITL config key, e.g. --sitl-set faults.noise.angle_std=[0.01,0.01,0.01]")
    p.add_argument("--plant", choices=PLANTS, default="attctl",
                   help="the vehicle: attctl (attctl sitl, the paper's model; default) | rotorpy (RotorPy's "
                        "PX4Multirotor Hummingbird over PX4's simulator interface, aerodynamics and motor lag on; "
                        "pip install 'attctl[rotorpy]')")
    p.add_argument("--no-plots", action="store_true", help="write metrics.json only")
    return p


def _check_args(args: argparse.Namespace) -> AttctlConfig:
    if not (0.5 <= args.duration <= 600.0) or not math.isfinite(args.duration):
        raise ConfigError(f"--duration: {args.duration:g} out of range [0.5, 600] s")
    if not (1 <= args.vehicles <= 16):
        raise ConfigError(f"--vehicles: {args.vehicles} out of range [1, 16]")
    if args.gcs:
        from attctl.mavlink.udp import parse_connection

        try:
            ep = parse_connection(args.gcs)
        except ValueError as exc:
            raise ConfigError(f"--gcs: {exc}") from exc
        if ep.host not in ("127.0.0.1", "localhost", "::1"):
            raise ConfigError(f"--gcs: {args.gcs!r}: the demo talks to loopback only (127.0.0.1)")
    _plant_args(args)
    if args.airframe:  # one airframe for both sides: before the user's own --set / --sitl-set
        args.set = [f"airframe.preset={args.airframe}", *args.set]
        args.sitl_set = [f"airframe.preset={args.airframe}", *args.sitl_set]
    if args.rotor_failure is not None:
        n = args.rotor_failure
        args.set = [*args.set, f"controller.failed_rotors=[{n}]"]
        args.sitl_set = [*args.sitl_set, f"faults.rotor.index={n}", "faults.rotor.efficiency=0"]
    # The daemon's config as the demo will run it: errors here name the key, before anything starts.
    sim = ["links.sim=tcp:127.0.0.1:4560"] if args.plant == "rotorpy" else []  # the link kind the daemon gets
    cfg = load_config(AttctlConfig, args.config, ["mode=TRAJECTORY", *sim, *args.set])
    if args.sitl_set:
        for item in args.sitl_set:
            if "=" not in item:
                raise ConfigError(f"--sitl-set {item!r}: expected KEY=VALUE")
    return cfg


def _plant_args(args: argparse.Namespace) -> None:
    """The daemon's settings the plant asks for, before the user's own --set: a rigid body (`--plant rotorpy`, or
    `--sitl-set plant.model=rigid_body`) flies `controller.kinematics: euler` (its p, q, r are body rates; `auto`
    would resolve to paper over our SITL's UDP link); RotorPy's airframe is `rotorpy_hummingbird` (its rotor order)."""
    if args.plant != "rotorpy":
        if any(item.replace(" ", "") == "plant.model=rigid_body" for item in args.sitl_set):
            args.set = ["controller.kinematics=euler", *args.set]
        return
    for flag, given in (("--realtime", args.realtime), ("--vehicles", args.vehicles != 1),
                        ("--airframe", args.airframe), ("--rotor-failure", args.rotor_failure is not None),
                        ("--sitl-set", args.sitl_set)):
        if given:
            raise ConfigError(f"{flag}: not with --plant rotorpy (one RotorPy Hummingbird in lockstep)")
    if importlib.util.find_spec("rotorpy") is None:
        raise ConfigError("--plant rotorpy: RotorPy is not installed: pip install 'attctl[rotorpy]'")
    args.set = ["airframe.preset=rotorpy_hummingbird", *args.set]


@contextlib.contextmanager
def _own_out_dir(out: Path) -> Iterator[bool]:
    """An exclusive lock on the output directory while this demo writes there (False: another demo has it).

    Demos writing to different directories run side by side; two into one would mix their records."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield True
        return
    fd = os.open(out, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                yield False
                return
            # a file system without locks: go on without one
        yield True
    finally:
        os.close(fd)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    cfg = _check_args(args)  # ConfigError → exit 2 (attctl.cli)
    args.rate_hz = 1.0 / ROTORPY_DT if args.plant == "rotorpy" else cfg.controller.rate_hz  # the tick's rate
    plots = not args.no_plots
    if plots:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print("attctl demo: matplotlib is needed for the plots: pip install 'attctl[plot]' "
                  "(or run with --no-plots)", file=sys.stderr)
            return 1
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"attctl demo: cannot create --out {out}: {exc}", file=sys.stderr)
        return 1
    with _own_out_dir(out) as owned:
        if not owned:
            print(f"attctl demo: another attctl demo is writing to {out}; give this one another --out",
                  file=sys.stderr)
            return 1
        return _run(args, cfg, out, plots)


def _plant_doc(args: argparse.Namespace, cfg: AttctlConfig) -> dict:
    """metrics.json's "plant": which vehicle flew, and the kinematics the daemon's laws used."""
    if args.plant == "rotorpy":
        return {"name": "rotorpy", "model": "RotorPy 3.0.0 PX4Multirotor, AscTec Hummingbird, aerodynamics and motor "
                                            "lag on", "link": "PX4 simulator interface (tcp)", "dt": ROTORPY_DT,
                "kinematics": cfg.kinematics()}
    model = next((i.split("=", 1)[1].strip() for i in args.sitl_set[::-1] if i.startswith("plant.model=")), "paper")
    return {"name": "attctl", "model": model, "link": "attctl UDP", "dt": 1.0 / args.rate_hz,
            "kinematics": cfg.kinematics()}


def _run(args: argparse.Namespace, cfg: AttctlConfig, out: Path, plots: bool) -> int:
    laws = list(LAW_NAMES) if args.law == "all" else [args.law]
    per_sim_s = 1.0 if args.realtime else 10.0  # generous wall seconds per sim second (lockstep is faster)
    wall_limit = 60.0 + args.duration * per_sim_s * max(1.0, args.vehicles / 2)
    t_start = time.monotonic()
    with SignalGate.installed():
        try:
            flights = [fly(args, law, out, wall_limit) for law in laws]
        except Interrupted as exc:
            print(f"\nattctl demo: interrupted ({exc}): SITL and daemon stopped", file=sys.stderr)
            return 130
        except DemoError as exc:
            print(f"\nattctl demo: {exc}", file=sys.stderr)
            return exc.code
    wall_total = time.monotonic() - t_start

    doc = metrics_document(flights, 1.0 / args.rate_hz, args.duration, args.realtime)
    doc["airframe"] = {"preset": cfg.airframe.preset, "rotors": cfg.airframe.geometry().n,
                       "failed_rotors": sorted(set(cfg.controller.failed_rotors))}
    doc["plant"] = _plant_doc(args, cfg)
    doc["wall_s"] = wall_total
    (out / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
    files = [out / "metrics.json"]
    if plots:
        files += plot_flights(flights, out, cfg.airframe.rotor_speed_max)
    print(summary_table(doc))
    print("wrote " + ", ".join(str(f) for f in files) + f" (state records and logs in {out})")
    ulogs = sorted(out.glob("flight_*.ulg"))
    if ulogs:  # the flights' ULogs, beside their CSVs (docs/logs.md: Flight Review, PlotJuggler, Foxglove)
        print("flight logs (ULog): " + ", ".join(str(f) for f in ulogs))
    return 0
