"""Cross-validating variants together gives what cross-validating each alone gives.

Up to floating-point rounding: projections computed in one matrix product for several
folds and variants may differ from a product per model in the last bit (BLAS picks its
kernels by matrix shape), so risks are compared to 1e-12.
"""

import numpy as np
import pytest

from vlascope_gym.scoring import VLAScope, make_synthetic_rollouts
from vlascope_gym.scoring.validation import cross_validate, cross_validate_variants

DATA = dict(n_tasks=4, n_id=5, n_ood=2, d_model=16, d_h=32, budget=60, seed=3, shift_strength=2.0)


@pytest.fixture(scope="module")
def rollouts():
    return make_synthetic_rollouts(**DATA).materialize()


VARIANTS = {
    "full": VLAScope(n_components=6),
    "no_rep": VLAScope(n_components=6, features=("type", "actions")),
    "no_actions": VLAScope(n_components=6, features=("type", "representation")),
    "ema": VLAScope(n_components=4, aggregation="ema", ema_alpha=0.3),
    "with_id": VLAScope(n_components=6, risk_rollouts="all", type_encoding="joint"),
    "no_gripper": VLAScope(
        n_components=6,
        features=("type", "actions"),
        action_groups=("translation_magnitude", "translation_change"),
    ),
}


def _same_predictions(a, b):
    assert [p.rollout_id for p in a.predictions] == [p.rollout_id for p in b.predictions]
    for p, q in zip(a.predictions, b.predictions, strict=True):
        assert p.ood_score == q.ood_score and p.predicted_type == q.predicted_type
        assert np.array_equal(p.type_probs, q.type_probs)  # Module 1: exactly the same
        assert (p.risks is None) == (q.risks is None)
        if p.risks is not None:
            np.testing.assert_allclose(p.risks, q.risks, rtol=0, atol=1e-12)


@pytest.fixture(scope="module")
def together(rollouts):
    # budget 1 byte: every representation job gets its own pass over the rollouts
    return cross_validate_variants(
        rollouts, VARIANTS, checkpoints=(10, 30), gated_step=30, memory_budget=1
    )


def test_each_variant_equals_its_own_cross_validation(rollouts, together):
    for name in ("full", "ema", "no_gripper", "with_id"):
        alone = cross_validate(rollouts, VARIANTS[name], checkpoints=(10, 30), gated_step=30)
        _same_predictions(together[name], alone)
        assert together[name].risk_at(30) == pytest.approx(alone.risk_at(30), abs=1e-12)
        assert together[name].params == alone.params


def test_memory_budget_changes_passes_not_results(rollouts, together):
    one_pass = cross_validate_variants(rollouts, VARIANTS, checkpoints=(10, 30), gated_step=30)
    for name in VARIANTS:
        _same_predictions(together[name], one_pass[name])


def test_worker_processes_change_nothing_but_speed(rollouts, together):
    parallel = cross_validate_variants(
        rollouts, VARIANTS, checkpoints=(10, 30), gated_step=30, n_jobs=2, return_models=True
    )
    for name in VARIANTS:
        _same_predictions(together[name], parallel[name])
    model = parallel["full"].models[1]
    r = next(r for r in rollouts if r.task_id == 1 and r.is_ood and r.T > 20)
    pred = next(p for p in parallel["full"].predictions if p.rollout_id == r.rollout_id)
    np.testing.assert_allclose(
        model.predict_risk(r, pred.predicted_type)[9 : r.T - 1], pred.risks[9 : r.T - 1]
    )
    assert model.training_summary_["n_rollouts"] == sum(x.task_id != 1 for x in rollouts)


def test_variants_differ_where_their_inputs_do(together):
    full, no_rep = together["full"], together["no_rep"]
    assert [p.ood_score for p in full.predictions] == [p.ood_score for p in no_rep.predictions]
    assert full.risk_at(30)["roc_auc"] != no_rep.risk_at(30)["roc_auc"]
    assert full.models is None


def test_inner_type_classifiers_are_shared_between_folds(rollouts, monkeypatch):
    calls = []
    original = VLAScope._type_classifier

    def counting(self, d_model):
        calls.append(1)
        return original(self, d_model)

    monkeypatch.setattr(VLAScope, "_type_classifier", counting)
    cross_validate(rollouts, VLAScope(n_components=4), checkpoints=(10,), gated_step=10)
    # 4 outer type classifiers + one per pair of held-out tasks (6), not 4 + 4 * 3
    assert len(calls) == 4 + 6


def test_variants_must_share_the_characterizer(rollouts):
    with pytest.raises(ValueError, match="differ in text_weight"):
        cross_validate_variants(
            rollouts, {"a": VLAScope(), "b": VLAScope(text_weight=0.1)}, checkpoints=(10,)
        )
    with pytest.raises(ValueError, match="no model variants"):
        cross_validate_variants(rollouts, {})
    with pytest.raises(TypeError, match="expected VLAScope"):
        cross_validate_variants(rollouts, {"a": object()})
    with pytest.raises(ValueError, match="n_jobs must be a positive integer"):
        cross_validate(rollouts, VLAScope(n_components=4), checkpoints=(10,), n_jobs=0)
