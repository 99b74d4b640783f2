"""`ombrl report`: the paper's tables, correlation study, findings and figures, built from run folders alone.

- `runs_index`: the run folders under a root as typed runs, grouped by configuration (shared with
  `ombrl select`, which imports it without the rest of the report);
- `data`: what the report says (`report_data` -> `ReportData`): selections, statistics, findings;
- `tables`: each table one function of the data returning a `render.Table`, and `SECTIONS`, report.md's
  table sections in order;
- `build`: the renderers (Markdown, LaTeX, JSON, HTML) and `build_report`, which writes them;
- `render`: tables and pages as Markdown, LaTeX and HTML; `static_table`: Table 1 of named runs (`ombrl
  evaluate`, `ombrl compare`); `figures`: the plots; `intervals`: rliable's intervals; `findings`: the
  paper's findings beside ours; `literature`: the published numbers, each typed once.

The face below is imported on first use, so that importing `runs_index` loads no renderer.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ombrl.report.build import build_report
    from ombrl.report.data import ReportData, report_data, table2_line
    from ombrl.report.render import Table
    from ombrl.report.runs_index import AgentRun, ModelRun, collect, dataset_label
    from ombrl.report.tables import SECTIONS, Section

_FACE = {"build_report": "build", "ReportData": "data", "report_data": "data", "table2_line": "data",
         "Table": "render", "SECTIONS": "tables", "Section": "tables", "collect": "runs_index",
         "ModelRun": "runs_index", "AgentRun": "runs_index", "dataset_label": "runs_index"}
__all__ = ["SECTIONS", "AgentRun", "ModelRun", "ReportData", "Section", "Table", "build_report", "collect",
           "dataset_label", "report_data", "table2_line"]


def __getattr__(name: str) -> object:
    if name not in _FACE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_FACE[name]}"), name)
