"""Moved to `sitl.montecarlo.config`. This alias stays only while sitl/bench.py (being moved to
attctl/bench/ concurrently) still imports `sitl.mc_config`; delete it once nothing does."""

from sitl.montecarlo.config import DRAW_SPECS, VECTOR_DRAWS, MonteCarloConfig

__all__ = ["DRAW_SPECS", "VECTOR_DRAWS", "MonteCarloConfig"]
