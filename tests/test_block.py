"""The stable block's report (`ombrl.select.block`), checked on the committed study's runs: its Table 2
configurations are a paper-protocol block, and its h 50 agents, with seed 0 as the choosing seed and seeds 1
and 2 as the block's, a stable-experiment archive of known numbers."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from ombrl.runs import read_curve
from ombrl.select.block import (
    Block,
    BlockPlan,
    ConfigScores,
    SeedScores,
    block_report,
    chosen_labels,
    dynamic_findings,
    improvement_table,
    protocol_block,
    stable_blocks,
    targets,
    write_block_report,
)
from ombrl.select.estimators import DEFAULT_ESTIMATOR
from ombrl.select.validation import validate

REPO = Path(__file__).resolve().parents[1]
STUDY = REPO / "results" / "study" / "runs"
DATASET = "hopper-medium-n1000000-s0"


def _pessimistic(p: dict) -> float:
    r = [p["model_return"], *p["cross_model_returns"].values()]
    return float(np.mean(r) - np.std(r))


def test_the_paper_protocol_block_is_the_studys_table2_scored_by_final_and_offline_agents():
    block = protocol_block(STUDY, DATASET)
    assert block is not None and block.estimator == DEFAULT_ESTIMATOR
    got = {r.family: r for r in block.rows}
    assert list(got) == ["darmdn", "dmdn", "ens"]
    # the study's Table 2: its best agents; and the means of the last 5 evaluations its runs end with
    for fam, best, final in (("darmdn", 84.4, 40.1), ("dmdn", 68.6, 27.2), ("ens", 96.9, 55.2)):
        assert f"{np.mean(got[fam].column('best')):.1f}" == f"{best}"
        assert f"{np.mean(got[fam].column('final')):.1f}" == f"{final}"
    for row in block.rows:
        assert [s.seed for s in row.runs] == [0, 1, 2]
        for s in row.runs:
            curve = read_curve(s.path)
            scores = [p["normalized"] for p in curve]
            assert s.final == pytest.approx(np.mean(scores[-5:]), abs=1e-12)
            assert s.median == pytest.approx(np.median(scores), abs=1e-12) and s.last == scores[-1]
            top = int(np.argmax([_pessimistic(p) for p in curve]))  # by hand: mean - std over the models
            assert s.offline == pytest.approx(scores[top], abs=1e-12)
            assert s.offline_updates == curve[top]["updates"]
    # over the configuration's seeds, ENS's pick is `ombrl select`'s pick over the whole study
    study_pick = json.loads((REPO / "results" / "study" / "selection.json").read_text())
    assert got["ens"].pick[0] == pytest.approx(study_pick[DATASET]["checkpoints"]["pessimistic"]["pick_real"])
    assert protocol_block(STUDY, "hopper-random-n1000000-s0") is None


@pytest.fixture(scope="module")
def study_as_block(tmp_path_factory) -> Path:
    """A stable archive made of the study's h 50 agents and its finals."""
    archive = tmp_path_factory.mktemp("block") / "archive"
    shutil.copytree(STUDY / "hopper-medium" / "models", archive / "models")
    for run in (STUDY / "hopper-medium" / "agents").glob("*/horizon50*"):
        shutil.copytree(run, archive / "block" / f"{run.parent.name}-{run.name}")
    return archive


