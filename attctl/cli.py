"""`attctl` command line: the one place that knows both the daemon and the simulator.

Exit codes: 0 success, 2 usage or configuration error (the message names the
offending key or value), 1 runtime failure.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from attctl.config.schema import ConfigError, load_config, to_dict
from attctl.config.sections import AttctlConfig
from attctl.daemon.logs import FORMATS, LEVELS, setup_logging

#: Subcommands whose module parses its own arguments: name → (module, help).
DELEGATED = {
    "sitl": ("sitl.cli", "the plant emulator served over MAVLink/UDP (same as python -m sitl)"),
    "telemetry": ("attctl.telemetry.tool.cli", "subscribe to the Zenoh telemetry and print it"),
    "montecarlo": ("sitl.montecarlo.cli", "vectorised Monte Carlo robustness study"),
    "demo": ("attctl.demo.cli", "the main job: SITL + daemon in lockstep flying the paper's trajectories"),
    "bench": ("attctl.bench.cli", "performance figures"),
    "ros2": ("attctl.ros2.cli", "ROS 2 bridge node: telemetry as ROS 2 messages, setpoints/arming/modes/gains in"),
}


def _paper_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="attctl paper",
                                description="Offline reproduction of the paper's figures 2-6 and metrics.json.")
    p.add_argument("--out", default="paper-out", help="output directory (default: paper-out/)")
    p.add_argument("--dt", type=float, default=1e-3, help="control period and RK4 step, s (default 0.001)")
    p.add_argument("--duration", type=float, default=10.0, help="horizon, s (default 10)")
    p.add_argument("-c", "--config", help="controller config YAML (gains, airframe)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    p.add_argument("--no-plots", action="store_true", help="write metrics only")
    p.add_argument("--extended", action="store_true",
                   help="also fly attctl's own law(s) (metrics.json laws.<name>, 'extended', fig7_smoothness.png); "
                        "the paper's three laws are unchanged")
    return p


def cmd_paper(argv: Sequence[str]) -> int:
    args = _paper_parser().parse_args(argv)
    if not (1e-5 <= args.dt <= 0.05):
        raise ConfigError(f"--dt: {args.dt} out of range [1e-5, 0.05] s")
    if not (0.5 <= args.duration <= 600):
        raise ConfigError(f"--duration: {args.duration} out of range [0.5, 600] s")
    if args.duration < 2 * args.dt:
        raise ConfigError("--duration must cover at least two control periods")
    cfg = load_config(AttctlConfig, args.config, args.set)
    plots = not args.no_plots
    if plots:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print("attctl paper: matplotlib is needed for the figures: pip install 'attctl[plot]' "
                  "(or run with --no-plots)", file=sys.stderr)
            return 1
    from sitl.experiments import paper_command

    paper_command(cfg.controller.law_params(), cfg.airframe.model(), Path(args.out), args.dt, args.duration,
                  plots=plots, extended=args.extended)
    return 0


def instance_sets(n: int) -> list[str]:
    """The --set overrides that make this daemon vehicle instance n of several (PX4's port layout)."""
    if n == 0:
        return []
    return [f"links.sysid={n + 1}", f"links.sim=udpout:127.0.0.1:{4560 + n}", f"links.gcs_local_port={18570 + n}",
            f"links.offboard=udpout:127.0.0.1:{14540 + n}", f"links.offboard_local_port={14580 + n}"]


def _run_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="attctl run", description="The attctl controller daemon.")
    p.add_argument("-c", "--config", help="controller config YAML (default: embedded defaults)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set controller.k1=3")
    p.add_argument("--instance", type=int, default=0, metavar="N",
                   help="vehicle instance N (as PX4's -i): sysid N+1, sim port 4560+N, offboard ports "
                        "14540+N / 14580+N, GCS local port 18570+N; --set still overrides")
    p.add_argument("--tlog", help="record all MAVLink traffic to this .tlog file")
    p.add_argument("--ulog", metavar="FILE", help="ULog flight log of the whole run (same as --set record.ulog=FILE)")
    p.add_argument("--params", metavar="FILE",
                   help="parameter file (default: $XDG_STATE_HOME/attctl/params-<sysid>.yaml); same as "
                        "--set params.file=FILE")
    p.add_argument("--no-params", action="store_true",
                   help="no parameter storage: values set over MAVLink last until the daemon stops")
    p.add_argument("--duration", type=float, help="stop after this many wall-clock seconds")
    p.add_argument("--print-config", action="store_true", help="print the effective config as YAML and exit")
    p.add_argument("--check-config", action="store_true",
                   help="validate the configuration (and the files it names), print it and exit: 0 valid, 2 not")
    p.add_argument("--log-level", default="info", choices=LEVELS, help="log level (default info)")
    p.add_argument("--log-format", default="text", choices=FORMATS,
                   help="text: '[attctl HH:MM:SS] message' lines; json: one JSON object per line")
    return p


