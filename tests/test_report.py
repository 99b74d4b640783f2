"""`ombrl report` on fixture run folders in the real layouts: joins, the interval formulas, the rank
correlation on a known case, Table 2's selection, the outputs and their renderers, and the CLI."""

from __future__ import annotations

import base64
import json
import math
import os
import re
import shlex
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from ombrl.cli import main
from ombrl.errors import DatasetError
from ombrl.report import render
from ombrl.report.build import build_report
from ombrl.report.data import gaussian_ci90, t_ci90, table2_line
from ombrl.report.render import Link, Table
from ombrl.runs import claim_run, write_json

DATASET = "/data/hopper-medium-n1000-s0.hdf5"


def _model(root, name, kind, lr_metric, ks, dataset=DATASET, env="hopper"):
    run = root / name
    cfg = {"kind": kind, "hidden": 200, "n_layers": 1, "lr": 1e-3, "n_members": 3 if kind == "ens" else 1}
    claim_run(run, "model", {"model": cfg, "dataset_sha256": "d" * 8, "name": name, "env": env},
              info={"dataset": dataset, "env": env})
    lh = {"L": list(range(1, 11)), "R2": [0.99 - 0.01 * i for i in range(10)], "KS": [ks] * 10}
    write_json(run / "static_metrics.json", {"target": "next", "aggregate": {"LR": lr_metric, "OR": 1e-4,
                                                                            "R2": 0.999, "KS": ks},
                                             "long_horizon": lh})
    return json.loads((run / "run.json").read_text())["identity_hash"]


def _agent(root, name, model_id, seed, best, last, penalty=1.0, finished=True):
    run = root / name
    mopo = {"horizon": 5, "penalty": penalty, "heuristic": "std", "seed": seed}
    claim_run(run, "mopo", {"env": "hopper", "inputs": {"model_identity": model_id}, "mopo": mopo,
                            "sac": {"hidden": 256}})
    curve = [{"updates": 1000, "normalized": best / 2}, {"updates": 2000, "normalized": best},
             {"updates": 3000, "normalized": last}]
    (run / "curve.jsonl").write_text("".join(json.dumps(c) + "\n" for c in curve))
    if finished:
        write_json(run / "results.json", {"best": {"normalized": best}, "last": {"normalized": last},
                                          "updates": 3000})


@pytest.fixture()
def runs(tmp_path):
    root = tmp_path / "runs"
    ids = {"darmdn": _model(root, "m-darmdn", "darmdn", 1000.0, 0.05),
           "dmdn": _model(root, "m-dmdn", "dmdn", 800.0, 0.10),
           "ens": _model(root, "m-ens", "ens", 300.0, 0.20)}
    scores = {"darmdn": ([60, 70, 80], [50, 55, 66]), "dmdn": ([30, 33, 36], [20, 30, 31]),
              "ens": ([10, 14, 18], [5, 6, 7])}
    for kind, (best, last) in scores.items():
        for seed, (b, la) in enumerate(zip(best, last)):
            _agent(root, f"a-{kind}-s{seed}", ids[kind], seed, b, la)
    _agent(root, "a-darmdn-lam25", ids["darmdn"], 0, 5.0, 1.0, penalty=25.0)  # a worse configuration
    _agent(root, "a-unfinished", ids["dmdn"], 9, 0, 0, finished=False)
    _agent(root, "a-orphan", "no-such-model", 0, 99, 99)
    return root


def test_interval_formulas():
    x = np.array([60.0, 70.0, 80.0])
    assert gaussian_ci90(x) == pytest.approx(1.6448536 * 10 / math.sqrt(3))
    y = np.array([50.0, 55.0, 66.0])
    assert t_ci90(y) == pytest.approx(2.9199856 * math.sqrt(67) / math.sqrt(3), rel=1e-6)
    assert math.isnan(gaussian_ci90(np.array([1.0]))) and math.isnan(t_ci90(np.array([1.0])))
    # at 3 seeds the paper's Gaussian form is t_0.95,2 / z_0.95 = 2.9199856 / 1.6448536 times too narrow
    assert t_ci90(x) / gaussian_ci90(x) == pytest.approx(1.7752, abs=1e-4)


