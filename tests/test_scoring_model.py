"""VLAScope fitting, the streaming session's parity with scikit-learn, and bad input."""

import doctest
from collections.abc import Sequence

import numpy as np
import pytest
from sklearn.base import clone

from vlascope_gym.scoring import model as model_module
from vlascope_gym.scoring import session as session_module
from vlascope_gym.scoring.characterizer import make_type_classifier, type_indices
from vlascope_gym.scoring.features import action_features
from vlascope_gym.scoring.model import VLAScope
from vlascope_gym.scoring.risk import pca_prefixes
from vlascope_gym.scoring.rollout import Rollout
from vlascope_gym.scoring.synthetic import make_synthetic_rollouts
from vlascope_gym.taxonomy import SHIFT_TYPES

SMALL = dict(n_tasks=3, n_id=8, n_ood=4, d_model=16, d_h=32, budget=60, seed=0, shift_strength=2.0)


@pytest.fixture(scope="module")
def rollouts():
    return make_synthetic_rollouts(**SMALL).materialize()


@pytest.fixture(scope="module")
def train(rollouts):
    return [r for r in rollouts if r.task_id != 2]


@pytest.fixture(scope="module")
def held_out(rollouts):
    return [r for r in rollouts if r.task_id == 2 and r.is_ood and r.T > 20]


@pytest.fixture(scope="module")
def model(train):
    return VLAScope(n_components=6).fit(train)


def _fitted_arrays(m):
    ct = m.risk_pipeline_.named_steps["features"]
    pca = ct.named_transformers_["representation"].named_steps["pca"]
    return [
        m.ood_classifier_[-1].coef_,
        m.type_classifier_[-1].coef_,
        pca.components_,
        m.risk_pipeline_[-1].coef_,
        m.risk_pipeline_.named_steps["scale"].mean_,
    ]


def test_params_are_sklearn_style():
    m = VLAScope(C=0.5, aggregation="ema")
    assert clone(m).get_params()["C"] == 0.5
    assert m.set_params(n_components=4) is m and m.n_components == 4
    defaults = VLAScope().get_params()
    assert defaults["k_min"] == 10 and defaults["n_components"] == 32 and defaults["C"] == 1.0
    assert defaults["text_weight"] == 0.005 and defaults["n_pca_prefixes"] == 8
    with pytest.raises(ValueError, match="k_min must be an integer >= 2"):
        VLAScope(k_min=1)
    with pytest.raises(ValueError, match="features must be a non-empty subset"):
        VLAScope(features=("type", "pixels"))
    with pytest.raises(ValueError, match="action_groups"):
        VLAScope(action_groups=("gripper", "speed"))
    with pytest.raises(ValueError, match="aggregation must be one of"):
        VLAScope(aggregation="max")
    with pytest.raises(ValueError, match="training_types"):
        VLAScope(training_types="oracle")
    with pytest.raises(ValueError, match="C must be a positive number"):
        VLAScope(C=0)


def test_set_params_is_validated_at_fit(train):
    m = VLAScope().set_params(aggregation="median")
    with pytest.raises(ValueError, match="aggregation must be one of"):
        m.fit(train)


def test_fit_is_reproducible(train, model):
    again = VLAScope(n_components=6).fit(train)
    for a, b in zip(_fitted_arrays(model), _fitted_arrays(again), strict=True):
        np.testing.assert_array_equal(a, b)


