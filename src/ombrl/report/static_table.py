"""Table 1 of named model runs in the paper's units (KS x 10^3, OR and R2 x 10^4, LR plain): terminal,
Markdown, LaTeX (`ombrl evaluate` and `ombrl compare`; the report's Table 1 shares its rows). The columns
are the metric catalog's, `ombrl.metrics.catalog.TABLE1`."""

from __future__ import annotations

from rich.console import Console
from rich.table import Table as RichTable

from ombrl.metrics.catalog import TABLE1
from ombrl.report import render


def table1_row(result: dict) -> list[str]:
    """One row of the paper's Table 1 for a static_metrics.json result."""
    return [m.cell(result) for m in TABLE1]


def _header() -> list[str]:
    return ["Model"] + [m.column for m in TABLE1]


def scored_targets(rows: dict[str, dict]) -> str:
    """A line saying which target the rows' one-step metrics score (they must all score the same one)."""
    kinds = {r.get("target", "model") for r in rows.values()}
    if len(kinds) > 1:
        from ombrl.errors import ConfigError

        raise ConfigError(f"these runs were scored on different targets ({', '.join(sorted(kinds))})",
                          "rerun `ombrl evaluate` on them with the same --target")
    kind = kinds.pop()
    what = {"next": "the next state s' and the reward (the paper's)",
            "delta": "the state change s' - s and the reward"}
    return f"One-step metrics score {what.get(kind, 'the model targets of an older evaluation')}."


def markdown_table(rows: dict[str, dict]) -> str:
    """Table 1 of named static_metrics.json results in Markdown, then the line saying what they score."""
    table = render.Table.of(_header(), ([name, *table1_row(r)] for name, r in rows.items()))
    return render.markdown(table) + "\n\n" + scored_targets(rows)


def latex_table(rows: dict[str, dict]) -> str:
    """Table 1 of named static_metrics.json results as a LaTeX tabular, under a comment saying what they
    score."""
    cols = ["Model", *(m.latex_column for m in TABLE1)]
    # the heads are LaTeX already, so only the run names are escaped (their underscores, as always)
    body = ([name.replace("_", "\\_"), *table1_row(r)] for name, r in rows.items())
    return "% " + scored_targets(rows) + "\n" + render.latex(render.Table.of(cols, body), escape=False)


def print_static_table(result: dict, console: Console | None = None) -> None:
    """Aggregate and per-dim metrics of one run on the terminal."""
    console = console or Console()
    scored = result.get("target_description",
                        "the model's own targets (scored before the target option existed)")
    t = RichTable(title=f"{result['model']} on {result['env']} validation ({result['n_val']} points), "
                        f"scoring {scored}")
    for h in _header():
        t.add_column(h, justify="right")
    t.add_row(result["model"], *table1_row(result))
    console.print(t)
    d = RichTable(title="per dimension")
    for h in ("dim", "LR", "OR/1e-4", "R2/1e-4", "KS/1e-3"):
        d.add_column(h, justify="right")
    pd = result["per_dim"]
    for j, name in enumerate(result["dims"]):
        d.add_row(name, f"{pd['LR'][j]:.3g}", f"{pd['OR'][j] * 1e4:.0f}", f"{pd['R2'][j] * 1e4:.0f}",
                  f"{pd['KS'][j] * 1e3:.0f}")
    console.print(d)
