"""`vlascope train` on a small real store: the bundle, its conformal alarm, what it prints."""

from __future__ import annotations

import json

import numpy as np
import pytest
from store_builders import (
    N_COMPONENTS,
    add_garbage_file,
    only_task,
    run_cli,
    small_rollouts,
    write_store,
)

from vlascope_gym import scoring
from vlascope_gym.data import RolloutDataset
from vlascope_gym.scoring.conformal import calibrate_alarm, cross_conformal_rates

ARGS = ["--n-components", str(N_COMPONENTS), "--alpha", "0.2", "--alarm-steps", "10", "50"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    import contextlib
    import io

    from vlascope_gym.cli import main

    tmp = tmp_path_factory.mktemp("train")
    store = write_store(tmp / "store", small_rollouts())
    add_garbage_file(store)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(["train", str(store), "--out", str(tmp / "models"), *ARGS])
    return rc, store, tmp / "models", out.getvalue(), err.getvalue()


def test_it_writes_a_loadable_bundle_with_the_alarm(trained):
    rc, store, models, _, err = trained
    assert rc == 0, err
    manifest = json.loads((models / "manifest.json").read_text())
    alarm = manifest["alarm"]
    assert alarm["method"] == "conformal" and alarm["alpha"] == 0.2
    assert alarm["steps"] == [10, 50] and 0.0 <= alarm["threshold"] <= 1.0
    scorer = scoring.load(models)
    assert scorer.manifest["alarm"] == alarm
    # the contract RiskMonitorWrapper(alarm="conformal") reads
    assert scorer.alarm.threshold_ == alarm["threshold"]
    assert manifest["training_summary"]["n_rollouts"] == 3 * (6 + 7 * 3)
    assert manifest["metadata"]["data"] == str(store)
    # the agent the store records, which RiskMonitorWrapper checks the user's agent against
    assert manifest["agent"] == {"name": "synthetic"}


def test_the_bundle_records_the_agent_without_its_policy_seed():
    from vlascope_gym.agents import ScriptedAgent
    from vlascope_gym.commands.train import _trained_agent

    store_agent = {**ScriptedAgent(seed=5).identity, "seed": 5}
    assert _trained_agent(store_agent) == ScriptedAgent(seed=0).identity
    assert _trained_agent({}) is None and _trained_agent({"name": 3}) is None


def test_the_threshold_is_the_conformal_quantile_of_held_out_successes(trained):
    _, store, models, out, _ = trained
    with pytest.warns(UserWarning, match="garbage"):
        ds = RolloutDataset(store)
    cv = scoring.cross_validate(ds, scoring.VLAScope(n_components=N_COMPONENTS))
    expected = calibrate_alarm(cv.predictions, alpha=0.2, steps=(10, 50))
    alarm = scoring.load(models).manifest["alarm"]
    assert alarm["threshold"] == pytest.approx(expected.threshold_, abs=1e-12)
    n_success = sum(p.success for p in cv.predictions if p.is_ood)
    assert alarm["n"] == expected.n_ == n_success
    # successes that ran: their running maximum exceeds the threshold for at most ~alpha
    rates = cross_conformal_rates(cv.predictions, alpha=0.2, steps=(10, 50))
    assert f"{rates['n_success_alarmed']}/{rates['n_success']}" in out
    assert f"{rates['n_failure_alarmed']}/{rates['n_failure']}" in out


def test_the_bundle_is_the_model_fitted_on_every_rollout(trained):
    _, store, models, _, _ = trained
    with pytest.warns(UserWarning):
        ds = RolloutDataset(store)
    direct = scoring.VLAScope(n_components=N_COMPONENTS).fit(ds)
    scorer = scoring.load(models)
    r = ds[40]
    ood = scorer.characterize(r.z0)
    assert ood.score == pytest.approx(direct.characterize(r.z0).score, abs=1e-9)
    session = scorer.session(ood)
    risks = [session.update(c, h) for c, h in zip(r.commands, r.representations, strict=True)]
    np.testing.assert_allclose(risks[9:], direct.predict_risk(r, ood.type)[9:], atol=1e-9)


def test_it_prints_counts_per_task_and_type_and_the_success_rate(trained):
    _, _, _, out, err = trained
    assert "skipped 1 invalid rollout file(s): t01-id-garbage.h5" in err
    lines = out.splitlines()
    header = next(line for line in lines if line.startswith("task"))
    for column in ("id", "background", "robot", "total"):
        assert column in header
    assert any(line.startswith("0 ") and "6 (" in line for line in lines)
    assert any(line.startswith("all ") and "81 (" in line for line in lines)
    assert "success rate: in-distribution" in out and "shifted" in out
    assert "conformal alarm: threshold" in out and "Traceback" not in err


def test_bad_input(tmp_path, capsys):
    write_store(tmp_path / "one", only_task(small_rollouts(), 2))
    rc, _, err = run_cli(["train", str(tmp_path / "one"), "--out", str(tmp_path / "m")], capsys)
    assert rc == 2 and "at least 3 tasks" in err and "Traceback" not in err
    assert not (tmp_path / "m").exists()
    rc, _, err = run_cli(["train", str(tmp_path / "none"), "--out", str(tmp_path / "m")], capsys)
    assert rc == 2 and "no such directory" in err
    rc, _, err = run_cli(
        ["train", str(tmp_path / "one"), "--out", str(tmp_path / "m"), "--alpha", "0"], capsys
    )
    assert rc == 2 and "alpha must be in (0, 1)" in err


def test_type_gates_from_the_command_line(tmp_path, capsys):
    store = write_store(tmp_path / "store", small_rollouts())
    out = tmp_path / "models"
    rc, _, err = run_cli(
        ["train", str(store), "--out", str(out), *ARGS, "--type-gate", "language=0.5"], capsys
    )
    assert rc == 0, err
    assert json.loads((out / "manifest.json").read_text())["type_gates"] == {"language": 0.5}
    assert scoring.load(out).type_gates == {"language": 0.5}
    for bad, message in (
        ("weather=0.5", "unknown shift types ['weather']"),
        ("language", "pass TYPE=P"),
        ("language=high", "pass TYPE=P"),
        ("language=2", "must be a probability in [0, 1]"),
    ):
        rc, _, err = run_cli(
            ["train", str(store), "--out", str(tmp_path / "m2"), "--type-gate", bad], capsys
        )
        assert rc == 2 and message in err and "Traceback" not in err, err
        assert not (tmp_path / "m2").exists()


def test_risk_rollouts_from_the_command_line(tmp_path, capsys, trained):
    rollouts = small_rollouts()
    store = write_store(tmp_path / "store", rollouts)
    out = tmp_path / "models"
    rc, stdout, err = run_cli(
        ["train", str(store), "--out", str(out), *ARGS, "--risk-rollouts", "all"], capsys
    )
    assert rc == 0, err
    manifest = json.loads((out / "manifest.json").read_text())
    paper = json.loads((trained[2] / "manifest.json").read_text())
    assert manifest["params"]["risk_rollouts"] == "all"
    assert paper["params"]["risk_rollouts"] == "ood"
    used = manifest["training_summary"]["risk_rollouts_used"]
    assert used == sum(r.T > 10 for r in rollouts) > paper["training_summary"]["risk_rollouts_used"]
    assert f"risk predictor on {used} rollouts, in-distribution included" in stdout
    with pytest.raises(SystemExit) as exit_info:
        run_cli(
            ["train", str(store), "--out", str(tmp_path / "m2"), "--risk-rollouts", "id"], capsys
        )
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and "--risk-rollouts: invalid choice: 'id'" in err
    assert not (tmp_path / "m2").exists()


def test_select_and_recalibrate_fit_the_chosen_candidate_and_fold_platt_in(tmp_path, capsys):
    from vlascope_gym.cli import main
    from vlascope_gym.scoring import VLAScope, cross_validate
    from vlascope_gym.scoring.recalibration import fit_platt
    from vlascope_gym.scoring.selection import default_grid, select_variant

    rollouts = small_rollouts(n_tasks=4)
    store = write_store(tmp_path / "store", rollouts)
    rc = main(
        ["train", str(store), "--out", str(tmp_path / "m"), *ARGS, "--select", "--recalibrate"]
    )
    assert rc == 0, capsys.readouterr().err
    manifest = json.loads((tmp_path / "m" / "manifest.json").read_text())
    grid = default_grid(VLAScope(n_components=N_COMPONENTS))
    choice = select_variant(RolloutDataset(store), grid)
    assert manifest["metadata"]["selection"]["best"] == choice.best
    chosen = grid[choice.best]
    assert manifest["risk"]["type_encoding"] == chosen.type_encoding
    assert manifest["risk"]["n_components"] == chosen.n_components
    # fitted on the prefixes of the alarm's window (--alarm-steps 10 50), where decisions are made
    held_out = cross_validate(RolloutDataset(store), chosen).predictions
    platt = fit_platt(held_out, 10, last_step=50)
    assert manifest["metadata"]["recalibration"]["a"] == pytest.approx(platt.a_, abs=1e-9)
    assert fit_platt(held_out, 10).a_ != pytest.approx(platt.a_, abs=1e-6)
    # The bundle's risks are the plain refit's risks through that Platt map.
    plain = chosen.fit(RolloutDataset(store))
    scorer = scoring.load(tmp_path / "m")
    r = next(r for r in rollouts if r.is_ood and r.T > 20)
    ood = scorer.characterize(r.z0)
    session = scorer.session(ood)
    got = [session.update(c, h) for c, h in zip(r.commands, r.representations, strict=True)]
    want = platt.transform(plain.predict_risk(r, ood.type, ood.type_probs, ood.score))
    np.testing.assert_allclose(got[9:-1], want[9:-1], rtol=0, atol=1e-9)