def test_fitted_components_follow_the_paper(train, model):
    binary = model.ood_classifier_[-1]
    assert (binary.solver, binary.C, binary.tol, binary.max_iter) == ("liblinear", 1.0, 1e-4, 4000)
    assert binary.class_weight == "balanced"
    d = model.d_model
    Z = np.stack([r.z0 for r in train]).astype(np.float64)
    text = Z[:, d:]
    expected = np.hstack([Z[:, :d], (text - text.mean(0)) / text.std(0) * 0.005])
    np.testing.assert_allclose(model.ood_classifier_[0].transform(Z), expected, atol=1e-12)

    types = model.type_classifier_[-1]
    assert (types.solver, types.max_iter, types.class_weight) == ("lbfgs", 3000, "balanced")
    ood_z = np.stack([r.z0 for r in train if r.is_ood]).astype(np.float64)
    np.testing.assert_allclose(model.type_classifier_.named_steps["scale"].mean_, ood_z.mean(0))

    risk = model.risk_pipeline_[-1]
    assert (risk.solver, risk.C, risk.max_iter, risk.tol) == ("lbfgs", 1.0, 3000, 1e-4)
    assert len(model.risk_params_.layout.names) == 7 + 14 + 6

    # S_h: fitted on the cumulative means at the PCA prefixes of the training OOD rollouts
    means = []
    for r in train:
        if r.is_ood and r.T > 10:
            for k in pca_prefixes(r.T, 10, 8):
                means.append(r.representations[9:k].astype(np.float64).mean(axis=0))
    s_h = model.risk_pipeline_.named_steps["features"].named_transformers_["representation"][0]
    np.testing.assert_allclose(s_h.mean_, np.mean(means, axis=0), atol=1e-10)

    # S_x: weighted by 1 / (T - 10) over prefixes k = 10 .. T-1, with the training types
    X, w = [], []
    for r in train:
        if r.is_ood and r.T > 10:
            risks_x = model.risk_params_.features.prefix_features(
                model.risk_params_.layout.type_row(model.training_types_[r.rollout_id]),
                np.vstack(
                    [
                        np.full(14, np.nan),
                        *(action_features(r.commands[:k]) for k in range(2, r.T + 1)),
                    ]
                ),
                r.representations,
            )[:-1]
            X.append(risks_x)
            w.append(np.full(len(risks_x), 1.0 / (r.T - 10)))
    X, w = np.vstack(X), np.concatenate(w)
    s_x = model.risk_pipeline_.named_steps["scale"]
    np.testing.assert_allclose(s_x.mean_, np.average(X, axis=0, weights=w), atol=1e-9)
    assert model.training_summary_["risk_prefixes"] == len(X)


def test_training_types_come_from_an_inner_leave_one_task_out(train, model):
    ood = [r for r in train if r.is_ood]
    Z = np.stack([r.z0 for r in ood]).astype(np.float64)
    y = type_indices([r.category for r in ood])
    tasks = np.array([r.task_id for r in ood])
    for task in np.unique(tasks):
        clf = make_type_classifier(model.d_model).fit(Z[tasks != task], y[tasks != task])
        held = np.flatnonzero(tasks == task)
        pred = clf.classes_[clf.predict_proba(Z[held]).argmax(axis=1)]
        assert [model.training_types_[ood[i].rollout_id] for i in held] == [
            SHIFT_TYPES[p] for p in pred
        ]
    true = VLAScope(n_components=6, training_types="true").fit(train)
    assert all(true.training_types_[r.rollout_id] == r.category for r in ood)


def test_pca_prefixes():
    assert pca_prefixes(15, 10, 8).tolist() == [10, 11, 12, 13, 14]
    assert pca_prefixes(10, 10, 8).tolist() == []
    p = pca_prefixes(220, 10, 8)
    assert len(p) == 8 and p[0] == 10 and p[-1] == 219
    assert np.ptp(np.diff(p)) <= 1  # evenly spaced up to rounding


CONFIGS = [
    {},
    {"aggregation": "current"},
    {"aggregation": "ema", "ema_alpha": 0.2},
    {"aggregation": "window", "window": 5},
    {"features": ("type", "actions")},
    {"features": ("actions",), "action_groups": ("translation_change", "rotation_magnitude")},
    {"features": ("type", "representation")},
    {"k_min": 5, "n_pca_prefixes": 3},
]


def _config_id(config):
    return ",".join(f"{k}={v}" for k, v in config.items()) or "paper"


