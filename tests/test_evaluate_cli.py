"""`vlascope evaluate` on small real stores: every table, the core's numbers, plots, reruns,
bad input."""

from __future__ import annotations

import contextlib
import io
import json
import math
import warnings

import numpy as np
import pytest
from PIL import Image
from store_builders import (
    N_COMPONENTS,
    add_garbage_file,
    add_other_dimension_file,
    all_succeed,
    damage_representations,
    first_shifted_file,
    only_task,
    run_cli,
    small_rollouts,
    write_store,
)

from vlascope_gym.baselines.cosine_nn import cosine_nn_cross_validate
from vlascope_gym.cli import main
from vlascope_gym.data import RolloutDataset, StoreManifest
from vlascope_gym.report import evaluation, plots, tables
from vlascope_gym.scoring import VLAScope, cross_validate
from vlascope_gym.scoring.conformal import calibrate_alarm

ARGS = ["--n-components", str(N_COMPONENTS)]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A store with one file of other dimensions, one garbage file, one damaged array."""
    tmp = tmp_path_factory.mktemp("evaluate")
    path = write_store(tmp / "store", small_rollouts())
    add_other_dimension_file(path, tmp)
    add_garbage_file(path)
    damaged = first_shifted_file(path)
    damage_representations(damaged)
    return path, damaged


@pytest.fixture(scope="module")
def evaluated(store, tmp_path_factory):
    path, _ = store
    out = tmp_path_factory.mktemp("report")
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(["evaluate", str(path), "--out", str(out), *ARGS])
    return rc, out, err.getvalue()


@pytest.fixture(scope="module")
def clean(store):
    """The store's valid rollouts, and the core's cross-validation of them."""
    path, damaged = store
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = RolloutDataset(path)
    ds = ds.select([info.path != damaged for info in ds.info])
    return ds, cross_validate(ds, VLAScope(n_components=N_COMPONENTS))


def _close(a, b, path="") -> None:
    """Recursive equality of JSON-like values, floats to 1e-9."""
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert math.isclose(a, b, rel_tol=0, abs_tol=1e-9), (path, a, b)
    else:
        assert a == b, (path, a, b)


def test_bad_files_are_skipped_by_name_and_the_rest_evaluated(evaluated, store):
    rc, out, err = evaluated
    path, damaged = store
    assert rc == 0, err
    assert "t00-id-wide.h5: representations have d_h = 48, dataset.json says 32" in err
    assert "t01-id-garbage.h5" in err and "Traceback" not in err
    assert f"skipping {damaged.name}" in err and "damaged" in err
    report = json.loads((out / "report.json").read_text())
    assert len(report["data"]["skipped"]) == 3
    assert report["data"]["n_rollouts"] == 3 * (6 + 7 * 3) - 1


def test_every_table_group_is_in_the_report(evaluated):
    _, out, _ = evaluated
    md = (out / "report.md").read_text()
    for title in (
        "## 1. OOD characterizer",
        "## 2. Failure risk at fixed steps",
        "## 3. Progress-based evaluation",
        "## 4. Ever-alarm and the gate",
        "## 5. Ablations",
        "## 6. Aggregation strategies",
        "## 7. Per-type failure rates and the conformal alarm",
    ):
        assert title in md
    r = json.loads((out / "report.json").read_text())
    assert [x["step"] for x in r["risk"]] == [10, 30, 60, 90, 120, 160, 200, 219]
    assert [x["fraction"] for x in r["progress"]] == [0.25, 0.5, 0.75, 1.0]
    assert [x["label"] for x in r["ablations"]] == [v.label for v in evaluation.ABLATIONS]
    assert [x["name"] for x in r["aggregations"]] == ["cumulative", "current", "ema", "window"]
    assert all(x["mean_abs_risk_change"] > 0 for x in r["aggregations"])
    assert set(r["failure_rates"]) == {"id", *evaluation.SHIFT_TYPES}
    assert r["ood"]["cosine_nn"]["roc_auc"] is not None
    for label in ("Background", "Robot", "w/o Gripper features", "Window mean", "Threshold"):
        assert label in md
    assert "| 60 |" in md and "Macro-F1" in md and "--" in md  # step 219: undefined AUC


def test_the_report_states_the_gate_it_evaluated(evaluated):
    _, out, _ = evaluated
    assert "gate d(z0) > 0.5; type classification" in (out / "report.md").read_text()
    r = json.loads((out / "report.json").read_text())
    r["settings"]["model"]["type_gates"] = {"language": 0.5}
    assert tables.gate_rule(r) == "d(z0) > 0.5 or p(language) > 0.5"
    assert "gate d(z0) > 0.5 or p(language) > 0.5; type" in tables.ood_table(r)


def test_numbers_are_the_scoring_cores(evaluated, clean):
    _, out, _ = evaluated
    ds, cv = clean
    r = json.loads((out / "report.json").read_text())
    ood = {k: v for k, v in r["ood"].items() if k != "cosine_nn"}
    _close(ood, json.loads(json.dumps(cv.ood)))
    _close(r["risk"], [cv.risk_at(k) for k in cv.checkpoints])
    _close(r["progress"], [cv.progress_at(f) for f in cv.progress_fractions])
    _close(r["alarms"]["ever"], cv.alarms_by(60))
    _close(r["alarms"]["gated"], cv.risk_at(60, gated=True))
    full = next(x for x in r["ablations"] if x["name"] == "full")
    assert full["roc_auc"] == pytest.approx(cv.risk_at(60)["roc_auc"], abs=1e-9)
    assert r["aggregations"][0]["mean_abs_risk_change"] == pytest.approx(cv.risk_change())
    alarm = calibrate_alarm(cv.predictions, alpha=0.1, steps=(10, 60))
    assert r["conformal"]["threshold"] == pytest.approx(alarm.threshold_, abs=1e-12)
    assert r["conformal"]["n"] == alarm.n_
    # the cosine baseline is the baselines package's own leave-one-task-out
    assert r["ood"]["cosine_nn"]["roc_auc"] == pytest.approx(
        cosine_nn_cross_validate(list(ds))["roc_auc"]
    )
    n_fail = sum(not x.success for x in ds.info if x.category == "camera")
    assert r["failure_rates"]["camera"]["n_failure"] == n_fail


def test_an_ablation_is_its_own_cross_validation(evaluated, clean):
    _, out, _ = evaluated
    ds, _ = clean
    r = json.loads((out / "report.json").read_text())
    cv = cross_validate(
        ds, VLAScope(n_components=N_COMPONENTS, features=("type", "actions")), checkpoints=(60,)
    )
    row = next(x for x in r["ablations"] if x["name"] == "no_representation")
    same = next(x for x in r["ablations"] if x["name"] == "actions_type")
    for key in ("roc_auc", "tpr", "fpr", "f1"):
        assert row[key] == pytest.approx(cv.risk_at(60)[key], abs=1e-9)
        assert same[key] == row[key]


def test_plots_are_written_and_linked(evaluated):
    _, out, _ = evaluated
    md = (out / "report.md").read_text()
    for name in plots.FIGURES.values():
        with Image.open(out / name) as im:
            assert im.format == "PNG" and im.size[0] > 300 and im.size[1] > 200
            # not a blank canvas: many distinct colours were drawn
            pixels = np.asarray(im.convert("RGB")).reshape(-1, 3)[::7]
            assert len(set(map(tuple, pixels.tolist()))) > 20
        assert f"]({name})" in md
    preds = json.loads((out / "predictions.json").read_text())
    assert len(preds) == 3 * (6 + 7 * 3) - 1 and "risks" in preds[0]


def test_a_rerun_writes_the_same_bytes(evaluated, store, tmp_path, capsys):
    _, out, _ = evaluated
    path, _ = store
    rc, _, err = run_cli(["evaluate", str(path), "--out", str(tmp_path), *ARGS], capsys)
    assert rc == 0, err
    names = ["report.json", "report.md", *plots.FIGURES.values(), "predictions.json"]
    for name in names:
        assert (tmp_path / name).read_bytes() == (out / name).read_bytes(), name
    assert "total" in json.loads((tmp_path / "timing.json").read_text())


def test_baselines_extend_the_report(evaluated, clean, tmp_path):
    """The extension point: baseline results add a table and ROC-AUC-vs-step lines."""
    from vlascope_gym.baselines.protocol import evaluate_baselines

    _, out, _ = evaluated
    ds, _ = clean
    r = json.loads((out / "report.json").read_text())
    baselines = evaluate_baselines(
        list(ds), ["logistic-actions"], seeds=(0,), latency=False, progress=False
    )
    evaluation.add_baselines(r, baselines.results.values())
    (entry,) = r["baselines"]
    assert entry["label"] == "Logistic: actions"
    assert entry["roc_auc"]["60"] == pytest.approx(
        baselines["logistic-actions"].roc_auc_at(60)["mean"]
    )
    assert len(entry["curve"]) == len(r["curves"]["roc_auc_by_step"]["steps"])
    md = tables.to_markdown(r, plots.FIGURES)
    assert "## Failure-risk baselines" in md and "| Logistic: actions |" in md
    plots.roc_auc_by_step(r, tmp_path / "with_baselines.png")
    plain = np.asarray(Image.open(out / plots.FIGURES["roc_auc_by_step"]).convert("RGB"))
    extra = np.asarray(Image.open(tmp_path / "with_baselines.png").convert("RGB"))
    assert plain.shape == extra.shape and (plain != extra).any()


# -- bad input ------------------------------------------------------------------------------


def _evaluate(path, tmp_path, capsys):
    return run_cli(["evaluate", str(path), "--out", str(tmp_path / "out"), *ARGS], capsys)


def test_empty_store(tmp_path, capsys):
    StoreManifest(z0_dim=32, representation_dim=32).save(tmp_path)
    rc, _, err = _evaluate(tmp_path, tmp_path, capsys)
    assert rc == 2 and "holds no valid rollouts" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_missing_or_foreign_directory(tmp_path, capsys):
    rc, _, err = _evaluate(tmp_path / "nowhere", tmp_path, capsys)
    assert rc == 2 and "no such directory" in err
    rc, _, err = _evaluate(tmp_path, tmp_path, capsys)
    assert rc == 2 and "is not a rollout store" in err


def test_one_task(tmp_path, capsys):
    write_store(tmp_path / "s", only_task(small_rollouts(), 1))
    rc, _, err = _evaluate(tmp_path / "s", tmp_path, capsys)
    assert rc == 2 and "rollouts of 1 task(s) ([1])" in err and "at least 3 tasks" in err


def test_one_outcome(tmp_path, capsys):
    write_store(tmp_path / "s", all_succeed(small_rollouts()))
    rc, _, err = _evaluate(tmp_path / "s", tmp_path, capsys)
    assert rc == 2 and "succeeded; the risk predictor needs both outcomes" in err


def test_only_bad_files(tmp_path, capsys):
    path = write_store(tmp_path / "s", small_rollouts(n_tasks=1, n_id=1, n_ood=0))
    for f in path.glob("*.h5"):
        f.write_bytes(b"garbage")
    rc, _, err = _evaluate(path, tmp_path, capsys)
    assert rc == 2 and "holds no valid rollouts" in err and "skipped 1 invalid" in err


def test_bad_options(store, tmp_path, capsys):
    path, _ = store
    rc, _, err = run_cli(["evaluate", str(path), "--out", str(tmp_path), "--alpha", "1.5"], capsys)
    assert rc == 2 and "alpha must be in (0, 1)" in err
    (tmp_path / "file").write_text("x")
    rc, _, err = run_cli(["evaluate", str(path), "--out", str(tmp_path / "file")], capsys)
    assert rc == 2 and "is a file" in err
    rc, _, err = run_cli(
        ["evaluate", str(path), "--out", str(tmp_path), "--alarm-steps", "5", "60"], capsys
    )
    assert rc == 2 and "k_min = 10 <= first" in err
