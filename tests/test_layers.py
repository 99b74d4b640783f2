"""The package's layering: no module imports a layer above its own (envs -> data -> models -> metrics ->
agents -> behavior/mopo -> report -> experiments -> select -> cli), checked on every import statement, lazy
ones included. The report sits below the stage API and the protocol, which draw its figures and build it."""

from __future__ import annotations

import ast
from pathlib import Path

import ombrl

ROOT = Path(ombrl.__file__).parent
RANK = {"errors": 0, "atomic": 0, "progress": 0, "runs": 0, "nn": 0, "tblog": 0, "checkpoint": 0,
        "digest": 0, "pinning": 0,
        "envs": 1, "data": 2, "models": 3, "metrics": 4, "agents": 5, "evaluation": 5,
        "behavior": 6, "mopo": 6, "report": 7, "experiments": 8, "select": 9, "cli": 10}


def _layer(module: str) -> str:
    """'ombrl.models.nets' -> 'models'."""
    return module.split(".")[1]


def _imports(path: Path) -> list[str]:
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append(node.module)
        elif isinstance(node, ast.Import):
            out.extend(a.name for a in node.names)
    return [m for m in out if m.startswith("ombrl.")]


def test_every_module_has_a_layer():
    layers = {p.stem if p.parent == ROOT else p.relative_to(ROOT).parts[0] for p in ROOT.rglob("*.py")}
    assert layers - {"__init__"} <= set(RANK), f"give these a layer in RANK: {layers - set(RANK)}"


def test_no_module_imports_a_layer_above_it():
    wrong = []
    for path in ROOT.rglob("*.py"):
        rel = path.relative_to(ROOT)
        own = rel.parts[0] if len(rel.parts) > 1 else rel.stem
        if own == "__init__":
            continue
        for module in _imports(path):
            if RANK[_layer(module)] > RANK[own]:
                wrong.append(f"{rel} imports {module}")
    assert not wrong, "\n".join(wrong)


def test_the_layer_check_catches_an_upward_import(tmp_path):
    bad = tmp_path / "x.py"
    bad.write_text("def f():\n    from ombrl.report.figures import write_agent_figures\n")
    assert _imports(bad) == ["ombrl.report.figures"]
    assert RANK[_layer(_imports(bad)[0])] > RANK["agents"]


def test_select_reads_the_run_index_without_the_report_renderers():
    import subprocess
    import sys

    code = "import sys, ombrl.select; print(' '.join(m for m in sys.modules if m.startswith('ombrl.report')))"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = set(run.stdout.split())
    assert "ombrl.report.runs_index" in loaded
    assert not {"ombrl.report.render", "ombrl.report.build", "ombrl.report.tables"} & loaded, loaded