def test_interval_metrics_equal_rliables():
    """The per-replication metrics the bootstrap calls (numpy, for speed) give rliable's own numbers, ties and
    unequal run counts included; and so do the intervals built on them."""
    from rliable import library, metrics

    from ombrl.report import intervals

    rng = np.random.default_rng(0)
    for trial in range(200):
        nx, ny, tasks = rng.integers(1, 7), rng.integers(1, 7), rng.integers(1, 4)
        x = rng.integers(0, 4, (nx, tasks)).astype(float) if trial % 2 else rng.normal(size=(nx, tasks))
        y = rng.integers(0, 4, (ny, tasks)).astype(float) if trial % 2 else rng.normal(size=(ny, tasks))
        if trial % 5 == 0:
            y = x.copy()
        assert intervals.improvement(x, y) == metrics.probability_of_improvement(x, y)
        assert intervals.iqm(x) == metrics.aggregate_iqm(x)
    # a nan score: nan, as rliable gives, not a number that hides it
    nan4 = np.array([[1.0], [2.0], [3.0], [np.nan]])
    assert np.isnan(metrics.aggregate_iqm(nan4)) and np.isnan(intervals.iqm(nan4))
    assert np.isnan(intervals.improvement(nan4, np.ones((2, 1))))
    assert np.isnan(metrics.probability_of_improvement(nan4, np.ones((2, 1))))
    a, b = [3.0, 1.0, 4.0, 1.0, 5.0], [2.0, 7.0, 1.0]
    got = intervals.probability_of_improvement(a, b, reps=300)
    with intervals._seeded(0) as rs:
        point, ci = library.get_interval_estimates(
            {"xy": [np.c_[a], np.c_[b]]}, metrics.probability_of_improvement, reps=300, random_state=rs)
    assert [got.value, got.low, got.high] == [float(np.squeeze(v)) for v in (point["xy"], *ci["xy"])]
    mean, iqm = intervals.mean_and_iqm(a, reps=300)

    def both(s: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_mean(s), metrics.aggregate_iqm(s)])

    with intervals._seeded(0) as rs:
        point, ci = library.get_interval_estimates({"x": np.c_[a]}, both, reps=300, random_state=rs)
    assert (iqm.value, iqm.low, iqm.high) == (point["x"][1], ci["x"][0, 1], ci["x"][1, 1])
    assert (mean.value, mean.low, mean.high) == (point["x"][0], ci["x"][0, 0], ci["x"][1, 0])


def test_rliable_estimates_against_closed_forms():
    from ombrl.report.intervals import mean_and_iqm, probability_of_improvement

    x = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 100.0]
    mean, iqm = mean_and_iqm(x)
    assert mean.value == pytest.approx(np.mean(x)) and iqm.value == pytest.approx(np.mean([3, 4, 5, 6]))
    assert mean.low <= mean.value <= mean.high and iqm.low <= iqm.value <= iqm.high
    assert iqm.high < mean.high  # the outlier widens the mean's interval, not the IQM's
    # the bootstrap is a function of its seed alone: not of numpy's global generator, which it leaves as found
    np.random.seed(123)
    np.random.random(5)  # a position inside the generator's state, not only its key
    before = np.random.get_state()
    assert mean_and_iqm(x) == (mean, iqm) and mean_and_iqm(x, seed=1) != (mean, iqm)
    after = np.random.get_state()
    assert np.array_equal(after[1], before[1]) and after[2:] == before[2:]
    np.random.seed(7)
    pi = probability_of_improvement([1.0, 5.0, 2.0], [3.0, 0.0, 4.0])
    np.random.seed(8)
    assert probability_of_improvement([1.0, 5.0, 2.0], [3.0, 0.0, 4.0]) == pi
    # P(X > Y) = P(x > y) + P(x = y) / 2 over all pairs of seeds
    a, b = [1.0, 2.0, 3.0], [2.0, 2.0, 0.0]
    pairs = [(u > v) + 0.5 * (u == v) for u in a for v in b]
    assert probability_of_improvement(a, b).value == pytest.approx(np.mean(pairs))
    assert probability_of_improvement(a, a).value == pytest.approx(0.5)
    one = mean_and_iqm([42.0])[1]
    assert (one.value, one.low, one.high) == (42.0, 42.0, 42.0)  # one seed: no spread to bootstrap


