"""`attctl` command line: the one place that knows both the daemon and the simulator.

Exit codes: 0 success, 2 usage or configuration error (the message names the
offending key or value), 1 runtime failure.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from attctl.config import AttctlConfig, ConfigError, load_config

#: Subcommands whose module parses its own arguments: name → (module, help).
DELEGATED = {
    "run": ("attctl.service", "the controller daemon (MAVLink service, fixed-rate loop)"),
    "sitl": ("sitl.server", "the plant emulator served over MAVLink/UDP (same as python -m sitl)"),
    "telemetry": ("attctl.telemetry", "subscribe to the Zenoh telemetry and print it"),
    "montecarlo": ("sitl.montecarlo.cli", "vectorised Monte Carlo robustness study"),
    "demo": ("attctl.demo", "the main job: SITL + daemon in lockstep flying the paper's trajectories"),
    "bench": ("sitl.bench", "performance figures"),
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
                  plots=plots)
    return 0


def _top_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="attctl", description="MAVLink attitude-controller service (NFTBSC).")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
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
