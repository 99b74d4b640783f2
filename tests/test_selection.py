"""`ombrl select`: the regret@1 and Spearman formulas against hand values, picks on run folders whose right
pick is known, and the cross-model evaluation MOPO logs for it (without changing what is trained)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import random_walk_model, tiny_data
from ombrl import select as sel
from ombrl.agents.sac import SACConfig
from ombrl.cli import main
from ombrl.envs import get_env_spec
from ombrl.errors import ConfigError
from ombrl.mopo.train import MOPOConfig, train_mopo
from ombrl.runs.files import FQE, append_lines


def test_regret_and_spearman_match_hand_values():
    truth = [10.0, 0.0, 5.0]  # min-max normalized: 1, 0, 0.5
    assert sel.regret_at_1([1, 3, 2], truth) == pytest.approx(1.0)  # picks the worst
    assert sel.regret_at_1([3, 1, 2], truth) == pytest.approx(0.0)  # picks the best
    assert sel.regret_at_1([1, 2, 3], truth) == pytest.approx(0.5)
    assert sel.regret_at_1([2, 2, 0], truth) == pytest.approx(0.5)  # a tie of the best and the worst
    assert sel.random_regret(truth) == pytest.approx(0.5)
    # ranks (1, 2, 3) against (1, 3, 2): d^2 = 0 + 1 + 1, rho = 1 - 6 * 2 / (3 * (9 - 1)) = 0.5
    assert sel.spearman([1, 2, 3], [1, 3, 2]) == pytest.approx(0.5)
    assert sel.spearman([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    assert sel.spearman([1, 1, 1], [3, 2, 1]) is None
    # ties take their average rank: (1.5, 1.5, 3) against (1, 2, 3), Pearson's r of the ranks = sqrt(3) / 2
    assert sel.spearman([1, 1, 2], [1, 2, 3]) == pytest.approx(np.sqrt(3) / 2)
    assert sel.regret_at_1([1, 2], [4.0, 4.0]) == 0.0  # every candidate is as good


def _point(updates: int, real: float, own: float, cross: dict | None = None) -> dict:
    p = {"updates": updates, "return_mean": real * 30, "return_std": 1.0, "normalized": real, "length": 100.0,
         "model_return": own, "model_penalized_return": own - 10, "model_length": 100.0, "q_data": 50.0,
         "model_value_data": 40.0}
    if cross is not None:
        p["cross_model_returns"] = cross
    return p


def _agent(folder: Path, seed: int, horizon: int, points: list[dict], model: str = "abc",
           dataset: str = "/data/hopper-medium.hdf5", model_run: str = "/runs/darmdn",
           finished: bool = True) -> Path:
    folder.mkdir(parents=True)
    mopo = {"horizon": horizon, "penalty": 1.0, "heuristic": "std", "seed": seed}
    ident = {"env": "hopper", "inputs": {"model_run": model_run, "model_identity": model}, "mopo": mopo,
             "sac": {}}
    if finished:
        (folder / "results.json").write_text("{}")
    (folder / "run.json").write_text(json.dumps({"stage": "mopo", "identity_hash": f"{folder.name}",
                                                 "identity": ident, "dataset": dataset}))
    (folder / "config.json").write_text(json.dumps({"model": {"kind": "darmdn"}, "mopo": mopo}))
    (folder / "curve.jsonl").write_text("".join(json.dumps(p) + "\n" for p in points))
    return folder


@pytest.fixture
def exploited_runs(tmp_path) -> Path:
    """Two configurations x two seeds where the agents exploit their own model: the checkpoint with the
    highest own-model return is the worst in reality, and the models disagree about it; the truly best
    checkpoint (h5-s1 @ 20) is the one the models agree on most."""
    root = tmp_path / "runs"
    _agent(root / "h5-s0", 0, 5, [_point(10, 40, 400, {"b": 390}), _point(20, 50, 500, {"b": 480})])
    _agent(root / "h5-s1", 1, 5, [_point(10, 30, 300, {"b": 310}), _point(20, 90, 900, {"b": 880})])
    _agent(root / "h50-s0", 0, 50, [_point(10, 20, 600, {"b": 200}), _point(20, 5, 3000, {"b": 100})])
    _agent(root / "h50-s1", 1, 50, [_point(10, 25, 700, {"b": 300}), _point(20, 10, 2000, {"b": 150})])
    return root


def test_validate_finds_the_known_pick_and_the_exploited_one(exploited_runs):
    res = sel.validate(exploited_runs)
    assert list(res) == ["hopper-medium"]
    v = res["hopper-medium"]
    assert (v["n_runs"], v["n_checkpoints"], v["n_configurations"]) == (4, 8, 2)
    ck = v["checkpoints"]
    # truth over the 8 checkpoints: min 5, max 90
    assert ck["own-model"]["pick"] == "h50-s0 @ 20" and ck["own-model"]["pick_real"] == 5
    assert ck["own-model"]["regret_at_1"] == pytest.approx(1.0)
    for name in ("pessimistic", "worst-model", "cross-model"):
        assert ck[name]["pick"] == "h5-s1 @ 20" and ck[name]["regret_at_1"] == pytest.approx(0.0), name
    truth = np.array([40, 50, 30, 90, 20, 5, 25, 10], float)
    assert ck["random"]["regret_at_1"] == pytest.approx(1 - np.mean((truth - 5) / 85))
    # the last checkpoints of the 4 runs tie: the mean of their normalized values
    assert ck["last"]["regret_at_1"] == pytest.approx(1 - np.mean((np.array([50, 90, 5, 10]) - 5) / 85))
    # own-model returns 400 500 300 900 600 3000 700 2000 rank 2 3 1 6 4 8 5 7, the truths 6 7 5 8 3 1 4 2:
    # sum d^2 = 128, rho = 1 - 6 * 128 / (8 * 63)
    assert ck["own-model"]["spearman"] == pytest.approx(1 - 6 * 128 / 504)
    assert ck["last"]["spearman"] is None
    assert ck["last"]["pick"] == "the last checkpoint of each of the 4 runs"
    # configurations: h5's best-agent score is (50 + 90) / 2 = 70, h50's (20 + 25) / 2 = 22.5
    cf = v["configurations"]
    assert cf["own-model"]["pick_real"] == pytest.approx(22.5) and cf["own-model"]["regret_at_1"] == 1.0
    assert cf["pessimistic"]["pick_real"] == pytest.approx(70.0) and cf["pessimistic"]["regret_at_1"] == 0.0
    assert "last" not in cf and cf["random"]["regret_at_1"] == pytest.approx(0.5)


def test_picks_name_runs_of_the_same_folder_name_apart(tmp_path):
    # a study's layout: each family's runs in its own folder, under the same point names
    root = tmp_path / "runs"
    _agent(root / "darmdn" / "h5-s0", 0, 5, [_point(10, 40, 400)], model="m1")
    other = _agent(root / "dmdn" / "h5-s0", 0, 5, [_point(10, 60, 600)], model="m2")
    info = json.loads(other.joinpath("run.json").read_text())  # another run: its own identity
    other.joinpath("run.json").write_text(json.dumps({**info, "identity_hash": "dmdn-h5-s0"}))
    ck = sel.validate(root)["hopper-medium"]["checkpoints"]
    assert ck["own-model"]["pick"] == "dmdn/h5-s0 @ 10"
    x, y = root / "a" / "x", root / "b" / "y"
    assert sel.run_names([x, y]) == {x: "x", y: "y"}  # no parent where the names differ already


def test_a_copy_of_a_run_counts_once_and_missing_estimates_are_not_ranked(tmp_path):
    root = tmp_path / "runs"
    a = _agent(root / "a", 0, 5, [_point(10, 1, 10), _point(20, 2, 20)])
    copy = _agent(root / "copy", 0, 5, [_point(10, 1, 10)])  # an earlier, shorter state of the same run
    info = json.loads(copy.joinpath("run.json").read_text())
    copy.joinpath("run.json").write_text(json.dumps({**info, "identity_hash": "a"}))
    cands = sel.candidates(root)["hopper-medium"]
    assert [(c.run, c.updates) for c in cands] == [(a, 10), (a, 20)]
    ck = sel.validate(root)["hopper-medium"]["checkpoints"]
    assert ck["pessimistic"] == {"n": 0, "spearman": None, "regret_at_1": None, "pick": "not logged",
                                 "pick_real": None}
    assert ck["own-model"]["regret_at_1"] == 0.0


def test_select_cli_ranks_and_validates(exploited_runs, tmp_path, capsys):
    out = tmp_path / "selection.json"
    main(["select", str(exploited_runs), "--validate", "--out", str(out)])
    res = json.loads(out.read_text())
    ck = res["hopper-medium"]["checkpoints"]
    assert set(ck["pessimistic"]) >= {"regret_at_1", "spearman"}
    picks = tmp_path / "picks.json"
    main(["select", str(exploited_runs), "--out", str(picks), "--top", "2"])
    ranked = json.loads(picks.read_text())["hopper-medium"]
    assert ranked["estimator"] == "pessimistic"
    assert ranked["checkpoints"][0]["run"].endswith("h5-s1") and ranked["checkpoints"][0]["updates"] == 20
    assert ranked["configurations"][0]["configuration"].endswith("h 5 lam 1 std")
    capsys.readouterr()
    for bad, message in ((["--estimator", "oracle"], "unknown estimator"),
                         (["--metric", "XX"], "unknown static"),
                         (["--dataset", "walker2d-medium"], "no MOPO runs of dataset")):
        with pytest.raises(SystemExit) as e:
            main(["select", str(exploited_runs), *bad])
        assert e.value.code == 2 and message in capsys.readouterr().err


def test_cross_model_evaluation_needs_model_evaluation(tmp_path):
    # that it is logged and changes nothing trained: tests/test_mopo.py's resume test
    model, _ = random_walk_model(0.02, obs_dim=11, action_dim=3)
    cfg = MOPOConfig(horizon=3, rollout_batch=64, n_updates=40, model_eval_starts=0)
    with pytest.raises(ConfigError, match="needs model evaluation on"):
        train_mopo(model, tiny_data(), get_env_spec("hopper"), tmp_path, cfg, SACConfig(), progress=False,
                   eval_models={"other": model})


def test_eval_models_must_be_other_model_runs_of_the_same_env(tmp_path):
    from ombrl.errors import DatasetError
    from ombrl.experiments.stages import load_eval_models

    def model_run(name: str, env: str = "hopper", stage: str = "model") -> Path:
        model, _ = random_walk_model(0.1, obs_dim=11, action_dim=3)
        model.save(tmp_path / name)
        (tmp_path / name / "run.json").write_text(json.dumps({"stage": stage, "env": env,
                                                              "identity_hash": name}))
        return tmp_path / name

    own, other = model_run("own"), model_run("other")
    loaded = load_eval_models((other,), "hopper", own)
    assert list(loaded) == ["other"] and loaded["other"][0] == "other"
    (tmp_path / "b").mkdir()
    twin = model_run("b/other")
    for folders, message in (((own,), "is the model the agent is trained on"),
                             ((model_run("walker", env="walker2d"),), "models 'walker2d'"),
                             ((model_run("agent", stage="mopo"),), "is not a model run"),
                             ((other, twin), "two --eval-model folders are named 'other'")):
        with pytest.raises(ConfigError, match=message):
            load_eval_models(folders, "hopper", own)
    with pytest.raises(DatasetError, match="not an ombrl run folder"):
        load_eval_models((tmp_path / "nothing",), "hopper", own)


@pytest.mark.slow  # over 20 s on 2 cores; `pytest -m 'not slow'` skips it
def test_kept_actors_scored_later_match_the_returns_logged_in_training(tmp_path, capsys, monkeypatch):
    from ombrl.data import write_d4rl
    from ombrl.runs import ACTORS

    spec = get_env_spec("hopper")
    data = tiny_data()
    dataset = write_d4rl(tmp_path / "tiny.hdf5", data)
    own, _ = random_walk_model(0.02, obs_dim=11, action_dim=3)
    runs = {}
    for name, sigma in (("ens", 0.5), ("later", 0.1)):
        m, _ = random_walk_model(sigma, obs_dim=11, action_dim=3)
        m.save(tmp_path / "models" / name)
        (tmp_path / "models" / name / "run.json").write_text(json.dumps(
            {"stage": "model", "env": "hopper", "identity_hash": name}))
        runs[name] = m
    cfg = MOPOConfig(horizon=2, rollout_batch=32, rollout_every=20, n_updates=40, eval_every=20,
                     eval_episodes=1, model_eval_starts=3, seed=1)
    agent = tmp_path / "agents" / "a"
    res = train_mopo(own, data, spec, agent, cfg, SACConfig(hidden=16, batch_size=32), progress=False,
                     inputs={"dataset": str(dataset), "model_identity": "own"},
                     eval_models={"ens": runs["ens"]}, keep_actors=True)
    assert sorted(p.name for p in ACTORS.path(agent).glob("*.msgpack")) == ["20.msgpack", "40.msgpack"]
    # "ens" again after training, as a model trained later would be: the same numbers as logged in training
    own_folder = tmp_path / "models" / "own"
    own.save(own_folder)
    (own_folder / "run.json").write_text(json.dumps({"stage": "model", "env": "hopper",
                                                     "identity_hash": "own"}))
    (agent / "curve.jsonl").write_text("".join(
        json.dumps({k: v for k, v in json.loads(line).items() if k != "cross_model_returns"}) + "\n"
        for line in (agent / "curve.jsonl").read_text().splitlines()))
    folders = [tmp_path / "models" / n for n in ("ens", "later", "own")]
    assert sel.cross_evaluate(tmp_path / "agents", folders, progress=False) == 4  # 2 actors x 2 (not own)
    assert sel.cross_evaluate(tmp_path / "agents", folders, progress=False) == 0  # a rerun adds nothing
    cands = sel.candidates(tmp_path / "agents")[dataset.stem]
    for c, logged in zip(cands, res.curve):
        assert c.point["cross_model_returns"]["ens"] == logged.cross_model_returns["ens"]
        assert set(c.point["cross_model_returns"]) == {"ens", "later"}
    main(["select", str(tmp_path / "agents"), "--eval-model", *map(str, folders), "--no-progress"])
    assert "0 new return(s)" in capsys.readouterr().out

    # FQE on the same kept actors: each value is the one its actor gets fitted alone (the run's dataset,
    # its episode starts, the deterministic policy), a rerun adds nothing, other settings are refused
    from ombrl.agents.fqe import FQEConfig, fit_fqe
    from ombrl.agents.io import load_actor
    from ombrl.mopo.train import episode_starts

    fqe_args = ["--fqe-config.n-steps", "200", "--fqe-config.hidden", "8", "--no-progress"]
    main(["select", str(tmp_path / "agents"), "--fqe", *fqe_args])
    assert "2 new value(s)" in capsys.readouterr().out
    lines = [json.loads(line) for line in (agent / "fqe.jsonl").read_text().splitlines()]
    assert [d["updates"] for d in lines] == [20, 40]
    sac, actor, _ = load_actor(ACTORS.path(agent) / "40.msgpack")
    starts = episode_starts(data)
    alone = fit_fqe(data, np.asarray(sac.act(actor, data.next_obs))[None], starts,
                    np.asarray(sac.act(actor, starts))[None], FQEConfig(n_steps=200, hidden=8), [40])
    assert lines[1]["fqe"] == pytest.approx(alone.values[0], rel=1e-4)
    small = FQEConfig(n_steps=200, hidden=8)
    cands = sel.candidates(tmp_path / "agents", fqe=small)[dataset.stem]
    assert [c.point["fqe"] for c in cands] == [d["fqe"] for d in lines]
    assert all("fqe" not in c.point for c in sel.candidates(tmp_path / "agents")[dataset.stem])  # defaults
    main(["select", str(tmp_path / "agents"), "--fqe", *fqe_args])
    assert "0 new value(s)" in capsys.readouterr().out
    # other settings: fitted beside the first ones, each read with its own settings only
    main(["select", str(tmp_path / "agents"), "--fqe", *fqe_args, "--fqe-config.gamma", "0.9"])
    assert "2 new value(s)" in capsys.readouterr().out
    other = sel.candidates(tmp_path / "agents", fqe=FQEConfig(n_steps=200, hidden=8, gamma=0.9))
    assert [c.point["fqe"] for c in cands] == [
        c.point["fqe"] for c in sel.candidates(tmp_path / "agents", fqe=small)[dataset.stem]]
    assert [c.point["fqe"] for c in other[dataset.stem]] != [c.point["fqe"] for c in cands]
    # a fit that diverges is named and not written; the runs after it are fitted still, and kept
    import dataclasses
    import shutil

    from ombrl.agents import fqe as fqe_module

    shutil.copytree(agent, tmp_path / "agents" / "b")
    for run in ("a", "b"):
        (tmp_path / "agents" / run / "fqe.jsonl").unlink()
    real, fits = fqe_module.fit_fqe, []

    def first_diverges(*args, **kwargs):
        res = real(*args, **kwargs)
        fits.append(res)
        return dataclasses.replace(res, values=res.values * 1e6) if len(fits) == 1 else res

    monkeypatch.setattr(fqe_module, "fit_fqe", first_diverges)
    with pytest.raises(ConfigError, match=r"FQE diverged on 1 of 2 fit\(s\), which were not written \(2 "
                                          r"value\(s\) of the others were\)") as e:
        sel.fqe_evaluate(tmp_path / "agents", small, progress=False)
    assert f"{agent} (actors 20-40: values " in e.value.message and "--fqe-config.lr" in e.value.hint
    assert "rerun without --fqe" in e.value.hint
    assert not (agent / "fqe.jsonl").exists()
    assert len((tmp_path / "agents" / "b" / "fqe.jsonl").read_text().splitlines()) == 2


def test_an_estimator_logged_for_some_runs_is_validated_over_them_beside_the_others(exploited_runs):
    """FQE needs kept actors; runs without them leave it "not logged" over all candidates, and the runs it
    scored get their own tables, where every estimator is scored over the same candidates."""
    # h50-s1's fit diverged at 10 and has no value at 20: it is not among the runs FQE scored
    fqe = {"h5-s0": (10, 20), "h5-s1": (30, 25), "h50-s0": (5, 1), "h50-s1": (float("nan"),)}
    for run, values in fqe.items():
        (exploited_runs / run / "fqe.jsonl").write_text("".join(
            json.dumps({"updates": u, "fqe": v, "td_loss": 0.0, "fqe_config": sel.fqe_settings()}) + "\n"
            for u, v in zip((10, 20), values)))
    v = sel.validate(exploited_runs)["hopper-medium"]
    assert v["checkpoints"]["fqe"]["pick"] == "not logged" and v["n_checkpoints"] == 8
    assert list(v["subsets"]) == ["fqe"]
    sub = v["subsets"]["fqe"]
    assert (sub["n_runs"], sub["n_checkpoints"], sub["n_configurations"]) == (3, 6, 2)
    ck = sub["checkpoints"]  # the truths 40 50 30 90 20 5: min 5, max 90
    assert ck["fqe"]["pick"] == "h5-s1 @ 10" and ck["fqe"]["regret_at_1"] == pytest.approx(1 - 25 / 85)
    # fqe 10 20 30 25 5 1 ranks 3 4 6 5 2 1, the truths 4 5 3 6 2 1: sum d^2 = 1 + 1 + 9 + 1 = 12
    assert ck["fqe"]["spearman"] == pytest.approx(1 - 6 * 12 / (6 * 35))
    assert ck["own-model"]["pick"] == "h50-s0 @ 20" and ck["own-model"]["n"] == 6


def test_a_torn_last_line_stays_one_skipped_line(tmp_path):
    """A kill mid-write leaves a line without its newline; the next append must not glue onto it."""
    path = tmp_path / "fqe.jsonl"
    path.write_text('{"updates": 10, "fqe": 1.0, "fqe_config": {}}\n{"updates": 20, "fq')
    append_lines(tmp_path, FQE, [{"updates": 30, "fqe": 3.0, "fqe_config": {}}])
    assert sel.fqe_lines(tmp_path, {}) == {10: 1.0, 30: 3.0}


def test_unfinished_runs_are_left_out_of_validation_and_a_torn_curve_line_is_skipped(tmp_path, capsys):
    from ombrl.errors import DatasetError

    root = tmp_path / "runs"
    _agent(root / "done", 0, 5, [_point(10, 10, 100), _point(20, 50, 500)])
    running = _agent(root / "running", 1, 5, [_point(10, 90, 900)], finished=False)
    with open(running / "curve.jsonl", "a") as f:
        f.write('{"updates": 20, "normal')  # killed mid-append
    cands = sel.candidates(root)["hopper-medium"]
    assert sorted((c.run.name, c.updates, c.finished) for c in cands) == [
        ("done", 10, True), ("done", 20, True), ("running", 10, False)]
    v = sel.validate(root)["hopper-medium"]  # the running one's 90 would be the truth's max otherwise
    assert (v["n_runs"], v["unfinished_runs"]) == (1, 1) and v["checkpoints"]["own-model"]["regret_at_1"] == 0
    main(["select", str(root), "--validate", "--out", str(tmp_path / "s.json")])
    assert "1 unfinished run(s) left out" in capsys.readouterr().out
    main(["select", str(root)])  # ranking includes it, and says so
    assert "1 run(s) still training" in capsys.readouterr().out
    (root / "done" / "results.json").unlink()
    with pytest.raises(DatasetError, match="none of its 2 MOPO run"):
        sel.validate(root)
    running.joinpath("curve.jsonl").write_text('{"updates": 10, "nor\n' + json.dumps(_point(20, 1, 1)) + "\n")
    with pytest.raises(DatasetError, match="line 1 of 2 is not JSON"):
        sel.candidates(root)


def test_returns_in_other_models_count_only_over_every_model_but_its_own(tmp_path, capsys):
    """A study's agents are each scored in the other families' finals; a model scored later in one run
    only would make that run's mean over other models than its rivals': its cross-model estimates are
    left out, and the runs scored in every model get their own table."""
    root = tmp_path / "runs"
    _agent(root / "a", 0, 5, [_point(10, 10, 100, {"dmdn": 100, "ens": 100})], model_run="/m/darmdn",
           model="ma")
    _agent(root / "b", 0, 5, [_point(10, 50, 500, {"darmdn": 500, "ens": 500})], model_run="/m/dmdn",
           model="mb")
    # its own family's seed 1 scored it later; the others were not
    _agent(root / "c", 0, 5, [_point(10, 90, 900, {"dmdn": 900, "ens": 900, "darmdn-s1": 2000})],
           model_run="/m/darmdn", model="mc")
    _agent(root / "d", 0, 5, [_point(10, 70, 700, {"darmdn": 700, "ens": 700, "darmdn-s1": 700})],
           model_run="/m/dmdn", model="md")
    v = sel.validate(root)["hopper-medium"]
    assert v["cross_model_incomplete"] == 2  # a's and b's checkpoints lack darmdn-s1
    assert v["checkpoints"]["cross-model"]["pick"] == "not logged"
    sub = v["subsets"]["cross-model"]
    assert sub["n_runs"] == 2 and sub["checkpoints"]["cross-model"]["pick"] == "c @ 10"
    main(["select", str(root), "--validate", "--out", str(tmp_path / "s.json")])
    assert "2 checkpoint(s) lack returns in some of the models" in capsys.readouterr().out.replace("\n", " ")
    for run, cross in (("c", {"dmdn": 900, "ens": 900}), ("d", {"darmdn": 700, "ens": 700})):
        (root / run / "curve.jsonl").write_text(json.dumps(_point(10, 90, 900, cross)) + "\n")
    v = sel.validate(root)["hopper-medium"]  # every run in the other two families' models: all compared
    assert v["cross_model_incomplete"] == 0 and v["checkpoints"]["cross-model"]["pick"] == "c @ 10"


def test_fqe_values_are_read_with_their_own_settings_only(exploited_runs):
    from ombrl.agents.fqe import FQEConfig

    for run, gamma in (("h5-s0", 0.99), ("h5-s1", 0.995)):
        (exploited_runs / run / "fqe.jsonl").write_text(json.dumps(
            {"updates": 10, "fqe": 1.0, "fqe_config": sel.fqe_settings(FQEConfig(gamma=gamma))}) + "\n")
    for gamma, run in ((0.99, "h5-s0"), (0.995, "h5-s1")):
        cands = sel.candidates(exploited_runs, fqe=FQEConfig(gamma=gamma))["hopper-medium"]
        assert {c.run.name for c in cands if "fqe" in c.point} == {run}


def test_each_dataset_is_normalized_on_its_own_and_named_by_label_or_path(tmp_path):
    root = tmp_path / "runs"
    # own-model picks the worse checkpoint on one dataset and the better on the other; pooled, the second
    # dataset's 100-200 would make the first's 0-10 all look equally bad
    _agent(root / "a", 0, 5, [_point(10, 0, 900), _point(20, 10, 100)], dataset="/d/one.v1.hdf5")
    _agent(root / "b", 0, 5, [_point(10, 100, 100), _point(20, 200, 900)], dataset="/d/two.hdf5")
    res = sel.validate(root)
    assert sorted(res) == ["one.v1", "two"]
    assert res["one.v1"]["checkpoints"]["own-model"]["regret_at_1"] == 1.0
    assert res["two"]["checkpoints"]["own-model"]["regret_at_1"] == 0.0
    assert list(sel.validate(root, "/elsewhere/two.hdf5")) == ["two"]  # a path names its label
    assert list(sel.candidates(root, "one.v1")) == ["one.v1"]


def test_select_falls_back_to_the_penalized_return_and_refuses_without_it(tmp_path, capsys):
    root = tmp_path / "runs"
    _agent(root / "a", 0, 5, [_point(10, 10, 100), _point(20, 50, 500)])  # no returns in other models
    main(["select", str(root)])
    out = capsys.readouterr().out.replace("\n", " ")
    assert "have no pessimistic estimate" in out and "ranking by own-model-penalized" in out
    assert "no model runs under" in out
    (root / "a" / "curve.jsonl").write_text("".join(
        json.dumps({k: v for k, v in _point(u, 1, 1).items() if k != "model_penalized_return"}) + "\n"
        for u in (10, 20)))
    for estimator in ("pessimistic", "own-model-penalized"):
        with pytest.raises(SystemExit) as e:
            main(["select", str(root), "--estimator", estimator])
        assert e.value.code == 2 and "have no" in capsys.readouterr().err


def test_the_cli_default_metric_is_the_module_s():
    from ombrl.cli import Select

    assert Select.metric == sel.MODEL_METRIC


def test_configurations_with_the_same_short_label_are_told_apart(tmp_path):
    root = tmp_path / "runs"
    for name, batch in (("b5k", 5000), ("b50k", 50_000)):
        run = _agent(root / name, 0, 5, [_point(10, 10 if batch == 5000 else 20, 100)])
        info = json.loads((run / "run.json").read_text())
        info["identity"]["mopo"]["rollout_batch"] = batch
        (run / "run.json").write_text(json.dumps(info))
    labels = sorted({c.label for c in sel.candidates(root)["hopper-medium"]})
    assert labels == ["darmdn (darmdn) h 5 lam 1 std (mopo.rollout_batch 5000)",
                      "darmdn (darmdn) h 5 lam 1 std (mopo.rollout_batch 50000)"]


def test_validate_scores_each_static_metric_as_the_ranking_of_the_models(tmp_path):
    root = tmp_path / "runs"
    # three models whose agents score 90, 50, 10; LR ranks them right, KS (lower is better) picks the worst
    for ident, lr, ks, real in (("m1", 3.0, 2.0, 90), ("m2", 2.0, 3.0, 50), ("m3", 1.0, 1.0, 10)):
        model = root / "models" / ident
        model.mkdir(parents=True)
        (model / "run.json").write_text(json.dumps({
            "stage": "model", "identity_hash": ident, "dataset": "/data/hopper-medium.hdf5",
            "identity": {"env": "hopper", "model": {"kind": "darmdn", "hidden": 8, "n_layers": 1}}}))
        (model / "static_metrics.json").write_text(json.dumps({"aggregate": {"LR": lr, "KS": ks}}))
        agent = _agent(root / "agents" / ident, 0, 5, [_point(10, real / 2, 1), _point(20, real, 2)],
                       model=ident, model_run=str(model))
        (agent / "results.json").write_text(json.dumps({"best": {"normalized": real},
                                                        "last": {"normalized": real}}))
    v = sel.validate(root)["hopper-medium"]
    assert v["n_models"] == 3
    lr, ks = v["models"]["LR"], v["models"]["KS"]
    assert lr["pick"] == "m1" and lr["regret_at_1"] == 0.0 and lr["spearman"] == pytest.approx(1.0)
    # -KS = -2, -3, -1 ranks 2 1 3 against the truths' 3 2 1: sum d^2 = 6, rho = 1 - 36 / 24
    assert ks["pick"] == "m3" and ks["regret_at_1"] == 1.0 and ks["spearman"] == pytest.approx(-0.5)
    assert v["models"]["R2(1)"]["pick"] == "not logged"  # no long-horizon metrics in these runs
    assert v["models"]["random"]["regret_at_1"] == pytest.approx(0.5)


def test_an_unfinished_run_scored_in_an_extra_model_leaves_the_finished_runs_cross_model_returns(
        exploited_runs):
    # an unfinished run also scored in model "c": only it has "c", so the finished runs must keep their "b"
    _agent(exploited_runs / "h5-s2", 2, 5, [_point(10, 60, 600, {"b": 590, "c": 580})], finished=False)
    v = sel.validate(exploited_runs)["hopper-medium"]
    assert v["unfinished_runs"] == 1 and v["n_runs"] == 4 and v["cross_model_incomplete"] == 0
    assert v["checkpoints"]["cross-model"]["pick"] == "h5-s1 @ 20"
    # ranking while it runs still compares like with like: "c" is in one run only, so no return in other
    # models is comparable across all of them
    cands = sel.candidates(exploited_runs)["hopper-medium"]
    assert all("cross_model_returns" not in c.point for c in cands if c.run.name != "h5-s2")


def test_a_nan_estimate_leaves_its_configuration_unscored_wherever_it_falls(tmp_path):
    for where in (0, 1):  # first or second checkpoint: `max` with a nan depends on the place
        root = tmp_path / f"runs{where}"
        points = [_point(10, 40, 400), _point(20, 50, 500)]
        points[where]["model_return"] = float("nan")
        _agent(root / "h5-s0", 0, 5, points)
        _agent(root / "h50-s0", 0, 50, [_point(10, 20, 600), _point(20, 5, 700)])
        groups = sel.group_configurations(sel.candidates(root)["hopper-medium"])
        estimates = sorted((k, sel.configuration_estimate(runs, sel.ESTIMATORS["own-model"]))
                           for k, runs in groups.items())
        assert [e is None for _, e in estimates] == [json.loads(k)["mopo"]["horizon"] == 5
                                                      for k, _ in estimates]
