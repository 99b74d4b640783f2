"""Structure rules a refactor must keep: only the registry knows the model families."""

from __future__ import annotations

import ast
from pathlib import Path

from ombrl.models.registry import KINDS

SRC = Path(__file__).resolve().parents[1] / "src" / "ombrl"
REGISTRY = "models/registry.py"
# Where a family's name is data, not a branch: the paper's own tables, keyed by or naming its three
# families (Table 4's settings, its published results and the families its findings name). Only these
# assignments may name one, and each is checked to name registered families.
DATA_TABLES = {"experiments/presets.py": {"TABLE4"},
               "report/literature.py": {"PAPER_STATIC", "PAPER_DYNAMIC", "PAPER_ORDER",
                                             "PAPER_PIT_PILED", "PAPER_LONG_HORIZON", "PAPER_BEST"}}


def _docstring_nodes(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list):
            for stmt in body:  # docstrings, and the attribute docstrings after dataclass fields
                if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant):
                    ids.add(id(stmt.value))
    return ids


def _table_nodes(tree: ast.Module, tables: set[str]) -> set[int]:
    """The nodes of the module-level assignments to `tables`."""
    ids = set()
    for stmt in tree.body:
        if isinstance(stmt, ast.Assign):
            targets = stmt.targets
        elif isinstance(stmt, ast.AnnAssign):
            targets = [stmt.target]
        else:
            continue
        if any(isinstance(t, ast.Name) and t.id in tables for t in targets):
            ids.update(id(n) for n in ast.walk(stmt))
    return ids


def family_name_uses(path: Path, root: Path = SRC, tables: set[str] = frozenset()) -> list[str]:
    """`file:line` of every family-name string (dict keys included) that is neither a docstring, part of
    one of the data `tables` (module-level assignments), nor the config's default family."""
    tree = ast.parse(path.read_text())
    skip = _docstring_nodes(tree) | _table_nodes(tree, set(tables))
    for node in ast.walk(tree):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.target.id == "kind":
            skip.add(id(node.value))  # ModelConfig.kind's default: the registry's first family
    return [f"{path.relative_to(root)}:{n.lineno}: {n.value!r}" for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and n.value in KINDS and id(n) not in skip]


def test_no_module_outside_the_registry_names_a_family():
    found = [u for p in sorted(SRC.rglob("*.py")) if str(p.relative_to(SRC)) != REGISTRY
             for u in family_name_uses(p, tables=DATA_TABLES.get(str(p.relative_to(SRC)), set()))]
    assert not found, "family names outside the registry (ask models.registry instead):\n" + "\n".join(found)


def _families_named() -> dict[str, list[str]]:
    """Every family each data table names (its keys, or its values where it lists families)."""
    from ombrl.experiments import presets
    from ombrl.report import literature

    return {"TABLE4": [f for row in presets.TABLE4.values() for f in row],
            "PAPER_STATIC": [f for row in literature.PAPER_STATIC.values() for f in row],
            "PAPER_DYNAMIC": [f for row in literature.PAPER_DYNAMIC.values() for f in row],
            "PAPER_ORDER": list(literature.PAPER_ORDER),
            "PAPER_PIT_PILED": [literature.PAPER_PIT_PILED],
            "PAPER_LONG_HORIZON": list(literature.PAPER_LONG_HORIZON),
            "PAPER_BEST": [literature.PAPER_BEST]}


def test_the_data_tables_name_registered_families():
    named = _families_named()
    assert set(named) == set().union(*DATA_TABLES.values()), "check every exempted table here"
    wrong = {t: sorted(set(fams) - set(KINDS)) for t, fams in named.items() if set(fams) - set(KINDS)}
    assert not wrong, f"unregistered families in the paper's tables: {wrong}"


def test_the_rule_catches_a_branch_and_a_table_key(tmp_path):
    f = tmp_path / "probe.py"
    f.write_text('TABLE = {"ens": 1}\n\n\ndef f(kind):\n    """dmdn in a docstring is fine."""\n'
                 '    grid = {"dmdn": 1}\n    return kind == "dmdn"\n')
    assert family_name_uses(f, tmp_path, {"TABLE"}) == ["probe.py:6: 'dmdn'", "probe.py:7: 'dmdn'"]
    assert family_name_uses(f, tmp_path) == ["probe.py:1: 'ens'", "probe.py:6: 'dmdn'", "probe.py:7: 'dmdn'"]


def test_model_config_does_not_import_the_registry():
    tree = ast.parse((SRC / "models" / "config.py").read_text())
    imported = {a.name if isinstance(n, ast.Import) else n.module for n in ast.walk(tree)
                if isinstance(n, (ast.Import, ast.ImportFrom)) for a in getattr(n, "names", [])}
    assert not any("registry" in (m or "") or "nets" in (m or "") for m in imported)