def test_report_tables_and_correlations(runs, tmp_path):
    out = tmp_path / "report"
    res = build_report(runs, out)
    t2 = {r["model"]: r for r in res["table2"]}
    assert t2["darmdn"]["best"] == [60, 70, 80] and t2["darmdn"]["mopo"]["penalty"] == 1.0  # best config
    assert t2["darmdn"]["best_mean"] == pytest.approx(70.0)
    assert t2["darmdn"]["last_mean"] == pytest.approx(57.0)
    md = (out / "report.md").read_text()
    # the paper's Gaussian form (1.645 * 10 / sqrt 3 = 9.5), beside it the t interval (2.92 * 10 / sqrt 3 =
    # 16.9) and the mean without seed 0, which chose the configuration ((70 + 80) / 2); then rliable's IQM
    # with its bootstrap interval; the updates trained
    assert "| darmdn | 70.0 ± 9.5 | 70.0 ± 16.9 | 75.0 (seeds 1, 2) | 70.0 [" in md
    assert "| 57.0 ± 13.8 | 57.0 [" in md and "| 3 | 3,000 |" in md
    assert t2["darmdn"]["best_t90"] == pytest.approx(2.9199856 * 10 / math.sqrt(3), rel=1e-6)
    assert t2["darmdn"]["best_others_mean"] == 75.0 and t2["darmdn"]["seeds"] == [0, 1, 2]
    assert t2["ens"]["best_others_mean"] == 16.0  # (14 + 18) / 2
    assert "1.78 times as wide" in md
    assert t2["darmdn"]["n_updates"] == 3000 and t2["darmdn"]["n_updates_per_seed"] == [3000] * 3
    last_ci90 = 1.6448536269514722 * np.std(t2["darmdn"]["last"], ddof=1) / 3 ** 0.5
    assert t2["darmdn"]["last_ci90"] == pytest.approx(last_ci90)
    lo, hi = t2["darmdn"]["rliable"]["best_iqm"]["ci95"]
    assert 60 <= lo <= 70 <= hi <= 80
    # every darmdn seed beats every dmdn seed, and dmdn every ens seed: P(X > Y) = 1 with no spread
    imp = {(i["x"], i["y"]): i for i in res["improvements"]}
    assert sorted(imp) == [("darmdn", "dmdn"), ("darmdn", "ens"), ("dmdn", "ens")]
    assert imp[("darmdn", "dmdn")]["best"] == {"value": 1.0, "ci95": [1.0, 1.0]}
    assert "### Probability of improvement" in md and "| darmdn > ens |" in md
    # the paper's row beside ours (Table 3), at its Table 2's precision: the same figure as the findings'
    t3 = md.split("## Table 3")[1].split("## Table 4")[0]
    assert "| 29.0 | 66.96 ± 5.14 | 28.0 ± 4.0 |" in t3 and "66.9 ± 5.1 " not in md
    # paths relative to the report, as its links are
    assert sorted(res["not_reported"]) == sorted(os.path.relpath(runs / n, out)
                                                 for n in ("a-orphan", "a-unfinished"))
    # LR and -KS rank the three models as their scores do; Pearson equals scipy's on the same points
    corr = res["correlations"]["hopper-medium-n1000-s0"]
    assert corr["LR"]["rho"] == pytest.approx(1.0) and corr["KS"]["rho"] == pytest.approx(1.0)
    assert corr["LR"]["r"] == pytest.approx(stats.pearsonr([1000, 800, 300], [70, 33, 14]).statistic)
    assert corr["OR"]["rho"] is None  # constant across models: not computed
    # the paper's findings beside ours: the fixture's orders are the paper's, its long-horizon R2 is equal
    verdicts = {f["claim"].split(" ")[0] + str(i): f["verdict"] for i, f in enumerate(res["findings"])}
    # three models ranked right: rho = 1, which three models reach by chance one time in 6, so not settled
    assert list(verdicts.values()) == ["confirmed", "not settled", "refuted", "confirmed", "not settled"]
    assert "no PIT histogram" in res["findings"][1]["why"]
    assert "p = 1 / 3! = 0.167" in res["findings"][4]["why"]
    assert "## The paper's findings beside ours" in md and "DARMDN 66.96 ± 5.14" in md
    # KS(1) is named for what it is, the rollouts' first step, with the one-step KS beside it
    assert "| KS | one step | 3 |" in md and "| KS(1) | rollout step 1 | 3 |" in md
    assert "| KS(10) | rollout step 10 | 3 |" in md
    assert "KS(1) at rollout step 1 rho 1.00" in res["findings"][4]["ours"]
    assert "one-step KS rho 1.00" in res["findings"][4]["ours"]
    html = (out / "index.html").read_text()
    assert "data:image/png;base64," in html and "<table>" in html and 'src="figures' not in html
    assert "\\begin{tabular}" in (out / "tables.tex").read_text()
    assert (out / "figures" / "correlations.png").stat().st_size > 0


def test_the_other_seeds_mean_leaves_out_the_seed_that_chose(tmp_path):
    """The first seed's best agent chose the configuration; the mean beside Table 2's is over the rest,
    whichever seeds they are."""
    root = tmp_path / "runs"
    mid = _model(root, "m", "darmdn", 1000.0, 0.05)
    for seed, best in ((3, 90.0), (4, 40.0), (5, 61.0)):
        _agent(root, f"a-s{seed}", mid, seed, best, 1.0)
    dmdn = _model(root, "m-dmdn", "dmdn", 800.0, 0.1)
    for seed, best in ((0, 50.0), (1, 20.0)):
        _agent(root, f"b-s{seed}", dmdn, seed, best, 1.0)
    res = build_report(root, tmp_path / "report", figures=False)
    t2 = {r["model"]: r for r in res["table2"]}
    assert t2["darmdn"]["best_others_mean"] == 50.5 and t2["darmdn"]["best_mean"] == pytest.approx(191 / 3)
    assert t2["dmdn"]["best_others_mean"] == 20.0
    md = (tmp_path / "report" / "report.md").read_text()
    assert "| 50.5 (seeds 4, 5) |" in md and "| 20.0 (seed 1) |" in md