def _run_config(args: argparse.Namespace) -> AttctlConfig:
    """The daemon's configuration from the command line (ConfigError naming the problem)."""
    if not (0 <= args.instance <= 254):
        raise ConfigError(f"--instance: {args.instance} out of range [0, 254]")
    sets = instance_sets(args.instance) + list(args.set)
    if args.params:
        sets.append(f"params.file={args.params}")
    if args.ulog:
        sets.append(f"record.ulog={args.ulog}")
    if args.no_params:
        sets.append("params.store=false")
    cfg = load_config(AttctlConfig, args.config, sets)
    for fname in (args.tlog, cfg.record.tlog, cfg.record.state_file, cfg.record.ulog):
        if fname and not Path(fname).resolve().parent.is_dir():
            raise ConfigError(f"output directory of {fname} does not exist")
    return cfg


class _StopSignals:
    """SIGINT / SIGTERM: the first stops the daemon cleanly (also while it starts); a second one commands
    the rotors to zero (best effort) and exits at once (130)."""

    def __init__(self) -> None:
        self.count = 0
        self.daemon = None  # the attctl.daemon.service.Daemon, once built
        signal.signal(signal.SIGINT, self)
        signal.signal(signal.SIGTERM, self)

    def __call__(self, signum: int, _frame: object) -> None:
        self.count += 1
        d = self.daemon
        if self.count == 1:
            if d is not None:
                d.stop()
            return
        try:
            if d is not None and d.sim.link is not None:
                d.sim.send_controls(d.clock(), 0, (0.0, 0.0, 0.0, 0.0), False)
        finally:
            os._exit(130)


def _print_config(cfg: AttctlConfig) -> None:
    import yaml

    print(yaml.safe_dump(to_dict(cfg), sort_keys=False, allow_unicode=True), end="")


def cmd_run(argv: Sequence[str]) -> int:
    """`attctl run`: 0 on a clean stop, 2 for a config error or a port in use, 1 for a runtime failure."""
    from attctl.daemon.service import Daemon
    from attctl.mavlink.udp import LinkError

    args = _run_parser().parse_args(argv)
    setup_logging(args.log_level, args.log_format)
    signals = _StopSignals()
    cfg = _run_config(args)
    if args.print_config:
        _print_config(cfg)
        return 0
    daemon = signals.daemon = Daemon(cfg, tlog=args.tlog, max_wall=args.duration)
    if args.check_config:
        daemon.load_key()  # the signing key file must be usable too (ConfigError, exit 2)
        if daemon.params.store is not None:
            daemon.params.load_stored()  # the parameter file must parse too
        _print_config(cfg)
        print("attctl run: configuration OK", file=sys.stderr)
        return 0
    if signals.count:  # stopped while starting: nothing is open yet
        print("attctl run: stopped during start-up", file=sys.stderr)
        return 0
    try:
        daemon.open()
    except LinkError as exc:
        daemon.shutdown()
        print(f"attctl run: {exc}", file=sys.stderr)
        return 2
    except ConfigError:
        daemon.shutdown()
        raise
    return daemon.run()


def _top_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="attctl", description="MAVLink attitude-controller service (NFTBSC).")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.add_parser("run", help="the controller daemon (MAVLink service, fixed-rate loop)")
    sub.add_parser("paper", help="offline reproduction of the paper's figures 2-6 and metrics.json")
    for name, (_, help_) in DELEGATED.items():
        sub.add_parser(name, help=help_)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        _top_parser().print_help()
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    try:
        if cmd == "paper":
            return cmd_paper(rest)
        if cmd == "run":
            return cmd_run(rest)
        if cmd in DELEGATED:
            module = importlib.import_module(DELEGATED[cmd][0])
            return int(module.main(rest) or 0)
        _top_parser().print_usage(sys.stderr)
        print(f"attctl: unknown command {cmd!r}", file=sys.stderr)
        return 2
    except ConfigError as exc:
        print(f"attctl {cmd}: config error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `attctl ... | head`: the reader went away; stop quietly like Unix tools do
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
