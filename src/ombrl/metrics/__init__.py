"""Static evaluation of dynamics models: pure array metrics."""

from ombrl.metrics.long_horizon import long_horizon_metrics
from ombrl.metrics.static import P_MIN, ks_per_dim, r2_per_dim, static_metrics

__all__ = ["P_MIN", "static_metrics", "ks_per_dim", "r2_per_dim", "long_horizon_metrics"]