def test_ks1_is_the_rollouts_first_step_not_the_one_step_ks():
    """The one-step KS and KS(1) read different numbers of static_metrics.json (DARMDN's are 0.025 and 0.10
    in the study): here they rank three models oppositely, and each correlation follows its own."""
    from ombrl.report.data import correlations

    def static(one_step: float, rollout: float) -> dict:
        return {"aggregate": {"KS": one_step}, "long_horizon": {"L": [1], "R2": [0.9], "KS": [rollout]}}

    points = [("d", static(0.01, 0.30), 90.0), ("d", static(0.02, 0.20), 60.0),
              ("d", static(0.03, 0.10), 30.0)]
    corr = correlations(points)["d"]
    assert corr["KS"]["rho"] == pytest.approx(1.0) and corr["KS(1)"]["rho"] == pytest.approx(-1.0)


def test_the_papers_figures_are_typed_once():
    """Table 3's paper column is its Table 2's figure, which the findings quote too; no other source file
    types a paper figure, at that precision or shortened."""
    from ombrl.report import findings, literature

    assert findings.PAPER_DYNAMIC is literature.PAPER_DYNAMIC
    for level, row in literature.PAPER_DYNAMIC.items():
        assert literature.table3_literature(level)[literature.PAPER_COLUMN] == row["darmdn"]
    src = REPO / "src" / "ombrl"
    for path in sorted(src.rglob("*.py")):
        if path.name == "literature.py":
            continue
        text = path.read_text()
        for row in literature.PAPER_DYNAMIC.values():
            for figure in row.values():
                mean = figure.split(" ± ")[0]
                assert not re.search(re.escape(mean[:-1]) + r"\d* ±", text), f"{path}: {figure}"


def test_compute_section_sums_the_timing_the_trials_record(runs, tmp_path):
    def timed(name, starts, seconds):
        write_json(runs / name / "trial.json", {"name": name, "result": {}, "timing": {
            "starts": starts, "last_start": "2026-12-17T10:00:00", "finished": "2026-12-17T11:00:00",
            "last_attempt_s": seconds}})

    timed("m-ens", 2, 5400.0)
    timed("a-darmdn-s0", 1, 3600.0)
    timed("a-darmdn-s1", 3, 1800.0)
    write_json(runs / "a-darmdn-s2" / "trial.json", {"name": "a-darmdn-s2", "result": {}})  # before timing
    # damaged records count as untimed, never fail the report
    for name, timing in (("a-darmdn-lam25", {"starts": "2"}), ("a-dmdn-s0", [1, 2]), ("a-ens-s0", {
            "starts": True, "last_start": "x", "finished": "y", "last_attempt_s": 1.0})):
        write_json(runs / name / "trial.json", {"name": name, "result": {}, "timing": timing})
    write_json(runs / "a-orphan" / "trial.json", {"name": "a-orphan", "result": {}, "timing": {
        "starts": 1, "last_start": "t", "finished": "t", "last_attempt_s": 9e9}})  # its model is not here
    (runs / "m-darmdn" / "trial.json").write_text("{")  # unreadable: untimed too
    timed("m-dmdn", 1, 1800.0)
    res = build_report(runs, tmp_path / "report", figures=False)
    rows = {r["stage"]: r for r in res["compute"]}
    # no dmdn or ens agent records its timing: listed as untimed, not left out
    assert sorted(rows) == ["darmdn agents", "dmdn agents", "ens agents", "models"]
    assert rows["dmdn agents"]["timed"] == 0 and rows["dmdn agents"]["trial_h"] is None
    assert rows["models"] == {"dataset": "hopper-medium-n1000-s0", "stage": "models", "runs": 3, "timed": 2,
                              "starts": 3, "trial_h": pytest.approx(2.0),
                              "first_start": "2026-12-17T10:00:00", "last_finish": "2026-12-17T11:00:00"}
    # darmdn's four finished agents (three seeds and the lambda 25 point), two of them timed
    assert (rows["darmdn agents"]["runs"], rows["darmdn agents"]["timed"]) == (4, 2)
    assert rows["darmdn agents"]["starts"] == 4 and rows["darmdn agents"]["trial_h"] == pytest.approx(1.5)
    md = (tmp_path / "report" / "report.md").read_text()
    assert "## Compute" in md and "| hopper-medium-n1000-s0 | darmdn agents | 4 | 2 | 4 | 1.5 |" in md
    for name in ("m-dmdn", "m-ens", "a-darmdn-s0", "a-darmdn-s1"):
        (runs / name / "trial.json").unlink()
    res = build_report(runs, tmp_path / "report", figures=False)
    assert res["compute"] == [] and "## Compute" not in (tmp_path / "report" / "report.md").read_text()