@pytest.mark.parametrize("config", CONFIGS, ids=_config_id)
def test_session_equals_sklearn_on_features_recomputed_from_scratch(train, held_out, config):
    m = model_module.VLAScope(n_components=6, **config).fit(train)
    for r in held_out[:3]:
        ood_type = m.characterize(r.z0).type
        session = m.session(ood_type)
        steps = zip(r.commands, r.representations, strict=True)
        streamed = np.array([session.update(c, h) for c, h in steps])
        k_min = m.k_min
        assert np.isnan(streamed[: k_min - 1]).all()
        scratch = [
            m.recompute_risk(ood_type, r.commands[:k], r.representations[:k])
            for k in range(k_min, r.T + 1)
        ]
        np.testing.assert_allclose(streamed[k_min - 1 :], scratch, rtol=0, atol=1e-10)
        np.testing.assert_allclose(m.predict_risk(r, ood_type), streamed, rtol=0, atol=1e-10)


def test_contributions_are_the_exact_logit_difference(model, held_out):
    r = held_out[0]
    session = model.session("camera")
    ref = None
    pipe = model.risk_pipeline_
    beta = pipe[-1].coef_[0] / pipe.named_steps["scale"].scale_
    rep_pipe = pipe.named_steps["features"].named_transformers_["representation"]

    def paper_r(k):
        return rep_pipe.transform(r.representations[9:k].astype(np.float64).mean(0)[None])[0]

    for k in range(1, r.T + 1):
        session.update(r.commands[k - 1], r.representations[k - 1])
        if k == 10:
            ref = session.snapshot()
        if k > 10:
            c = session.contributions()
            assert (c.step_from, c.step_to) == (k - 1, k)
            assert abs(c.total - (c.logit_to - c.logit_from)) < 1e-9
            # Eq. (logit_difference) from the pipeline's own parameters
            s_u, s_v = action_features(r.commands[: k - 1]), action_features(r.commands[:k])
            expected_actions = beta[7:21] * (s_v - s_u)
            np.testing.assert_allclose(list(c.actions.values()), expected_actions, atol=1e-9)
            expected_rep = beta[21:] * (paper_r(k) - paper_r(k - 1))
            np.testing.assert_allclose(c.representation, expected_rep, atol=1e-9)
    long = session.contributions(since=ref)
    assert long.step_from == 10 and long.step_to == r.T
    assert abs(long.total - (session.logit - ref.logit)) < 1e-6
    assert abs(long.total) > 1e-3  # the test would notice a decomposition that is all zeros


def test_contributions_need_two_scored_steps(model, held_out):
    session = model.session("noise")
    r = held_out[0]
    for k in range(10):
        session.update(r.commands[k], r.representations[k])
    with pytest.raises(ValueError, match="two scored steps"):
        session.contributions()


def _bad_updates(model):
    d_h = model.d_h
    good_c, good_h = np.zeros(7), np.zeros(d_h)
    # finite but so large that the representation term would overflow (sum |u_j| > 1 here)
    assert np.abs(model.risk_params_.u).sum() > 1.0
    huge = np.sign(model.risk_params_.u) * 1.7e308
    return [
        ((np.zeros(6), good_h), r"command must have shape \(7,\)"),
        ((np.zeros((7, 1)), good_h), r"command must have shape \(7,\)"),
        (([0, 0, np.nan, 0, 0, 0, 1], good_h), "command must be finite"),
        (([0, 0, 0, np.inf, 0, 0, 1], good_h), "command must be finite"),
        ((good_c, np.zeros(d_h + 1)), rf"representation must have shape \({d_h},\)"),
        ((good_c, np.zeros((1, d_h))), rf"representation must have shape \({d_h},\)"),
        ((good_c, np.full(d_h, np.nan)), "representation must be finite; element 0"),
        ((good_c, np.r_[np.zeros(d_h - 1), -np.inf]), f"element {d_h - 1} is -inf"),
        ((good_c, huge), "far outside the training range"),
        (([0, 0, 1e20, 0, 0, 0, 1], good_h), "command element 2 is 1e.20, far outside"),
        ((good_c, None), "representation is required from step k_min"),
    ]


