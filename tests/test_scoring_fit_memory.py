"""The memory-bounded fit (issue 20) fits bit for bit what the straightforward fit fits.

The fit keeps ``z0`` in float32, stores the PCA rows in blocks that a one-off fit drops as
it copies them, standardises and centres in place and computes variances block by block.
Each test compares against the plain computation: whole-set copies, float64 everywhere.
"""

import numpy as np
import pytest

from vlascope_gym.scoring.aggregation import Aggregation
from vlascope_gym.scoring.characterizer import make_binary_classifier
from vlascope_gym.scoring.features import action_feature_prefixes
from vlascope_gym.scoring.model import VLAScope
from vlascope_gym.scoring.pca_rows import PcaRows
from vlascope_gym.scoring.prepared import PreparedRollouts
from vlascope_gym.scoring.risk import HEAD_DIM, fit_risk_classifier, pca_prefixes
from vlascope_gym.scoring.rollout import Rollout
from vlascope_gym.scoring.scaler import CHUNK_ROWS, FastStandardScaler
from vlascope_gym.scoring.synthetic import make_synthetic_rollouts

# d_h = 600 > 500: scikit-learn's PCA takes its randomized solver, as at the paper's scale
SET = dict(n_tasks=3, n_id=3, n_ood=3, d_model=16, d_h=600, budget=40, seed=1)


@pytest.fixture(scope="module", params=["float16", "float32"])
def rollouts(request):
    return make_synthetic_rollouts(**SET, dtype=getattr(np, request.param)).materialize()


@pytest.fixture(scope="module")
def model(rollouts):
    return VLAScope(n_components=8).fit(rollouts)


def test_representation_transform_equals_a_fit_on_copies(rollouts, model):
    # The old way: every PCA row in one float64 matrix, S_h and the PCA copying it.
    rows = []
    for r in rollouts:
        if r.is_ood and r.T > 10:
            steps = pca_prefixes(r.T, 10, 8)
            H = r.representations[9 : steps.max()].astype(np.float64)
            rows.append(Aggregation().prefixes(H)[steps - 10])
    X = np.zeros((sum(map(len, rows)), HEAD_DIM + SET["d_h"]))
    X[:, HEAD_DIM:] = np.vstack(rows)
    ct = model._risk_layout(SET["d_h"]).column_transformer(0).fit(X)
    ref = ct.named_transformers_["representation"]
    ours = model.risk_pipeline_.named_steps["features"].named_transformers_["representation"]
    assert ours.named_steps["pca"]._fit_svd_solver == "randomized"
    for step, attrs in [("scale", ("mean_", "scale_")), ("pca", ("mean_", "components_"))]:
        for attr in attrs:
            np.testing.assert_array_equal(
                getattr(ours.named_steps[step], attr), getattr(ref.named_steps[step], attr)
            )
    # fitted in place, but the fitted pipeline copies like any scikit-learn pipeline
    assert ours.named_steps["scale"].copy and ours.named_steps["pca"].copy
    raw = X[:3].copy()
    model.risk_pipeline_.predict_proba(raw)
    np.testing.assert_array_equal(raw, X[:3])


def test_characterizer_and_risk_classifier_equal_fits_on_float64_copies(rollouts, model):
    Z = np.stack([r.z0 for r in rollouts]).astype(np.float64)
    is_ood = np.array([r.is_ood for r in rollouts])
    ref = make_binary_classifier(SET["d_model"], random_state=0).fit(Z, is_ood.astype(int))
    np.testing.assert_array_equal(model.ood_classifier_[-1].coef_, ref[-1].coef_)

    features = model.risk_params_.features
    X, y, w = [], [], []
    for r in rollouts:
        if r.is_ood and r.T > 10:
            t = features.layout.type_row(model.training_types_[r.rollout_id])
            Xi = features.prefix_features(
                t, action_feature_prefixes(r.commands), r.representations
            )[:-1]
            X.append(Xi)
            y.append(np.full(len(Xi), int(r.failed)))
            w.append(np.full(len(Xi), 1.0 / len(Xi)))
    X = np.vstack(X)
    before = X.copy()
    scale, clf = fit_risk_classifier(
        X, np.concatenate(y), np.concatenate(w), C=1.0, tol=1e-4, max_iter=3000
    )
    np.testing.assert_array_equal(X, before)  # overwrite=False leaves the input alone
    np.testing.assert_array_equal(model.risk_pipeline_[-1].coef_, clf.coef_)
    np.testing.assert_array_equal(model.risk_pipeline_.named_steps["scale"].scale_, scale.scale_)
    assert model.risk_pipeline_.named_steps["scale"].copy
    assert set(model.training_summary_["stage_seconds"]) == {
        "representation_transform",
        "characterizer",
        "risk_classifier",
    }


def test_fit_prepared_keeps_the_prepared_rows_and_equals_fit(rollouts, model):
    m = VLAScope(n_components=8)
    prep = m.prepare(rollouts)
    m.fit_prepared(prep, np.arange(len(prep)))
    again = VLAScope(n_components=8).fit_prepared(prep, np.arange(len(prep)))
    for fitted in (m, again):
        np.testing.assert_array_equal(fitted.risk_params_.coef, model.risk_params_.coef)
        np.testing.assert_array_equal(
            fitted.type_classifier_[-1].coef_, model.type_classifier_[-1].coef_
        )


