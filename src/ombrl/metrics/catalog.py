"""The static metrics a scored model run has, named once: where each sits in a static_metrics.json result,
which way is better, and its unit in the paper's Table 1. The report's tables and correlations, the model
sweep's trial results and `ombrl select`'s model ranking all read them from here.

R2(L) and KS(L) are the rollouts' metrics at step L: R2(1) and KS(1) are not the one-step R2 and KS."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class StaticMetric:
    """One static metric of a model run."""

    name: str
    """What the tables and the CLI call it: "LR", "R2(10)"."""
    section: str
    """Its section of the result: "aggregate" (one step) or "long_horizon" (rollouts)."""
    key: str
    """Its key in that section."""
    step: int | None
    """Index of its rollout step in the long_horizon lists (step L is L - 1); None for one-step metrics."""
    sign: float
    """+1 where higher is better, -1 where lower is."""
    exponent: int | None = None
    """Table 1 prints it times 10^exponent (the paper's units); None: not a Table 1 column."""

    @property
    def path(self) -> tuple:
        """(section, key) or (section, key, step): where it sits in a static_metrics.json result."""
        return (self.section, self.key) if self.step is None else (self.section, self.key, self.step)

    def value(self, result: dict) -> float | None:
        """Its value in a static_metrics.json result; None when absent (a rollout shorter than its step)."""
        value = result.get(self.section, {}).get(self.key)
        if value is None:
            return None
        if self.step is not None:
            return float(value[self.step]) if len(value) > self.step else None
        return float(value)

    @property
    def column(self) -> str:
        """Its Table 1 head, unit and direction: "OR/1e-4↓"."""
        unit = f"/1e-{self.exponent}" if self.exponent else ""
        return f"{self.name}{unit}{'↑' if self.sign > 0 else '↓'}"

    @property
    def latex_column(self) -> str:
        """Its Table 1 head in LaTeX: "OR$/10^{-4}\\downarrow$"."""
        unit = f"/10^{{-{self.exponent}}}" if self.exponent else ""
        return f"{self.name}${unit}\\{'uparrow' if self.sign > 0 else 'downarrow'}$"

    def cell(self, result: dict) -> str:
        """Its Table 1 cell for a static_metrics.json result ("-" when absent)."""
        v = self.value(result)
        return "-" if v is None else f"{v * float(10 ** (self.exponent or 0)):.0f}"


STATIC_METRICS = (
    StaticMetric("LR", "aggregate", "LR", None, 1.0, 0), StaticMetric("OR", "aggregate", "OR", None, -1.0, 4),
    StaticMetric("R2", "aggregate", "R2", None, 1.0, 4), StaticMetric("KS", "aggregate", "KS", None, -1.0, 3),
    StaticMetric("R2(1)", "long_horizon", "R2", 0, 1.0), StaticMetric("KS(1)", "long_horizon", "KS", 0, -1.0),
    StaticMetric("R2(10)", "long_horizon", "R2", 9, 1.0, 4),
    StaticMetric("KS(10)", "long_horizon", "KS", 9, -1.0, 3))
"""Every static metric, in the order the report's correlations and `select --validate` list them."""
TABLE1 = tuple(m for m in STATIC_METRICS if m.exponent is not None)
"""The columns of the paper's Table 1, in its order."""
ROLLOUT = tuple(m for m in STATIC_METRICS if m.step is not None)
"""The rollout-step metrics a model sweep's trial records beside the one-step aggregate."""


MODEL_SELECTION = tuple(m for name in ("LR", "R2", "OR", "KS") for m in STATIC_METRICS if m.name == name)
"""The one-step metrics a model sweep's selection ranks its grid points by (mean rank; in this order)."""


def metric(name: str) -> StaticMetric:
    """The metric called `name` (KeyError when none is)."""
    return {m.name: m for m in STATIC_METRICS}[name]