def test_rejected_updates_leave_the_session_unchanged(model, held_out):
    r = held_out[0]
    session, reference = model.session("light"), model.session("light")
    for k in range(15):
        session.update(r.commands[k], r.representations[k])
        reference.update(r.commands[k], r.representations[k])
    for (command, rep), match in _bad_updates(model):
        before = (session.step, session.risk, session.logit, session.action_features.tolist())
        with pytest.raises(ValueError, match=match):
            session.update(command, rep)
        after = (session.step, session.risk, session.logit, session.action_features.tolist())
        assert after == before
    for k in range(15, r.T):
        assert session.update(r.commands[k], r.representations[k]) == reference.update(
            r.commands[k], r.representations[k]
        )
    assert session.contributions().to_dict() == reference.contributions().to_dict()


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_a_non_finite_value_anywhere_is_rejected(model, value):
    session = model.session("robot")
    for _ in range(12):
        session.update(np.zeros(7), np.ones(model.d_h))
    for j in range(model.d_h):
        h = np.ones(model.d_h)
        h[j] = value
        with pytest.raises(ValueError, match=f"representation must be finite; element {j}"):
            session.update(np.zeros(7), h)
    assert session.step == 12


def test_unknown_type_and_bad_z0(model):
    with pytest.raises(ValueError, match="unknown shift type 'fog'; expected one of background"):
        model.session("fog")
    with pytest.raises(ValueError, match="uses the shift type"):
        model.session(None)
    with pytest.raises(ValueError, match=rf"z0 must have shape \({2 * model.d_model},\)"):
        model.characterize(np.zeros(5))
    with pytest.raises(ValueError, match="z0 must be finite; element 3"):
        model.characterize(np.r_[np.zeros(3), np.nan, np.zeros(2 * model.d_model - 4)])


def test_sessions_are_independent(model, held_out):
    a, b = held_out[0], held_out[1]
    sa, sb = model.session("camera"), model.session("layout")
    interleaved_a, interleaved_b = [], []
    for k in range(min(a.T, b.T)):
        interleaved_a.append(sa.update(a.commands[k], a.representations[k]))
        interleaved_b.append(sb.update(b.commands[k], b.representations[k]))
    alone = model.session("camera")
    alone_a = [alone.update(a.commands[k], a.representations[k]) for k in range(min(a.T, b.T))]
    np.testing.assert_array_equal(interleaved_a, alone_a)
    assert not np.allclose(interleaved_a[10:], interleaved_b[10:])


def test_any_float_layout_of_a_representation_gives_the_same_risks(model, held_out):
    """float32 as a VLA gives it, byte-swapped float32, float64, a strided view, a list."""
    r = held_out[0]
    reps = np.asarray(r.representations, dtype=np.float32)
    forms = {
        "float32": lambda h: h,
        "byte-swapped": lambda h: h.astype(h.dtype.newbyteorder()),
        "float64": lambda h: h.astype(np.float64),
        "strided": lambda h: np.repeat(h, 2)[::2],
        "list": lambda h: h.tolist(),
    }
    risks = {}
    for name, form in forms.items():
        s = model.session("camera")
        risks[name] = [s.update(r.commands[k], form(reps[k])) for k in range(r.T)]
    for name in forms:
        np.testing.assert_allclose(risks[name], risks["float32"], rtol=0, atol=1e-12, err_msg=name)


class CountingSequence(Sequence):
    """A lazy sequence that counts reads and never holds more than one rollout."""

    def __init__(self, source):
        self.source, self.reads = source, 0

    def __len__(self):
        return len(self.source)

    def __getitem__(self, i):
        self.reads += 1
        return self.source[i]


def test_fit_reads_a_lazy_sequence_item_by_item(model):
    lazy = make_synthetic_rollouts(**SMALL)
    subset = [i for i in range(len(lazy)) if lazy._locate(i)[0] != 2]

    class Subset(CountingSequence):
        def __getitem__(self, i):
            self.reads += 1
            return lazy[subset[i]]

    seq = Subset(subset)
    fitted = VLAScope(n_components=6).fit(seq)
    n_ood = sum(1 for i in subset if lazy._locate(i)[1] != "id")
    assert seq.reads <= len(subset) + n_ood  # one pass, plus one per OOD rollout for risk
    for a, b in zip(_fitted_arrays(model), _fitted_arrays(fitted), strict=True):
        np.testing.assert_array_equal(a, b)


def _relabel(r: Rollout, **changes) -> Rollout:
    fields = {k: getattr(r, k) for k in Rollout.__dataclass_fields__}
    fields.update(changes)
    return Rollout(**fields)


