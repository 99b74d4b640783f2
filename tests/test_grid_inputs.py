"""Grid files a user writes: any text, any structure either loads or is refused with a ConfigError (exit 2
with a message at the CLI), never a traceback."""

from __future__ import annotations

import json
import string

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ombrl.cli import main
from ombrl.errors import ConfigError
from ombrl.experiments.grids import agent_points, load_grid, model_points

SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])
scalars = st.one_of(st.none(), st.booleans(), st.integers(-5, 600), st.floats(allow_nan=True),
                    st.text(string.ascii_letters + "_-", max_size=8))
# keys drawn partly from real family and field names, so deep checks are reached, not only "unknown field"
keys = st.one_of(st.sampled_from(["darmdn", "dmdn", "ens", "hidden", "n_layers", "lr", "dropout", "horizon",
                                  "penalty", "heuristic", "order", "batch_norm", "n_members"]),
                 st.text(string.ascii_lowercase, min_size=1, max_size=6))


def _containers(inner):
    return st.one_of(st.lists(inner, max_size=3), st.dictionaries(keys, inner, max_size=3))


values = st.recursive(scalars, _containers, max_leaves=8)


@SETTINGS
@given(text=st.text(max_size=80), suffix=st.sampled_from([".json", ".yaml", ".yml"]))
def test_any_file_text_loads_or_is_refused(tmp_path, text, suffix):
    f = tmp_path / f"grid{suffix}"
    f.write_text(text)
    try:
        grid = load_grid(str(f), {})
    except ConfigError as e:
        assert e.message and e.hint
        return
    assert isinstance(grid, dict) and grid


@SETTINGS
@given(grid=st.dictionaries(keys, values, min_size=1, max_size=3))
def test_any_grid_structure_expands_or_is_refused(grid):
    for expand in (model_points, lambda g: agent_points(g, True), lambda g: agent_points(g, False)):
        try:
            expand(grid)
        except ConfigError as e:
            assert e.message


@pytest.mark.parametrize("text, line", [("darmdn: [\n", "line 2"),
                                        ('{"darmdn": {"hidden": [8,]}}', "line 1")])
def test_cli_names_the_line_of_a_malformed_grid(tmp_path, capsys, text, line):
    f = tmp_path / ("bad.yaml" if text.startswith("darmdn") else "bad.json")
    f.write_text(text)
    data = tmp_path / "d.hdf5"
    data.write_bytes(b"")  # the grid is read before the dataset
    with pytest.raises(SystemExit) as e:
        main(["sweep", "models", "--dataset", str(data), "--grid", str(f), "--out", str(tmp_path / "s")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "error:" in err and line in err and "Traceback" not in err


def test_wrong_value_types_are_named():
    with pytest.raises(ConfigError, match="hidden = 8.5 is not a valid hidden"):
        model_points({"darmdn": {"hidden": [8.5]}})
    with pytest.raises(ConfigError, match="point {'hidden': -3}"):
        model_points({"darmdn": {"hidden": [-3]}})
    with pytest.raises(ConfigError, match="horizon = True"):
        agent_points({"horizon": [True]}, False)
    assert json.dumps(agent_points({"heuristic": ["esd"], "penalty": [1, 0.5]}, True))


def test_fields_the_sweep_sets_and_values_that_name_one_point_twice_are_refused():
    with pytest.raises(ConfigError, match="kind cannot be a grid field") as e:
        model_points({"darmdn": {"kind": ["dmdn"]}})
    assert "the grid's key" in e.value.hint
    with pytest.raises(ConfigError, match="seed cannot be a grid field"):
        agent_points({"seed": [1, 2]}, False)  # every point would run on the sweep's seeds anyway
    for name, values in (("hidden", [100, 100]), ("lr", [1.0, 1]), ("lr", [1.2345671e-4, 1.2345674e-4])):
        with pytest.raises(ConfigError, match="twice"):  # the last two: values a point's name spells alike
            model_points({"darmdn": {name: values}})
    assert len(model_points({"darmdn": {"lr": [1e-3, 3e-4]}})) == 2


def test_the_registrys_grids_and_demo_models_are_valid():
    """Each family's grids (every scale) expand to valid points, a derived family has none of its own, and
    every demo model resolves."""
    from ombrl.models import ModelConfig
    from ombrl.models.registry import FAMILIES, model_grid, resolve_config

    scales = {s for f in FAMILIES.values() for s in f.grids}
    assert "paper" in scales
    for scale in scales:
        grid = model_grid(scale)
        assert {fam for fam, _ in model_points(grid)} == set(grid)
    for f in FAMILIES.values():
        assert not (f.derived_from and f.grids), f"{f.name}: a derived family's architecture is its source's"
        resolve_config(ModelConfig(kind=f.name, **f.demo))
