"""Structure rules a refactor must keep: only the registry knows the model families."""

from __future__ import annotations

import ast
from pathlib import Path

from ombrl.models.registry import KINDS

SRC = Path(__file__).resolve().parents[1] / "src" / "ombrl"
# Where a family's name is data, not a branch: the registry itself, the paper's Table 4 presets, its
# published results (literature.py) and its findings (claims about its three named families).
ALLOWED_FILES = {"models/registry.py", "experiments/presets.py", "experiments/literature.py",
                 "experiments/findings.py"}


def _docstring_nodes(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list):
            for stmt in body:  # docstrings, and the attribute docstrings after dataclass fields
                if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant):
                    ids.add(id(stmt.value))
    return ids


def family_name_uses(path: Path) -> list[str]:
    """`file:line` of every family-name string that is neither a docstring, a dict key of a data table (a
    grid keyed by family), nor the config's default family."""
    tree = ast.parse(path.read_text())
    skip = _docstring_nodes(tree)
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            skip.update(id(k) for k in node.keys if k is not None)
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.target.id == "kind":
            skip.add(id(node.value))  # ModelConfig.kind's default: the registry's first family
    return [f"{path.relative_to(SRC)}:{n.lineno}: {n.value!r}" for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and n.value in KINDS and id(n) not in skip]


def test_no_module_outside_the_registry_names_a_family():
    found = [u for p in sorted(SRC.rglob("*.py")) if str(p.relative_to(SRC)) not in ALLOWED_FILES
             for u in family_name_uses(p)]
    assert not found, "family names outside the registry (ask models.registry instead):\n" + "\n".join(found)


def test_the_rule_catches_a_branch(tmp_path):
    f = SRC / "_probe_structure.py"
    try:
        f.write_text('def f(kind):\n    """dmdn in a docstring is fine."""\n    grid = {"dmdn": 1}\n'
                     '    return kind == "dmdn"\n')
        assert family_name_uses(f) == ["_probe_structure.py:4: 'dmdn'"]
    finally:
        f.unlink()


def test_model_config_does_not_import_the_registry():
    tree = ast.parse((SRC / "models" / "config.py").read_text())
    imported = {a.name if isinstance(n, ast.Import) else n.module for n in ast.walk(tree)
                if isinstance(n, (ast.Import, ast.ImportFrom)) for a in getattr(n, "names", [])}
    assert not any("registry" in (m or "") or "nets" in (m or "") for m in imported)