def test_diagnostics_count_the_evaluations_that_show_exploitation_and_overestimation(tmp_path):
    root = tmp_path / "runs"
    mid = _model(root, "m", "darmdn", 1000.0, 0.05)
    _agent(root, "a", mid, 0, 40.0, 10.0)
    # three evaluations: honest; exploited (model return 2x the real one); overestimated (Q 2x the value)
    keys = ("updates", "normalized", "return_mean", "length", "model_return", "model_length", "q_data",
            "model_value_data")
    curve = [dict(zip(keys, v)) for v in ((1000, 20.0, 600.0, 200.0, 620.0, 190.0, 100.0, 95.0),
                                          (2000, 40.0, 1200.0, 300.0, 2400.0, 400.0, 150.0, 140.0),
                                          (3000, 10.0, 300.0, 100.0, 310.0, 100.0, 260.0, 130.0))]
    (root / "a" / "curve.jsonl").write_text("".join(json.dumps(c) + "\n" for c in curve))
    write_json(root / "a" / "results.json", {"best": {"normalized": 40.0, "updates": 2000},
                                             "last": {"normalized": 10.0}, "updates": 3000})
    out = tmp_path / "report"
    (d,) = build_report(root, out, figures=False)["diagnostics"]
    assert (d["model"], d["horizon"], d["penalty"], d["seed"], d["evaluations"]) == ("darmdn", 5, 1.0, 0, 3)
    assert (d["exploited"], d["overestimated"]) == (1, 1)
    assert (d["return_mean"], d["model_return"], d["q_data"], d["model_value_data"]) == (300, 310, 260, 130)
    md = (out / "report.md").read_text()
    assert "## Diagnostics of every agent run" in md and "over 1.5x the real one" in md
    assert "| 40.0 (2K) | 10.0 | 300 / 310 | 260 / 130 | 1 of 3 | 1 of 3 |" in md
    # runs that logged no model evaluations (older ones): no flags, dashes for the values
    _agent(root, "b", mid, 1, 30.0, 5.0)
    rows = build_report(root, out, figures=False)["diagnostics"]
    b = next(r for r in rows if r["seed"] == 1)
    assert (b["exploited"], b["overestimated"], b["model_return"]) == (0, 0, None)
    assert "| - / - | - / - | 0 of 3 | 0 of 3 |" in (out / "report.md").read_text()


def test_literature_rows_only_beside_hopper(runs, tmp_path):
    """The paper quotes Hopper scores only: a Walker2d dataset of the same level gets no literature row."""
    mid = _model(runs, "w-darmdn", "darmdn", 900.0, 0.05, "/data/walker2d-medium-n1000-s0.hdf5", "walker2d")
    _agent(runs, "w-a-s0", mid, 0, 40.0, 30.0)
    build_report(runs, tmp_path / "report", figures=False)
    md = (tmp_path / "report" / "report.md").read_text()
    t3 = md.split("## Table 3")[1].split("## Table 4")[0]
    assert "| hopper-medium-n1000-s0 |" in t3 and "walker2d" not in t3
    assert "| walker2d-medium-n1000-s0 | darmdn | 40.0 (1 seed) |" in md  # still in Table 2


def test_table1_says_which_runs_a_sweep_selected(runs, tmp_path):
    """Finals first, marked; grid points marked HPO; runs no sweep names marked -."""
    write_json(runs / "models.json", {"trials": [{"folder": str(runs / "m-dmdn")}],
                                      "final": {"darmdn": {"folder": str(runs / "m-darmdn")}}})
    build_report(runs, tmp_path / "report", figures=False)
    t1 = (tmp_path / "report" / "report.md").read_text().split("## Table 1")[1].split("## Table 2")[0]
    rows = [line for line in t1.splitlines() if line.startswith("| hopper")]
    stage = {name: r.split(" | ")[2] for r in rows for name in ("m-darmdn", "m-dmdn", "m-ens") if name in r}
    assert stage == {"m-darmdn": "final", "m-dmdn": "HPO", "m-ens": "-"}
    assert "m-darmdn" in rows[0]  # finals first


def test_report_cli_and_errors(runs, tmp_path, capsys):
    main(["report", str(runs), "--out", str(tmp_path / "r"), "--no-figures"])
    printed = " ".join(capsys.readouterr().out.split())  # rich wraps at the terminal's width
    assert "darmdn: best agent 70.0 ± 9.5 (3 seeds), last agent 57.0 ± 13.8" in printed
    one = {"dataset": "d", "model": "dmdn", "best": [85.9], "best_mean": 85.9, "best_ci90": math.nan,
           "last": [23.4], "last_mean": 23.4, "last_t90": math.nan}
    assert table2_line(one) == "d dmdn: best agent 85.9 (1 seed), last agent 23.4 (1 seed)"  # no "+- nan"
    assert (tmp_path / "r" / "report.md").is_file()
    with pytest.raises(DatasetError, match="no model run folders"):
        build_report(tmp_path / "r", tmp_path / "r2")
    with pytest.raises(SystemExit):
        main(["report", str(tmp_path / "missing")])