def test_the_block_chooses_reports_and_validates_as_its_parts_do(study_as_block, tmp_path):
    plan = BlockPlan(seeds=(1, 2), choose_seed=0)
    grid, block = stable_blocks(study_as_block, plan)
    assert len(grid) == 8 and all(len(r.runs) == 1 and r.runs[0].seed == 0 for r in grid)
    assert [r.family for r in block.rows] == ["darmdn", "dmdn", "ens"]
    for row in block.rows:
        assert [s.seed for s in row.runs] == [1, 2]
        # the row the block reports is the point its seeds ran: the study chose by seed 0's best agent
        fam_grid = [g for g in grid if g.family == row.family]
        assert max(fam_grid, key=lambda g: g.runs[0].best).label == row.label
    # the validation is `ombrl select --validate` over the block's seeds' runs alone
    alone = tmp_path / "alone"
    for row in block.rows:
        for s in row.runs:
            shutil.copytree(s.path, alone / s.path.name)
    want = validate(alone)[DATASET]["checkpoints"]
    got = {s.name: s.to_json() for s in block.validation[0]}
    assert want.keys() == got.keys()
    for name in want:
        for key in ("n", "spearman", "regret_at_1", "pick_real"):
            assert got[name][key] == pytest.approx(want[name][key]), (name, key)
    assert got["pessimistic"]["n"] == 6 * 20

    md, data = block_report(study_as_block, tmp_path, dataclasses.replace(plan, protocol=STUDY))
    for part in ("## Grid points (seed 0)", "## The stable block (seeds 1, 2)", "## The paper-protocol block",
                 "## P(X > Y)", "## Targets", "## Offline selection", "## The paper's dynamic finding"):
        assert part in md
    assert "(final agents)" in md and "- (it reports best agents only)" in md
    assert [b["name"] for b in data["blocks"]] == [block.name, "paper-protocol block (the study's Table 2)"]
    path = write_block_report(study_as_block, tmp_path, plan)
    assert path.read_text() == block_report(study_as_block, tmp_path, plan)[0]
    assert json.loads((tmp_path / "block.json").read_text())["seeds"] == [1, 2]


def test_the_targets_wait_for_every_family_and_seed(study_as_block):
    full = BlockPlan(seeds=(1, 2), choose_seed=0, families=("darmdn", "dmdn", "ens"))
    assert all(ok is not None for _, _, ok in targets(stable_blocks(study_as_block, full)[1]))
    more_seeds = dataclasses.replace(full, seeds=(1, 2, 3))
    block = stable_blocks(study_as_block, more_seeds)[1]
    assert "DARMDN seed(s) 3" in block.missing
    assert all(ok is None and "DARMDN seed(s) 3" in m for _, m, ok in targets(block))
    # the study's families are complete on seeds 1, 2 and below 80: no family yet to run can save that
    more_families = dataclasses.replace(full, families=("darmdn", "dmdn", "ens", "gp"))
    block = stable_blocks(study_as_block, more_families)[1]
    assert "GP (no block run)" in block.missing
    assert [ok for _, _, ok in targets(block)] == [None, False, None]
    assert all("GP (no block run)" in m for _, m, _ in targets(block))


def test_a_family_with_block_runs_of_several_points_reports_its_chosen_one(study_as_block):
    # every point ran on seed 0: as the experiment chooses, each family's is its best seed-0 final agent
    grid, block = stable_blocks(study_as_block, BlockPlan(seeds=(0,), choose_seed=0))
    for row in block.rows:
        assert row.runs[0].final == max(g.runs[0].final for g in grid if g.family == row.family)
    assert [r.family for r in block.rows] == ["darmdn", "dmdn", "ens"]
    assert "not its chosen point" in block.note


def test_no_block_yet_is_no_report(tmp_path):
    assert block_report(tmp_path, tmp_path, BlockPlan((3,), 0)) is None
    (tmp_path / "block").mkdir()
    assert write_block_report(tmp_path, tmp_path, BlockPlan((3,), 0)) is None
    assert not (tmp_path / "block.md").exists()


def _row(family: str, finals: list[float]) -> ConfigScores:
    runs = tuple(SeedScores(i, Path(f"{family}-s{i}"), f, 0, f, f, f, None, None, 100, None)
                 for i, f in enumerate(finals))
    return ConfigScores(family, "h 50", runs, None)


@pytest.mark.parametrize("finals, met", [
    ({"a": [91, 92, 95], "b": [80, 81, 85]}, [True, True, True]),
    ({"a": [85, 95, 100], "b": [80, 81, 84]}, [False, True, True]),  # a's seed std is 7.6
    ({"a": [91, 92, 95], "b": [70, 92, 75]}, [True, False, False]),  # b overlaps a: nothing settled
])
def test_the_targets_are_met_exactly_as_stated(finals, met):
    block = Block("b", DATASET, "hopper", tuple(_row(k, v) for k, v in finals.items()), None)
    assert [ok for _, _, ok in targets(block)] == met


