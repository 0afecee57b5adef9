"""Leave-one-task-out cross-validation: it learns, its metrics are scikit-learn's, no leakage."""

import json
import math

import numpy as np
import pytest
from sklearn.compose import ColumnTransformer
from sklearn.metrics import f1_score, roc_auc_score
from sklearn.pipeline import Pipeline

from vlascope_gym.scoring import metrics
from vlascope_gym.scoring.model import VLAScope
from vlascope_gym.scoring.rollout import Rollout
from vlascope_gym.scoring.synthetic import make_synthetic_rollouts
from vlascope_gym.scoring.validation import cross_validate

DATA = dict(n_tasks=4, n_id=10, n_ood=5, d_model=32, d_h=64, budget=80, seed=0, shift_strength=2.0)
CHECKPOINTS = (10, 20, 30, 40, 60, 79)


@pytest.fixture(scope="module")
def rollouts():
    return make_synthetic_rollouts(**DATA).materialize()


@pytest.fixture(scope="module")
def report(rollouts):
    return cross_validate(
        rollouts, VLAScope(n_components=8), checkpoints=CHECKPOINTS, gated_step=30
    )


def test_it_learns_on_held_out_tasks(report):
    assert report.ood["roc_auc"] > 0.85
    assert report.ood["type_accuracy"] > 0.6 and report.ood["type_macro_f1"] > 0.6
    assert report.risk_at(30)["roc_auc"] > 0.7
    assert report.progress_at(0.5)["roc_auc"] > 0.8
    assert report.progress_at(1.0)["roc_auc"] > report.risk_at(10)["roc_auc"]
    assert [f["task_id"] for f in report.folds] == [0, 1, 2, 3]


def test_shuffled_outcomes_teach_nothing(rollouts):
    rng = np.random.default_rng(0)
    labels = rng.permutation([r.success for r in rollouts])
    shuffled = [_replace(r, success=bool(s)) for r, s in zip(rollouts, labels, strict=True)]
    null = cross_validate(shuffled, VLAScope(n_components=8), checkpoints=(20,), gated_step=20)
    assert null.risk_at(20)["roc_auc"] < 0.65


def test_risk_metrics_are_sklearns_on_the_pooled_predictions(report):
    preds = [p for p in report.predictions if p.is_ood and p.T > 30]
    y = np.array([p.label for p in preds])
    p30 = np.array([p.risks[29] for p in preds])
    got = report.risk_at(30)
    assert got["n_failure"] == y.sum() and got["n_success"] == (1 - y).sum()
    assert got["roc_auc"] == pytest.approx(roc_auc_score(y, p30))
    alarm = p30 >= 0.5
    assert got["tpr"] == pytest.approx(alarm[y == 1].mean())
    assert got["fpr"] == pytest.approx(alarm[y == 0].mean())
    assert got["f1"] == pytest.approx(f1_score(y, alarm))
    gated = report.risk_at(30, gated=True)
    assert gated["n_success"] + gated["n_failure"] == sum(p.gate for p in preds)


def test_undefined_metrics_are_none(report):
    last = report.risk_at(79)  # only failures run the whole budget of 80
    assert last["n_success"] == 0 and last["n_failure"] > 0
    assert last["roc_auc"] is None and last["fpr"] is None
    assert last["tpr"] is not None and last["f1"] is not None
    assert metrics.roc_auc([1, 1], [0.1, 0.2]) is None
    assert metrics.tpr([0, 0], [1, 0]) is None
    assert metrics.fpr([1, 1], [1, 0]) is None
    assert metrics.f1([0, 0], [0, 0]) is None
    assert metrics.f1([0, 0], [1, 0]) == 0.0
    assert metrics.type_report([], [], ("camera",))["type_accuracy"] is None


def test_progress_alarms_and_risk_change_follow_their_definitions(report):
    ood = [p for p in report.predictions if p.is_ood]
    steps = [math.floor(0.25 * (p.T - 1)) for p in ood]
    scored = [(p, k) for p, k in zip(ood, steps, strict=True) if k >= 10]
    got = report.progress_at(0.25)
    assert got["n_unscored"] == len(ood) - len(scored)
    y = [p.label for p, _ in scored]
    assert got["roc_auc"] == pytest.approx(roc_auc_score(y, [p.risks[k - 1] for p, k in scored]))

    ever = np.array([np.any(p.risks[9 : min(40, p.T - 1)] >= 0.5) for p in ood])
    y = np.array([p.label for p in ood])
    alarms = report.alarms_by(40)
    assert alarms["n_failure_alarmed"] == ever[y == 1].sum()
    assert alarms["recall"] == pytest.approx(ever[y == 1].mean())
    assert alarms["false_alarm_fraction"] == pytest.approx(ever[y == 0].mean())

    diffs = np.concatenate([np.abs(np.diff(p.risks[9 : p.T - 1])) for p in ood])
    assert report.risk_change() == pytest.approx(diffs.mean())


