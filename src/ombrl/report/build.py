"""`ombrl report`: the report's outputs, built from run folders alone. `build_report` reads the runs
(`data.report_data`), draws the figures, and writes report.md (its table sections are `tables.SECTIONS`),
index.html, tables.tex and report.json; the renderers here only format what the data and the tables hold."""

from __future__ import annotations

import re
from dataclasses import asdict, replace
from pathlib import Path

from ombrl.metrics.catalog import STATIC_METRICS
from ombrl.report import render, tables
from ombrl.report.data import Figure, ReportData, model_label, relpath, report_data
from ombrl.runs.files import write_json


def draw_figures(data: ReportData) -> tuple[Figure, ...]:
    """Draw the correlation and learning-curve figures into `data.out`/figures and return them, followed by
    the per-model figures `ombrl evaluate` drew (linked where they are)."""
    from ombrl.report.figures import plot_correlations, plot_seed_curves  # matplotlib only when drawing

    fig_dir = data.out / "figures"
    fig_dir.mkdir(exist_ok=True)
    figs: dict[str, str] = {}  # keyed by caption: two runs of one label share one figure entry, as always
    if data.points:
        plot_correlations([(ds, {c.name: c.value(st) for c in STATIC_METRICS}, s)
                           for ds, st, s in data.points],
                          {c.name: c.sign for c in STATIC_METRICS}, fig_dir / "correlations.png")
        figs["Static metrics against the dynamic score (one point per model run)"] = (
            "figures/correlations.png")
    for r in data.reported:
        g, name = r.group, f"curve-{r.dataset}-{r.family}.png"
        plot_seed_curves([a.curve for a in g.runs], f"{r.family} on {r.dataset}: h={g.mopo['horizon']}, "
                         f"lambda={g.mopo['penalty']:g}, {len(g.runs)} seed(s)", fig_dir / name)
        figs[f"Learning curve, {r.family} on {r.dataset} (mean and min-max over seeds)"] = f"figures/{name}"
    for m in data.models:
        for f in ("per_dim_metrics.png", "pit_histograms.png", "long_horizon.png"):
            if (m.path / "figures" / f).is_file():
                figs[f"{model_label(m)} on {m.dataset}: {f[:-4].replace('_', ' ')}"] = relpath(
                    m.path / "figures" / f, data.out)
    return tuple(Figure(caption, path) for caption, path in figs.items())


def render_markdown(data: ReportData) -> str:
    """report.md."""
    out = data.out

    md = ["# ombrl report", "", f"Built by `ombrl report {data.root}` from {len(data.models)} model run(s) "
          f"and {len(data.agents)} agent run(s).", ""] + ([data.note, ""] if data.note else [])
    for section in tables.SECTIONS:
        md += section.markdown(data)
    md += ["## Figures", ""] + [f"![{f.caption}]({f.path})\n\n{f.caption}\n" for f in data.figures]
    runs = [(m.path, m.command) for m in data.models] + [(a.path, a.command) for a in data.agents]
    md += ["## Provenance", "", "Every number above links to its run folder; the command that made each:", ""]
    md += [f"- [{relpath(p, out)}]({relpath(p, out)}): "
           + (f"`{c}`" if c else "(made before runs recorded their command)") for p, c in runs]
    return "\n".join(md) + "\n"


def render_latex(data: ReportData) -> str:
    """tables.tex: Tables 1, 2 (without the run links) and 4."""
    tex = ["% Table 1", render.latex(tables.table1(data)), "% Table 2",
           render.latex(tables.table2(data).drop("runs")), "% Table 4", render.latex(tables.table4(data))]
    return "\n\n".join(tex) + "\n"


def render_json(data: ReportData) -> dict:
    """report.json (and `build_report`'s return value)."""
    def rel(path: Path) -> str:  # relative to the report, as its links are: the same however it was typed
        return relpath(path, data.out)

    return {"models": [{"path": rel(m.path), "dataset": m.dataset, "kind": m.kind, "config": m.config,
                        "static": m.static["aggregate"] if m.static else None} for m in data.models],
            "table2": [{"dataset": r.dataset, "model": r.family, "model_run": rel(r.group.model.path),
                        "best": list(r.scores.best), "last": list(r.scores.last),
                        "best_mean": r.scores.best_mean, "best_ci90": r.scores.best_ci90,
                        "best_t90": r.scores.best_t90, "best_others_mean": r.scores.best_others_mean,
                        "seeds": list(r.scores.seeds),
                        "last_mean": r.scores.last_mean, "last_t90": r.scores.last_t90,
                        "last_ci90": r.scores.last_ci90, "n_updates": r.n_updates,
                        "n_updates_per_seed": r.updates_per_seed, "rliable": {
                            "best_mean": r.best_mean.to_json(), "best_iqm": r.best_iqm.to_json(),
                            "last_mean": r.last_mean.to_json(), "last_iqm": r.last_iqm.to_json()},
                        "mopo": r.group.mopo, "runs": [rel(a.path) for a in r.group.runs]}
                       for r in data.reported],
            "improvements": [{"dataset": i.dataset, "x": i.x, "y": i.y, "best": i.best.to_json(),
                              "last": i.last.to_json()} for i in data.improvements],
            "correlations": data.correlations, "not_reported": [rel(a.path) for a in data.not_reported],
            "compute": list(data.compute), "diagnostics": list(data.diagnostics),
            "findings": [asdict(f) for f in data.findings]}


def render_html(markdown: str, out: Path) -> str:
    """index.html: the report's Markdown as one self-contained page, figures embedded."""
    # report.md says "nothing" with a lone "-", which CommonMark reads as an empty list item: escape it here
    # rather than change report.md
    return render.html_page(re.sub(r"(?m)^-$", r"\\-", markdown), out, "ombrl report")


def build_report(root: Path, out: Path, figures: bool = True, note: str = "") -> dict:
    """Write report.md, index.html, tables.tex, report.json (and figures/) into `out`; returns report.json's
    content. `note` (what made the runs, what was cut) goes under the title."""
    data = report_data(root, out, note)
    data.out.mkdir(parents=True, exist_ok=True)
    if figures:
        data = replace(data, figures=draw_figures(data))
    text = render_markdown(data)
    (data.out / "report.md").write_text(text)
    (data.out / "tables.tex").write_text(render_latex(data))
    (data.out / "index.html").write_text(render_html(text, data.out))
    result = render_json(data)
    write_json(data.out / "report.json", result)
    return result