@pytest.mark.parametrize("finals, met", [
    ({"a": [91, 92, 95], "b": [50]}, [True, None, None]),  # a meets the first whatever b's seeds do
    ({"a": [50, 60, 70], "b": [95]}, [None, False, None]),  # a misses the second whatever b's seeds do
    ({"a": [91, 92, 95], "b": [95]}, [True, None, None]),
])
def test_a_complete_family_decides_the_targets_it_can_alone(finals, met):
    rows = tuple(_row(k, v) for k, v in finals.items())
    block = Block("b", DATASET, "hopper", rows, None, missing=("B seed(s) 1, 2",), seeds=(0, 1, 2))
    assert [ok for _, _, ok in targets(block)] == met


def test_a_comparison_with_a_family_still_lacking_seeds_is_pending_not_settled():
    # ENS's third seed could still end below the others: its pairs read 0.00 [0.00, 0.00] on two seeds
    rows = (_row("darmdn", [30, 31, 29]), _row("dmdn", [20, 64, 19]), _row("ens", [96, 95]))
    block = Block("b", DATASET, "hopper", rows, None, missing=("ENS seed(s) 2",), seeds=(0, 1, 2))
    settled = {r[1]: r[4] for r in improvement_table([block]).rows}
    assert settled == {"DARMDN > DMDN": "no", "DARMDN > ENS": "pending (yes so far)",
                       "DMDN > ENS": "pending (yes so far)"}
    findings = dynamic_findings([block])
    assert [f.verdict for f in findings] == ["pending", "pending"]
    assert all("so far refuted, while it lacks ENS seed(s) 2" in f.why for f in findings)
    whole = Block("b", DATASET, "hopper", rows[:2] + (_row("ens", [96, 95, 97]),), None, seeds=(0, 1, 2))
    assert {r[4] for r in improvement_table([whole]).rows} == {"no", "yes"}
    assert [f.verdict for f in dynamic_findings([whole])] == ["refuted", "refuted"]


def test_a_short_family_says_what_its_remaining_seeds_need():
    rows = (_row("a", [91, 92, 95]), _row("b", [50]))
    block = Block("b", DATASET, "hopper", rows, None, missing=("B seed(s) 1, 2",), seeds=(0, 1, 2))
    every = targets(block)[1][1]
    assert "B needs 95.0 on its remaining seeds to reach 80" in every  # (3 * 80 - 50) / 2
    assert "A needs" not in every
    assert "B 50.0 (1 seed)" in every and "A 92.7 (std 2.1)" in every


def test_the_cli_ranks_by_selects_default_estimator():
    from ombrl.cli import Select

    default = {f.name: f.default for f in dataclasses.fields(Select)}["estimator"]
    assert default == DEFAULT_ESTIMATOR


def test_a_finished_grid_marks_its_chosen_point_before_any_block_seed_runs(study_as_block):
    # seed 7 ran nothing: the grid on seed 0 alone decides each family's point, by its final agent
    grid, block = stable_blocks(study_as_block, BlockPlan(seeds=(7,), choose_seed=0))
    assert block is None
    sizes = {f: sum(r.family == f for r in grid) for f in ("darmdn", "dmdn", "ens")}
    plan = BlockPlan(seeds=(7,), choose_seed=0, grid_sizes=tuple(sizes.items()))
    want = {(f, max((r for r in grid if r.family == f), key=lambda r: r.runs[0].final).label) for f in sizes}
    assert chosen_labels(grid, None, plan) == want
    # a family with a grid point still running has no point yet
    waiting = dataclasses.replace(plan, grid_sizes=tuple((f, n + (f == "dmdn")) for f, n in sizes.items()))
    assert {f for f, _ in chosen_labels(grid, None, waiting)} == {"darmdn", "ens"}
    # the point a block seed ran is the chosen one, whatever the grid says
    ran = stable_blocks(study_as_block, BlockPlan(seeds=(1, 2), choose_seed=0))[1]
    assert chosen_labels(grid, ran, plan) == {(r.family, r.label) for r in ran.rows}
    # each family's points are in order of their settings' values
    for f in sizes:
        labels = [r.label for r in grid if r.family == f]
        assert labels == sorted(labels, key=_by_values), labels


def _by_values(label: str) -> list:
    values = [w for part in label.split(", ") for w in part.split()[1:]]
    return [(0, float(v), "") if v.replace(".", "", 1).isdigit() else (1, 0.0, v) for v in values]
