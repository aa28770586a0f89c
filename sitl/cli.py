"""`attctl sitl` / `python -m sitl`: the command line of the plant emulator (sitl.server).

Exit 0 on SIGINT/SIGTERM (counters printed), 2 on a config error (an unusable `signing.key_file`
included) or a port in use, 1 on a runtime failure; SIGUSR1 prints the counters.
"""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Sequence
from typing import Any

from attctl.config.schema import ConfigError
from attctl.mavlink.udp import LinkError
from sitl.config import SitlConfig, load_sitl_config
from sitl.px4_server import Px4SitlServer
from sitl.server import SitlServer


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="attctl sitl",
                                description="The quadrotor attitude plant served over MAVLink/UDP "
                                            "(lockstep or real time).")
    p.add_argument("-c", "--config", help="SITL config YAML (see configs/sitl.yaml)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set sim.speed=max")
    p.add_argument("--instance", type=int, default=0, metavar="N",
                   help="vehicle instance N (as PX4's -i): sysid N+1, UDP port 4560+N (pairs with "
                        "`attctl run --instance N`); --set still overrides")
    p.add_argument("--print-config", action="store_true", help="print the effective config as YAML and exit")
    return p


def _open_server(cfg: SitlConfig) -> SitlServer | Px4SitlServer | int:
    """The server (key read, port bound, truth record open), or exit code 2 after saying what is wrong.
    `sim.protocol: px4` serves PX4's simulator interface (sitl.px4_server), else our UDP protocol."""
    try:
        return Px4SitlServer(cfg) if cfg.sim.protocol == "px4" else SitlServer(cfg)
    except ConfigError as exc:  # e.g. an unusable signing.key_file
        print(f"attctl sitl: config error: {exc}", file=sys.stderr)
    except LinkError as exc:
        print(f"attctl sitl: {exc} (sim.host/sim.port; is another SITL running?)", file=sys.stderr)
    except OSError as exc:
        print(f"attctl sitl: cannot open {cfg.truth.file or 'the link'}: {exc}", file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    """`attctl sitl` / `python -m sitl`. Exit 0 on SIGINT/SIGTERM, 2 on config or port errors."""
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        if not (0 <= args.instance <= 254):
            raise ConfigError(f"--instance: {args.instance} out of range [0, 254]")
        inst = [f"sim.sysid={args.instance + 1}", f"sim.port={4560 + args.instance}"] if args.instance else []
        cfg = load_sitl_config(args.config, inst + list(args.set))
    except ConfigError as exc:
        print(f"attctl sitl: config error: {exc}", file=sys.stderr)
        return 2
    if args.print_config:
        import yaml

        from attctl.config.schema import to_dict

        print(yaml.safe_dump(to_dict(cfg), sort_keys=False), end="")
        return 0
    holder: dict[str, Any] = {"server": None, "stop": False, "usr1": False}

    def _stop(signum: int, _frame: Any) -> None:
        holder["stop"] = True
        if holder["server"] is not None:
            holder["server"].stop = True

    def _usr1(signum: int, _frame: Any) -> None:
        if holder["server"] is not None:
            holder["server"].house.request_counters()

    old = {s: signal.signal(s, h) for s, h in ((signal.SIGINT, _stop), (signal.SIGTERM, _stop),
                                                (signal.SIGUSR1, _usr1))}
    try:
        server = _open_server(cfg)
        if isinstance(server, int):
            return server
        holder["server"] = server
        server.stop = holder["stop"]
        return server.run()
    except Exception as exc:  # runtime failure: say what, exit 1
        print(f"attctl sitl: runtime error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


if __name__ == "__main__":
    sys.exit(main())
