"""`attctl montecarlo`: arguments, the study's configuration, the run and its outputs."""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from attctl.config.schema import ConfigError, build, merge, parse_set, read_yaml
from attctl.core.registry import LAW_NAMES
from sitl.montecarlo.config import DEFAULT_CONFIG, MonteCarloConfig
from sitl.montecarlo.dask_engine import DaskEngineError, dask_available
from sitl.montecarlo.general_actuation import general_note
from sitl.montecarlo.report import plot_study, summarise, summary_markdown, write_results
from sitl.montecarlo.study import run_study


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="attctl montecarlo",
                                description="Vectorised Monte Carlo robustness study of the three laws "
                                            "(paired: the same draws for every law).")
    p.add_argument("--runs", type=int, help="runs per law (default: config, 1000)")
    p.add_argument("--laws", help="comma-separated laws (default: cbsc,sftbsc,nftbsc)")
    p.add_argument("--seed", type=int, help="root seed (default: config)")
    p.add_argument("--out", default="montecarlo-out", help="output directory (default: montecarlo-out/)")
    p.add_argument("--workers", type=int, default=min(os.cpu_count() or 1, 8),
                   help="worker processes of the local pool or local Dask cluster (default: the CPU count, at most 8)")
    p.add_argument("--engine", choices=("local", "dask"),
                   help="local: the embedded process pool (default); dask: a Dask cluster (the one at --scheduler, "
                        "else a local one of --workers processes); needs pip install 'attctl[dask]'")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run the batches as Dask tasks on the scheduler at this address (implies --engine dask)")
    p.add_argument("--duration", type=float, help="horizon, s (default: config, 10)")
    p.add_argument("--batch-size", type=int, help="runs per batch (default: config, 2500)")
    p.add_argument("-c", "--config", help=f"study config YAML (default: embedded = {DEFAULT_CONFIG.name})")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--progress", choices=("auto", "on", "off"), default="auto",
                   help="progress bar on stderr (auto: for studies of more than ~20 s)")
    return p


def _engine(args: argparse.Namespace) -> str:
    """'local' or 'dask' from --engine / --scheduler (ConfigError for a malformed address or a missing extra)."""
    engine = args.engine or ("dask" if args.scheduler else "local")
    if args.scheduler is not None:
        if engine != "dask":
            raise ConfigError("--scheduler: needs --engine dask (or no --engine)")
        m = re.fullmatch(r"(tcp|tls)://(\[[0-9a-fA-F:]+\]|[^:/\s]+):(\d{1,5})", args.scheduler)
        if m is None or not 0 < int(m.group(3)) < 65536:
            raise ConfigError(f"--scheduler: {args.scheduler!r} is not an address like tcp://127.0.0.1:8786")
    if engine == "dask" and not dask_available():
        raise ConfigError("--engine dask / --scheduler: dask and distributed are not installed "
                          "(pip install 'attctl[dask]')")
    return engine


def load_study_config(args: argparse.Namespace) -> MonteCarloConfig:
    """Config file (or the embedded defaults) + --set + the explicit flags, strictly validated."""
    data = read_yaml(args.config) if args.config else {}
    data = merge(data, parse_set(args.set))
    if args.runs is not None:
        if args.runs < 1:
            raise ConfigError(f"--runs: must be >= 1, got {args.runs}")
        data["runs"] = args.runs
    if args.laws is not None:
        laws = [s.strip().lower() for s in args.laws.split(",") if s.strip()]
        bad = [s for s in laws if s not in LAW_NAMES]
        if bad or not laws:
            raise ConfigError(f"--laws: unknown law {', '.join(map(repr, bad)) or '(none)'}; "
                              f"choose from {', '.join(LAW_NAMES)}")
        data["laws"] = laws
    if args.seed is not None:
        if args.seed < 0:
            raise ConfigError(f"--seed: must be >= 0, got {args.seed}")
        data["seed"] = args.seed
    if args.duration is not None:
        data["duration"] = args.duration
    if args.batch_size is not None:
        data["batch_size"] = args.batch_size
    cfg = build(MonteCarloConfig, data)
    if cfg.allocation == "ideal" and cfg.draws.rotor_lag_tau.support()[1] > 0:
        raise ConfigError("draws.rotor_lag_tau: rotor lag needs allocation: eq4 (rotor speeds)")
    return cfg


def _announce(cfg: MonteCarloConfig) -> None:
    """The study's start on stderr: which allocation runs when it is not the compiled paper_plus one."""
    note = general_note(cfg)
    if note is not None:
        print(f"attctl montecarlo: {note}", file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    """`attctl montecarlo`: 0 on success, 2 on bad arguments or config, 1 on a runtime failure."""
    try:
        args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        if not 1 <= args.workers <= 64:
            raise ConfigError(f"--workers: {args.workers} out of range [1, 64]")
        engine = _engine(args)
        cfg = load_study_config(args)
    except ConfigError as exc:
        print(f"attctl montecarlo: config error: {exc}", file=sys.stderr)
        return 2
    plots = not args.no_plots
    if plots:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            plots = False
            print("attctl montecarlo: matplotlib not installed, skipping the figures "
                  "(pip install 'attctl[plot]' or pip install matplotlib)", file=sys.stderr)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"attctl montecarlo: --out {out}: {exc}", file=sys.stderr)
        return 2
    work = cfg.runs * len(cfg.laws) * cfg.duration / min(cfg.draws.control_period.support_values())
    show = args.progress == "on" or (args.progress == "auto" and work > 2e7)
    _announce(cfg)
    try:
        if engine == "dask":
            from sitl.montecarlo.dask_engine import run_study_dask

            study = run_study_dask(cfg, args.scheduler, args.workers, progress=show)
        else:
            study = run_study(cfg, args.workers, progress=show)
    except KeyboardInterrupt:
        raise
    except DaskEngineError as exc:
        print(f"attctl montecarlo: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:  # a runtime failure: say what, exit 1
        print(f"attctl montecarlo: failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    files = write_results(study, out)
    doc = summarise(study)
    (out / "summary.json").write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    md = summary_markdown(doc)
    (out / "summary.md").write_text(md)
    files += [out / "summary.json", out / "summary.md"]
    if plots:
        files += plot_study(study, doc, out)
    print(md)
    print(f"{cfg.runs} runs × {len(cfg.laws)} laws in {study.wall_s:.1f} s wall "
          f"({cfg.runs * len(cfg.laws) / study.wall_s:.0f} runs/s, {study.workers} worker(s), {engine} engine)")
    print("wrote " + ", ".join(str(f) for f in files))
    return 0