def test_table2_takes_a_familys_most_seeded_model_run_before_a_lucky_one(runs, tmp_path):
    """Across a family's model runs Table 2 takes the most seeds, then the mean: a one-seed grid point that
    scored high does not displace the three-seed final."""
    lucky = _model(runs, "m-darmdn-hpo", "darmdn", 950.0, 0.06)
    _agent(runs, "a-darmdn-hpo-s0", lucky, 0, 95.0, 90.0)
    write_json(runs / "models.json", {"trials": [{"folder": str(runs / "m-darmdn-hpo")}],
                                      "final": {"darmdn": {"folder": str(runs / "m-darmdn")}}})
    res = build_report(runs, tmp_path / "report", figures=False)
    t2 = {r["model"]: r for r in res["table2"]}
    assert t2["darmdn"]["model_run"] == os.path.relpath(runs / "m-darmdn", tmp_path / "report")
    assert t2["darmdn"]["best"] == [60, 70, 80]
    md = (tmp_path / "report" / "report.md").read_text()
    assert "| hopper-medium-n1000-s0 | darmdn | 70.0 ± 9.5 | 70.0 ± 16.9 | 75.0 (seeds 1, 2) | 70.0 [" in md
    assert "95.0 (1 seed)" in md.split("## Every agent configuration")[1]  # still listed in the appendix


def test_table2_picks_among_equally_seeded_configurations_by_the_first_seed(runs, tmp_path):
    """A sweep selects on its grid's one seed; choosing among 3-seed configurations by their mean would use
    the seeds the row then reports. Penalty 2's mean (80) beats penalty 1's (70), its seed 0 (55) does not."""
    ident = json.loads((runs / "m-darmdn" / "run.json").read_text())["identity_hash"]
    for seed, best in enumerate([55.0, 90.0, 95.0]):
        _agent(runs, f"a-darmdn-lam2-s{seed}", ident, seed, best, 1.0, penalty=2.0)
    t2 = {r["model"]: r for r in build_report(runs, tmp_path / "report", figures=False)["table2"]}
    assert t2["darmdn"]["mopo"]["penalty"] == 1.0 and t2["darmdn"]["best"] == [60, 70, 80]


def test_copies_of_a_run_count_once(runs, tmp_path):
    """An archive restored beside the original (the same identities) adds no seed and no model point."""
    # one run restored on a machine whose folders differ: its identity names its model run and dataset by
    # that machine's paths (its hash differs), and by the same model identity and dataset checksum
    from ombrl.runs import identity_hash

    moved = runs / "moved" / "a-darmdn-s0"
    shutil.copytree(runs / "a-darmdn-s0", moved)
    for folder, root in ((runs / "a-darmdn-s0", "/first"), (moved, "/second")):
        info = json.loads((folder / "run.json").read_text())
        info["identity"]["inputs"].update(model_run=f"{root}/m-darmdn", dataset=f"{root}/d.hdf5",
                                          dataset_sha256="ab" * 32)
        info["identity_hash"] = identity_hash(info["identity"])
        (folder / "run.json").write_text(json.dumps(info))
    shutil.copytree(runs / "a-darmdn-s0", runs / "archive" / "a-darmdn-s0")
    shutil.copytree(runs / "m-dmdn", runs / "archive" / "m-dmdn")
    res = build_report(runs, tmp_path / "report", figures=False)
    t2 = {r["model"]: r for r in res["table2"]}
    assert t2["darmdn"]["best"] == [60, 70, 80] and len(res["models"]) == 3


def test_a_run_key_cuts_only_the_paths_whose_content_is_recorded():
    """Two legacy agents on two model runs with no identity hash, in folders of the same name, are two runs;
    the same agents on models with one, moved elsewhere, are one."""
    from ombrl.runs import identity_hash, run_key

    def info(root: str, model_identity: str | None) -> dict:
        inputs = {"model_run": f"{root}/models/ens", "model_identity": model_identity,
                  "dataset": f"{root}/d.hdf5", "dataset_sha256": "ab" * 32}
        ident = {"kind": "mopo", "inputs": inputs}
        return {"identity": ident, "identity_hash": identity_hash(ident), "dataset": f"{root}/d.hdf5"}

    assert run_key(info("/a", "m1")) == run_key(info("/b", "m1")) != run_key(info("/b", "m2"))
    assert run_key(info("/a", None)) != run_key(info("/b", None))
    assert run_key(info("/a", None)) == run_key(info("/a", None))