def test_predictions_and_to_dict(report):
    for p in report.predictions:
        if p.is_ood:
            assert p.risks.shape == (p.T,)
            assert np.isnan(p.risks[:9]).all() and np.isnan(p.risks[-1])
            assert np.isfinite(p.risks[9 : p.T - 1]).all()
        else:
            assert p.risks is None
        assert p.type_probs.shape == (7,) and abs(p.type_probs.sum() - 1) < 1e-9
    d = report.to_dict()
    text = json.dumps(d, allow_nan=False)
    assert [r["step"] for r in d["risk"]] == list(CHECKPOINTS)
    assert [p["fraction"] for p in d["progress"]] == [0.25, 0.5, 0.75, 1.0]
    assert d["gated"]["step"] == 30 and d["params"]["n_components"] == 8
    first = d["predictions"][
        report.predictions.index(next(p for p in report.predictions if p.is_ood))
    ]
    assert set(first) >= {
        "rollout_id",
        "task_id",
        "category",
        "predicted_type",
        "ood_score",
        "label",
        "T",
        "risks",
    }
    assert "NaN" not in text


def test_bad_arguments(rollouts):
    with pytest.raises(ValueError, match="checkpoint steps must be >= k_min = 10"):
        cross_validate(rollouts, checkpoints=(5,))
    with pytest.raises(ValueError, match="at least two tasks"):
        cross_validate([r for r in rollouts if r.task_id == 0])
    with pytest.raises(ValueError, match="progress fractions"):
        cross_validate(rollouts, checkpoints=(10,), progress_fractions=(0.0,))


# -- leakage ---------------------------------------------------------------------------


def _replace(r: Rollout, **changes) -> Rollout:
    fields = {k: getattr(r, k) for k in Rollout.__dataclass_fields__}
    fields.update(changes)
    return Rollout(**fields)


def _fitted_state(obj, prefix="") -> dict[str, np.ndarray]:
    """Every fitted array inside a (nested) scikit-learn object."""
    out = {}
    if isinstance(obj, Pipeline):
        for name, step in obj.steps:
            out.update(_fitted_state(step, f"{prefix}{name}."))
    elif isinstance(obj, ColumnTransformer):
        for name, t, _ in obj.transformers_:
            if not isinstance(t, str):
                out.update(_fitted_state(t, f"{prefix}{name}."))
    else:
        for k, v in vars(obj).items():
            if k.endswith("_") and isinstance(v, np.ndarray):
                out[prefix + k] = v
    return out


def _model_state(m: VLAScope) -> dict:
    state = {}
    for name in ("ood_classifier_", "type_classifier_", "risk_pipeline_"):
        state.update(_fitted_state(getattr(m, name), name + "."))
    state["training_types_"] = np.array(sorted(m.training_types_.items()))
    return state


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        a[k].shape == b[k].shape and np.array_equal(a[k], b[k]) for k in a
    )


def test_no_held_out_data_reaches_its_fold():
    data = make_synthetic_rollouts(
        n_tasks=3, n_id=6, n_ood=3, d_model=16, d_h=32, budget=60, seed=5, shift_strength=2.0
    ).materialize()
    rng = np.random.default_rng(1)
    categories = [r.category for r in data if r.task_id == 0]
    rng.shuffle(categories)
    garbage = iter(categories)
    poisoned = [
        _replace(
            r,
            z0=rng.normal(size=r.z0.shape) * 5,
            commands=rng.normal(size=r.commands.shape),
            representations=rng.normal(size=r.representations.shape) * 5,
            success=not r.success,
            category=next(garbage),
        )
        if r.task_id == 0
        else r
        for r in data
    ]
    template = VLAScope(n_components=6)
    kw = dict(checkpoints=(10,), gated_step=10, return_models=True)
    clean, dirty = cross_validate(data, template, **kw), cross_validate(poisoned, template, **kw)

    held_out_0 = _model_state(clean.models[0])
    assert _same(held_out_0, _model_state(dirty.models[0]))  # task 0's data never reached it
    assert not _same(_model_state(clean.models[1]), _model_state(dirty.models[1]))  # sensitive
    direct = VLAScope(n_components=6).fit([r for r in data if r.task_id != 0])
    assert _same(held_out_0, _model_state(direct))

    # task 0's pooled predictions come from that fold's model alone
    fold0 = dirty.models[0]
    for p, r in zip(dirty.predictions, poisoned, strict=True):
        if r.task_id == 0:
            ood = fold0.characterize(r.z0)
            assert p.ood_score == pytest.approx(ood.score, abs=1e-12)
            assert p.predicted_type == ood.type
            if r.is_ood and r.T > 10:
                expected = fold0.predict_risk(r, ood.type)
                np.testing.assert_allclose(p.risks[9 : r.T - 1], expected[9 : r.T - 1], atol=1e-12)
