"""Vectorised Monte Carlo robustness study of CBSC / SFTBSC / NFTBSC (`attctl montecarlo`).

N closed-loop runs per law on the paper model (sitl/plant.py, eqs. 1–3, 8) along
the section IV references, each with its own draw of the paper's "future work"
uncertainties (configs/montecarlo.yaml): true inertia and drag (the law keeps the
nominal model), Jr, Ω_r, the initial state, sensor noise, an output delay of whole
control periods, the control period (a discrete set), a first-order rotor lag and
the rotor-speed limits of the allocation (eq. (4) on the paper's '+' airframe, the default
`airframe.preset` paper_plus; PX4's sequential desaturation on the N-rotor geometry of any other
preset). One numpy array holds a batch of runs; there is no Python loop over runs.

    config.py      the study's strict YAML configuration (MonteCarloConfig, Dist, DRAW_SPECS)
    draws.py       the draws of each batch (seeded by batch and parameter), counter-based noise
    simulation.py  the batched closed loop over its stages; `simulate`
    control_stages.py    the controller side: sensor noise, the law, the delay line
    actuation_stages.py  eq. (4) allocation, rotor lag (paper_plus; compiled kernels with numba)
    general_actuation.py PX4's allocation and the n-rotor lag for the other airframes (numpy)
    plant_stages.py      the true plant, its divergence guard, the metrics
    study.py       run_task, the local engine (work units, process pool), assemble, Study, the progress bar
    report.py      results.npz / .csv, summary.json / .md, plots
    cli.py         `attctl montecarlo` (also `python -m sitl.montecarlo`)

Reproducibility: batch b draws every parameter from its own stream
`SeedSequence(seed, spawn_key=(b, j))`; every law sees the same draws (a paired
comparison); a batch equals its runs done one at a time, bit for bit, so results do
not depend on --workers nor on where a batch runs (see study.py for distributed
engines).

The names below are the package's API (tests, benchmarks, scripts).
"""

from sitl.montecarlo.cli import load_study_config, main
from sitl.montecarlo.config import DEFAULT_CONFIG, DRAW_SPECS, VECTOR_DRAWS, Dist, MonteCarloConfig
from sitl.montecarlo.draws import CounterNoise, Draws, batch_rng, draw_all, draw_batch, n_batches
from sitl.montecarlo.report import plot_study, summarise, summary_markdown, write_results
from sitl.montecarlo.simulation import RUN_METRICS, judge, simulate, simulate_group, work_units
from sitl.montecarlo.study import (
    Study,
    StudyProgress,
    assemble,
    assemble_runs,
    plan_units,
    run_runs,
    run_study,
    run_task,
)

__all__ = [
    "DEFAULT_CONFIG", "DRAW_SPECS", "RUN_METRICS", "VECTOR_DRAWS", "CounterNoise", "Dist", "Draws",
    "MonteCarloConfig", "Study", "StudyProgress", "assemble", "assemble_runs", "batch_rng", "draw_all",
    "draw_batch", "judge", "load_study_config", "main", "n_batches", "plan_units", "plot_study", "run_runs",
    "run_study", "run_task", "simulate", "simulate_group", "summarise", "summary_markdown", "work_units",
    "write_results",
]