def test_one_table_type_renders_markdown_latex_and_html(tmp_path):
    """Links show as Markdown links, as their text in LaTeX and as anchors in HTML; images are embedded."""
    t = Table.of(["run", "score"], [[Link("m_1", "runs/m_1"), "70.0 ± 9.5"],
                                    [(Link("0", "a0"), Link("1", "a1")), "5%"]])
    assert render.markdown(t) == ("| run | score |\n|---|---|\n| [m_1](runs/m_1) | 70.0 ± 9.5 |\n"
                                  "| [0](a0), [1](a1) | 5% |")
    assert "m\\_1 & 70.0 $\\pm$ 9.5 \\\\" in render.latex(t) and "\\begin{tabular}{ll}" in render.latex(t)
    assert render.latex(t.drop("run")).count("&") == 0
    (tmp_path / "fig.png").write_bytes(b"png bytes")
    page = render.html_page(render.markdown(t) + "\n\n![a figure](fig.png)\n\n![gone](missing.png)\n",
                            tmp_path, "t")
    assert '<a href="runs/m_1">m_1</a>' in page and "<td>70.0 ± 9.5</td>" in page
    assert f'src="data:image/png;base64,{base64.b64encode(b"png bytes").decode()}" alt="a figure"' in page
    assert 'src="data:image/png;base64," alt="gone"' in page  # a missing figure: an empty image, as before


def test_pit_findings_from_the_kept_histograms():
    from ombrl.report.findings import ens_pit, pit_centre_mass

    def static(centre: int, edge: int) -> dict:  # 20 bins: 10 in [0.25, 0.75], 5 on each side
        return {"pit_histogram": {"bins": 20, "counts": [[edge] * 5 + [centre] * 10 + [edge] * 5] * 3}}

    mass, dims, n = pit_centre_mass(static(100, 100))  # uniform: half of the truths in the middle half
    assert mass == 0.5 and dims.tolist() == [0.5] * 3 and n.tolist() == [2000] * 3
    assert pit_centre_mass(static(300, 100))[0] == pytest.approx(0.75)
    ten = {"pit_histogram": {"bins": 10, "counts": [[1] * 10]}}  # no edges at 0.25 and 0.75
    assert pit_centre_mass(ten) is None
    piled = {"ens": static(300, 100), "dmdn": static(100, 100)}
    assert ens_pit("d", piled).verdict == "confirmed"
    assert ens_pit("d", {"ens": static(50, 150)}).verdict == "refuted"  # truths in the tails
    assert ens_pit("d", {"ens": static(101, 100)}).verdict == "not settled"  # within its interval of 0.5
    assert ens_pit("d", {"ens": static(300, 100), "dmdn": static(400, 100)}).verdict == "not settled"
    one_dim_off = {"pit_histogram": {"bins": 20, "counts": [[100] * 5 + [300] * 10 + [100] * 5] * 2
                                     + [[100] * 20]}}  # piled on two dims, uniform on the third
    assert ens_pit("d", {"ens": one_dim_off}).verdict == "not settled"
    assert ens_pit("d", {"dmdn": static(100, 100)}).why == "no ENS model evaluated"


def test_three_family_claims_need_the_three_families():
    from ombrl.report.findings import dynamic, one_step_order
    from ombrl.report.intervals import Estimate

    def static(lr: float, ks: float) -> dict:
        return {"aggregate": {"LR": lr, "KS": ks}}

    two = {"darmdn": static(3000, 0.02), "dmdn": static(800, 0.05)}
    assert one_step_order("d", "medium", two).verdict == "not settled"  # in order, but no ENS
    assert one_step_order("d", "medium", {**two, "ens": static(300, 0.2)}).verdict == "confirmed"
    # a pair out of order refutes, whichever families are there (DARMDN < ENS on LR: not adjacent)
    assert one_step_order("d", "medium", {"darmdn": static(300, 0.02), "ens": static(900, 0.2)}
                          ).verdict == "refuted"
    above, below = Estimate(0.9, 0.7, 1.0), Estimate(0.1, 0.0, 0.3)
    best = {"darmdn": (80.0, 90.0), "dmdn": (30.0, 40.0)}
    f = dynamic("d", "medium", best, {("darmdn", "dmdn"): above})
    assert f.verdict == "not settled" and "no agents on ENS yet" in f.why
    assert dynamic("d", "medium", best, {("darmdn", "dmdn"): below}).verdict == "refuted"
    best3 = {**best, "ens": (10.0, 20.0)}
    assert dynamic("d", "medium", best3, {("darmdn", "dmdn"): above, ("darmdn", "ens"): above}
                   ).verdict == "confirmed"
    # one seed of ENS has no interval, which leaves DARMDN against DMDN's to refute, not to confirm
    one_ens = {**best, "ens": (10.0,)}
    assert dynamic("d", "medium", one_ens, {("darmdn", "dmdn"): below, ("darmdn", "ens"): above}
                   ).verdict == "refuted"
    f = dynamic("d", "medium", one_ens, {("darmdn", "dmdn"): above, ("darmdn", "ens"): above})
    assert f.verdict == "not settled" and "one seed of ENS: no interval" in f.why
    assert dynamic("d", "medium", {**best, "darmdn": (80.0,)}, {("darmdn", "dmdn"): below}
                   ).verdict == "not settled"  # one seed of DARMDN: no interval against anyone