def test_z0_is_kept_in_the_narrowest_exact_dtype(rollouts):
    prep = PreparedRollouts.build(rollouts, k_min=10, n_pca_prefixes=8)
    assert prep.z0.dtype == np.float32
    np.testing.assert_array_equal(prep.z0_rows([2, 0]), [rollouts[2].z0, rollouts[0].z0])
    assert prep.z0_rows([1]).dtype == np.float64
    # one float64 z0 that float32 cannot hold: the whole matrix goes float64, exactly
    fine = rollouts[1].z0.astype(np.float64) + 1e-12
    fields = {k: getattr(rollouts[1], k) for k in Rollout.__dataclass_fields__}
    mixed = [rollouts[0], Rollout(**{**fields, "z0": fine}), *rollouts[2:]]
    prep = PreparedRollouts.build(mixed, k_min=10, n_pca_prefixes=8)
    assert prep.z0.dtype == np.float64
    np.testing.assert_array_equal(prep.z0[1], fine)
    np.testing.assert_array_equal(prep.z0[0], rollouts[0].z0)


@pytest.mark.parametrize("block_rows", [5, 100])  # straddled blocks; blocks of 64, 64, 100
def test_pca_rows_across_blocks_and_consumed(block_rows):
    rng = np.random.default_rng(0)
    store = PcaRows(80, 3, block_bytes=8 * 3 * block_rows)
    data = {}
    for i in range(80):
        if rng.random() < 0.3:
            continue
        data[i] = rng.standard_normal((int(rng.integers(1, 9)), 3))
        store.append(i, data[i])
    store.trim()
    ids = sorted(data)
    for sel in (ids, ids[::3], ids[4:7]):
        M = store.matrix(sel, head=2)
        np.testing.assert_array_equal(M[:, 2:], np.vstack([data[i] for i in sel]))
        assert not M[:, :2].any()
    assert store.counts.sum() == store.n_rows == sum(map(len, data.values()))
    M = store.matrix(ids[::2], head=1, consume=True)
    np.testing.assert_array_equal(M[:, 1:], np.vstack([data[i] for i in ids[::2]]))
    with pytest.raises(ValueError, match="consumed by an earlier fit"):
        store.matrix(ids, head=0)
    with pytest.raises(ValueError, match="ascending"):
        PcaRows(2, 1).matrix([1, 0], head=0)


def test_blockwise_variance_is_bit_identical():
    rng = np.random.default_rng(3)
    for n in (1, CHUNK_ROWS, CHUNK_ROWS + 1, 3 * CHUNK_ROWS + 17):
        X = rng.normal(2.0, 3.0, size=(n, 7))
        s = FastStandardScaler().fit(X)
        np.testing.assert_array_equal(s.mean_, X.mean(axis=0))
        np.testing.assert_array_equal(s.var_, np.mean((X - X.mean(axis=0)) ** 2, axis=0))
        w = rng.uniform(0.1, 2.0, size=n)
        sw = FastStandardScaler().fit(X, sample_weight=w)
        mean = (w @ X) / w.sum()
        np.testing.assert_array_equal(sw.var_, (w @ (X - mean) ** 2) / w.sum())


def test_current_step_rows_are_kept_in_the_representations_dtype(rollouts):
    aggs = (Aggregation("cumulative"), Aggregation("current"))
    prep = PreparedRollouts.build(rollouts, k_min=10, aggregations=aggs, n_pca_prefixes=8)
    assert prep.subset(aggs[0]).dtype == np.float64
    assert prep.subset(aggs[1]).dtype == rollouts[0].representations.dtype
    ood = [i for i, r in enumerate(rollouts) if r.is_ood and r.T > 10]
    r = rollouts[ood[1]]
    steps = pca_prefixes(r.T, 10, 8)
    expected = r.representations[steps - 1].astype(np.float64)
    np.testing.assert_array_equal(prep.subset(aggs[1]).matrix(ood[1:2], head=0), expected)
    fitted = VLAScope(n_components=8, aggregation="current").fit_prepared(
        prep, np.arange(len(prep))
    )
    wide = PcaRows(len(rollouts), SET["d_h"])  # the same rows stored in float64
    for i in ood:
        wide.append(i, prep.subset(aggs[1]).matrix([i], head=0))
    prep.subsets[aggs[1]] = wide
    again = VLAScope(n_components=8, aggregation="current").fit_prepared(prep, np.arange(len(prep)))
    np.testing.assert_array_equal(fitted.risk_params_.coef, again.risk_params_.coef)


def test_a_row_the_narrow_dtype_cannot_hold_widens_the_store():
    store = PcaRows(2, 2, dtype=np.float16)
    store.append(0, np.array([[0.5, 1.0]]))
    store.append(1, np.array([[0.1, 2.0]]))  # 0.1 is not a float16
    assert store.dtype == np.float64
    np.testing.assert_array_equal(store.matrix([0, 1], head=0), [[0.5, 1.0], [0.1, 2.0]])