def test_fit_refuses_data_it_cannot_learn_from(train):
    only_id = [r for r in train if not r.is_ood]
    with pytest.raises(ValueError, match="all in-distribution"):
        VLAScope(n_components=6).fit(only_id)
    one_type = [r for r in train if r.category in ("id", "camera")]
    with pytest.raises(ValueError, match="at least two shift types"):
        VLAScope(n_components=6).fit(one_type)
    one_task = [r for r in train if r.task_id == 0]
    with pytest.raises(ValueError, match="at least two tasks for the inner leave-one-task-out"):
        VLAScope(n_components=6).fit(one_task)
    all_fail = [_relabel(r, success=False) if r.is_ood else r for r in train]
    with pytest.raises(ValueError, match="needs failed and successful OOD training rollouts"):
        VLAScope(n_components=6).fit(all_fail)
    with pytest.raises(ValueError, match="n_components = 64 exceeds"):
        VLAScope(n_components=64).fit(train)
    with pytest.raises(ValueError, match="rollout_id must be unique"):
        VLAScope(n_components=6).fit([*train, train[0]])
    odd = _relabel(train[3], z0=np.zeros(5))
    with pytest.raises(ValueError, match=f"rollout {train[3].rollout_id}: z0 must have shape"):
        VLAScope(n_components=6).fit([*train[:3], odd, *train[4:]])
    with pytest.raises(TypeError, match="expected scoring.Rollout"):
        VLAScope(n_components=6).fit([*train, {"rollout_id": "x"}])
    with pytest.raises(ValueError, match="no rollouts"):
        VLAScope().fit([])


def test_unfitted_model_says_so():
    with pytest.raises(ValueError, match="not fitted yet"):
        VLAScope().session("camera")


def test_docstring_examples():
    for module in (model_module, session_module):
        assert doctest.testmod(module, extraglobs={"np": np}).failed == 0


def test_calibrated_type_gates_bound_the_in_distribution_share_they_admit(train, model, tmp_path):
    from vlascope_gym.scoring.characterizer import calibrate_type_gates, gate_opens

    assert model.type_gates_ == {}  # the paper's gate alone
    m = VLAScope(n_components=6, type_gates={"language": 0.5}, type_gate_fpr=0.35).fit(train)
    assert list(m.type_gates_) == list(SHIFT_TYPES) and m.type_gates_["language"] == 0.5
    # the training in-distribution inputs the gates were calibrated on: at most 35 % open
    # by a type gate (the union bound over the six calibrated gates, 0.05 each)
    id_z0 = np.stack([r.z0 for r in train if not r.is_ood])
    probs = m.predict_type_proba(id_z0)
    by_type = [gate_opens(-1.0, p, m.ood_threshold, m.type_gates_) for p in probs]
    assert np.mean(by_type) <= 0.35
    # each calibrated gate is its column's conformal order statistic
    expected = calibrate_type_gates(probs, 0.35)
    assert {t: v for t, v in m.type_gates_.items() if t != "language"} == {
        t: v for t, v in expected.items() if t != "language"
    }
    ood = m.characterize(train[-1].z0)
    probs_of = [ood.type_probs[t] for t in SHIFT_TYPES]
    assert ood.gate == gate_opens(ood.score, probs_of, m.ood_threshold, m.type_gates_)
    # the bundle carries the fitted gates, and its manifest's params check accepts them
    from vlascope_gym import scoring

    scorer = scoring.load(m.export(tmp_path / "bundle"))
    assert scorer.type_gates == m.type_gates_
    for r in train[::5]:
        assert scorer.characterize(r.z0).gate == m.characterize(r.z0).gate
    # too few inputs for the level: a gate that never opens
    assert set(calibrate_type_gates(probs[:3], 0.07).values()) == {1.0}


@pytest.mark.parametrize("fpr", [0, 1, 1.5, -0.1, "0.1", True, float("nan")])
def test_type_gate_fpr_must_be_a_fraction(fpr):
    with pytest.raises(ValueError, match="type_gate_fpr must be None or a fraction in"):
        VLAScope(type_gate_fpr=fpr)