def test_a_seed_stopped_short_sets_table2_s_updates_and_is_named(runs, tmp_path):
    results = runs / "a-dmdn-s1" / "results.json"
    write_json(results, {**json.loads(results.read_text()), "updates": 2000})
    res = build_report(runs, tmp_path / "report", figures=False)
    t2 = {r["model"]: r for r in res["table2"]}
    assert t2["dmdn"]["n_updates"] == 2000 and t2["dmdn"]["n_updates_per_seed"] == [3000, 2000, 3000]
    assert "2,000 (seeds: 3000, 2000, 3000)" in (tmp_path / "report" / "report.md").read_text()


REPO = Path(__file__).resolve().parent.parent


def _committed_reports() -> list[str]:
    """The committed reports built from run summaries committed beside them (the study's): `results/` must be
    a pure function of what is committed; reports of runs/ folders outside the repository are not checked."""
    found = []
    for md in sorted((REPO / "results").rglob("report.md")):
        cmd = re.search(r"Built by `ombrl report ([^`]+)`", md.read_text())
        if cmd and shlex.split(cmd.group(1))[0].startswith("results/"):
            found.append(str(md.parent.relative_to(REPO)))
    return found


def _close(a, b, path: str = "") -> None:
    """JSON values equal, floats to 1e-9 relative: numpy's last bits may differ between CPUs (its SIMD
    kernels), which a committed report must not fail on."""
    if isinstance(a, dict) and isinstance(b, dict):
        assert a.keys() == b.keys(), f"{path}: keys {sorted(a)} != {sorted(b)}"
        for k in a:
            _close(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), f"{path}: {len(a)} items != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert isinstance(a, (int, float)) and isinstance(b, (int, float)), f"{path}: {a!r} != {b!r}"
        assert a == pytest.approx(b, rel=1e-9, abs=1e-12, nan_ok=True), f"{path}: {a!r} != {b!r}"
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def _without_images(html: str) -> str:
    """The page with its embedded images cut out: PNG bytes are the renderer's, not the report's numbers."""
    return re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]*", "data:image/png;base64,", html)


@pytest.mark.parametrize("out", _committed_reports())
def test_a_committed_report_is_what_ombrl_report_builds_from_the_committed_runs(out, tmp_path, monkeypatch,
                                                                                capsys):
    monkeypatch.undo()  # the committed report bootstraps REPS times, not the tests' fewer (conftest)
    text = (REPO / out / "report.md").read_text()
    args = shlex.split(re.search(r"Built by `ombrl report ([^`]+)`", text).group(1))
    runs = Path(args[0])
    # the same relative paths as in the repository, so that the links and the command line are the same;
    # the runs are linked, not copied, and the rebuild writes only into tmp_path
    (tmp_path / runs).parent.mkdir(parents=True, exist_ok=True)
    (tmp_path / runs).symlink_to(REPO / runs, target_is_directory=True)
    monkeypatch.chdir(tmp_path)
    main(["report", *args, "--out", out])
    new, old = tmp_path / out, REPO / out
    hint = f"{out} is not what its runs build: `ombrl report {shlex.join(args)} --out {out}`"
    def read(folder: Path, name: str):
        return json.loads((folder / name).read_text())

    _close(read(new, "report.json"), read(old, "report.json"), f"{hint}; report.json")
    for name in ("report.md", "tables.tex"):  # numbers as printed, rounded
        assert (new / name).read_text() == (old / name).read_text(), f"{hint}; {name}"
    page = _without_images((new / "index.html").read_text())
    assert page == _without_images((old / "index.html").read_text()), f"{hint}; index.html"
    figures = {p.name for p in (new / "figures").glob("*.png")}
    assert figures == {p.name for p in (old / "figures").glob("*.png")}, f"{hint}; figures"
    if (old / "selection.json").is_file():
        main(["select", str(runs), "--validate", "--out", f"{out}/selection.json"])
        _close(read(new, "selection.json"), read(old, "selection.json"),
               f"rebuild it: `ombrl select {runs} --validate --out {out}/selection.json`")
    capsys.readouterr()
