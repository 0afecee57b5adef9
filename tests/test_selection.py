"""Beyond the paper: the probability type input, the inner-LOTO selection, Platt
recalibration folded into the bundle, early abort, ECE and paired bootstrap intervals."""

from __future__ import annotations

import numpy as np
import pytest

from vlascope_gym.report import beyond
from vlascope_gym.scoring import VLAScope, cross_validate
from vlascope_gym.scoring.metrics import paired_bootstrap_auc, paired_bootstrap_difference
from vlascope_gym.scoring.recalibration import PlattScaling, fit_platt, fold_into
from vlascope_gym.scoring.runtime import load
from vlascope_gym.scoring.selection import (
    candidate_grid,
    default_grid,
    held_out_auc,
    nested_selection,
    select_variant,
)
from vlascope_gym.scoring.synthetic import make_synthetic_rollouts
from vlascope_gym.scoring.validation import cross_validate_variants
from vlascope_gym.taxonomy import SHIFT_TYPES

STEPS = (10, 20)


@pytest.fixture(scope="module")
def rollouts():
    return make_synthetic_rollouts(
        n_tasks=4, n_id=4, n_ood=5, d_model=8, d_h=16, budget=40, seed=1, shift_strength=2.0
    ).materialize()


@pytest.fixture(scope="module")
def grid():
    return candidate_grid(VLAScope(), n_components=(2, 4))


@pytest.fixture(scope="module")
def outer(rollouts, grid):
    return cross_validate_variants(rollouts, grid, checkpoints=STEPS)


def test_the_grid_varies_only_the_risk_predictor():
    grid = candidate_grid(VLAScope(C=0.5), n_components=(8, 32))
    assert list(grid) == [f"{e}-pc{n}" for e in ("onehot", "proba", "joint") for n in (8, 32)]
    assert grid["proba-pc8"].get_params() == {
        **VLAScope(C=0.5).get_params(),
        "n_components": 8,
        "type_encoding": "proba",
    }
    with pytest.raises(ValueError, match="empty"):
        candidate_grid(VLAScope(), n_components=())


def test_the_grid_can_average_neighbouring_sizes():
    grid = candidate_grid(
        VLAScope(), n_components=(32, 8, 16), type_encodings=("joint",), averaged_pairs=True
    )
    assert list(grid) == ["joint-pc8", "joint-pc16", "joint-pc32", "joint-pc8+16", "joint-pc16+32"]
    assert (grid["joint-pc8+16"].n_components, grid["joint-pc8+16"].averaged_components) == (
        16,
        (8,),
    )
    assert grid["joint-pc16"].averaged_components == ()
    # A model that averages already is not averaged twice in a grid made from it.
    again = candidate_grid(VLAScope(averaged_components=(8,)), n_components=(16,))
    assert all(m.averaged_components == () for m in again.values())


def test_averaged_components_is_one_classifier_with_the_sizes_logits_averaged(rollouts):
    full = VLAScope(n_components=4).fit(rollouts)
    averaged = VLAScope(n_components=4, averaged_components=(2,)).fit(rollouts)
    pipe, ref = averaged.risk_pipeline_, full.risk_pipeline_
    # The same features, standardisation and PCA: only the classifier differs.
    np.testing.assert_array_equal(pipe.named_steps["scale"].mean_, ref.named_steps["scale"].mean_)
    np.testing.assert_array_equal(averaged.risk_params_.features.projection.matrix,
                                  full.risk_params_.features.projection.matrix)  # fmt: skip
    names = averaged.risk_params_.layout.names
    late = [i for i, n in enumerate(names) if n in ("pc03", "pc04")]
    early = [i for i, n in enumerate(names) if n not in ("pc03", "pc04")]
    coef, ref_coef = pipe.named_steps["classifier"].coef_[0], ref.named_steps["classifier"].coef_[0]
    # Components 3-4 are read by the full classifier only: half its weight each.
    np.testing.assert_allclose(coef[late], ref_coef[late] / 2, rtol=0, atol=1e-12)
    # The others are the mean of two different fits, so not half of the full one's.
    assert np.abs(coef[early] - ref_coef[early] / 2).max() > 1e-3
    r = next(r for r in rollouts if r.is_ood and r.T > 20)
    session = averaged.session(averaged.characterize(r.z0))
    risks = [session.update(c, h) for c, h in zip(r.commands, r.representations, strict=True)]
    np.testing.assert_allclose(risks[9:-1], averaged.predict_risk(r)[9:-1], rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    "params, message",
    [
        ({"n_components": 4, "averaged_components": (4,)}, r"in \[1, n_components - 1 = 3\]"),
        ({"n_components": 4, "averaged_components": (0,)}, "distinct integers"),
        ({"n_components": 4, "averaged_components": (2, 2)}, "distinct integers"),
        ({"n_components": 4, "averaged_components": ("2",)}, "got \\('2',\\)"),
        ({"n_components": 4, "averaged_components": 2}, "a tuple"),
        ({"n_components": 4, "averaged_components": (True,)}, "distinct integers"),
        (
            {"averaged_components": (8,), "features": ("type", "actions")},
            "needs the representation",
        ),
    ],
)
def test_averaged_components_is_validated(params, message):
    with pytest.raises(ValueError, match=message):
        VLAScope(**params)


def test_type_encoding_is_validated():
    with pytest.raises(ValueError, match="type_encoding must be one of"):
        VLAScope(type_encoding="soft")


def test_a_proba_session_needs_valid_probabilities(rollouts):
    model = VLAScope(n_components=4, type_encoding="proba").fit(rollouts)
    ood = model.characterize(rollouts[-1].z0)
    with pytest.raises(ValueError, match="pass type_probs"):
        model.session(ood.type)
    bad = {**ood.type_probs, "camera": ood.type_probs["camera"] + 0.5}
    with pytest.raises(ValueError, match="summing to 1"):
        model.session(ood.type, type_probs=bad)
    with pytest.raises(ValueError, match="map every shift type"):
        model.session(ood.type, type_probs={"camera": 1.0})
    with pytest.raises(ValueError, match="shape"):
        model.session(ood.type, type_probs=[1.0, 0.0])
    nan = dict.fromkeys(SHIFT_TYPES, np.nan)
    with pytest.raises(ValueError, match="probabilities"):
        model.session(ood.type, type_probs=nan)
    # Two sessions that differ only in the probabilities give different risks.
    r = rollouts[-1]
    a = model.session(ood.type, type_probs=ood.type_probs)
    sure = dict.fromkeys(SHIFT_TYPES, 0.0) | {ood.type: 1.0}
    b = model.session(ood.type, type_probs=sure)
    ra = [a.update(c, h) for c, h in zip(r.commands, r.representations, strict=True)]
    rb = [b.update(c, h) for c, h in zip(r.commands, r.representations, strict=True)]
    assert not np.allclose(ra[9:], rb[9:])


def test_a_joint_session_needs_a_valid_ood_score(rollouts):
    model = VLAScope(n_components=4, type_encoding="joint").fit(rollouts)
    ood = model.characterize(rollouts[-1].z0)
    with pytest.raises(ValueError, match="pass type_probs and ood_score"):
        model.session(ood.type, type_probs=ood.type_probs)
    for bad in (1.5, -0.1, np.nan, np.inf, "high"):
        with pytest.raises(ValueError, match=r"ood_score must be a number in \[0, 1\]"):
            model.session(ood.type, type_probs=ood.type_probs, ood_score=bad)
    # The further from the training distribution, the more the type weighs: two scores,
    # two different risks from the same steps.
    r = rollouts[-1]
    a = model.session(ood.type, type_probs=ood.type_probs, ood_score=0.1)
    b = model.session(ood.type, type_probs=ood.type_probs, ood_score=0.9)
    ra = [a.update(c, h) for c, h in zip(r.commands, r.representations, strict=True)]
    rb = [b.update(c, h) for c, h in zip(r.commands, r.representations, strict=True)]
    assert not np.allclose(ra[9:], rb[9:])


def test_a_joint_model_trains_on_held_out_ood_scores(rollouts):
    """The risk model's training rows carry each training task's OOD scores from the
    detector fitted without it, never the fitted detector's own (over-confident) ones."""
    model = VLAScope(n_components=4, type_encoding="joint")
    from vlascope_gym.scoring.prepared import PreparedRollouts

    prep = PreparedRollouts.build(rollouts, k_min=10, aggregations=[], n_pca_prefixes=2)
    idx = np.arange(len(prep))
    ood, info = model._fit_characterizer(prep, idx, {}, with_scores=True)
    assert info.shape == (len(ood), 8) and np.isfinite(info[:, 7]).all()
    own = model.ood_classifier_.predict_proba(prep.z0_rows(ood))[:, 1]
    assert not np.allclose(info[:, 7], own)
    _, plain = model._fit_characterizer(prep, idx, {}, with_scores=False)
    assert np.isnan(plain[:, 7]).all()
    np.testing.assert_array_equal(plain[:, :7], info[:, :7])


def test_a_onehot_model_gives_the_papers_risks_with_or_without_probabilities(rollouts):
    model = VLAScope(n_components=4).fit(rollouts)
    r = rollouts[-1]
    ood = model.characterize(r.z0)
    plain, given = model.session(ood.type), model.session(ood.type, type_probs=ood.type_probs)
    for c, h in zip(r.commands, r.representations, strict=True):
        assert plain.update(c, h) == given.update(c, h) or np.isnan(plain.risk)


def test_selection_picks_the_best_mean_held_out_auc(rollouts, grid, outer):
    choice = select_variant(rollouts, grid, steps=STEPS)
    means = {n: np.mean([held_out_auc(outer[n], k) for k in STEPS]) for n in grid}
    assert choice.best == max(means, key=means.get)
    assert choice.scores[choice.best] == pytest.approx(means[choice.best], abs=1e-12)
    with pytest.raises(ValueError, match="positive integers"):
        select_variant(rollouts, grid, steps=(0,))


def test_nested_selection_reports_each_tasks_choice_made_without_it(rollouts, grid, outer):
    report, choices = nested_selection(rollouts, grid, outer, steps=STEPS)
    assert sorted(choices) == [0, 1, 2, 3]
    for i, p in enumerate(report.predictions):
        assert p is outer[choices[p.task_id].best].predictions[i]
    # Task 0's choice is what a selection on tasks 1-3 alone makes.
    alone = select_variant([r for r in rollouts if r.task_id != 0], grid, steps=STEPS)
    assert choices[0].best == alone.best
    with pytest.raises(ValueError, match="missing"):
        nested_selection(rollouts, grid, {}, steps=STEPS)


def test_platt_is_monotone_and_folds_into_the_bundle(rollouts, tmp_path):
    train = [r for r in rollouts if r.task_id != 3]
    report = cross_validate(train, VLAScope(n_components=4))
    platt = fit_platt(report.predictions, 10)
    assert platt.a_ > 0
    x = np.linspace(0.01, 0.99, 50)
    assert np.all(np.diff(platt.transform(x)) > 0)
    model = VLAScope(n_components=4).fit(train)
    r = next(r for r in rollouts if r.task_id == 3 and r.is_ood)
    before = model.predict_risk(r)
    fold_into(model, platt)
    after = model.predict_risk(r)
    np.testing.assert_allclose(after[9:], platt.transform(before[9:]), rtol=0, atol=1e-9)
    scorer = load(model.export(tmp_path / "bundle"))
    ood = scorer.characterize(r.z0)
    session = scorer.session(ood.type, type_probs=ood.type_probs)
    streamed = [session.update(c, h) for c, h in zip(r.commands, r.representations, strict=True)]
    np.testing.assert_allclose(streamed[9:-1], after[9:-1], rtol=0, atol=1e-9)


def test_platt_refuses_what_it_cannot_fit():
    with pytest.raises(ValueError, match="failed and successful"):
        PlattScaling().fit([0.2, 0.3], [1, 1])
    with pytest.raises(ValueError, match="probabilities"):
        PlattScaling().fit([0.2, 1.3], [1, 0])
    with pytest.raises(ValueError, match="invert"):
        PlattScaling().fit([0.9, 0.8, 0.1, 0.2], [0, 0, 1, 1])
    with pytest.raises(ValueError, match="not fitted"):
        PlattScaling().transform([0.5])


def test_ece_of_known_bins():
    y = np.array([0, 0, 1, 1])
    assert beyond.expected_calibration_error(y, np.array([0.0, 0.0, 1.0, 1.0])) == 0.0
    # One bin at 0.55 holding half failures: |0.55 - 0.5| = 0.05.
    assert beyond.expected_calibration_error(y, np.full(4, 0.55)) == pytest.approx(0.05)


def test_early_abort_truncates_at_the_first_step_over_the_held_out_threshold(rollouts):
    report = cross_validate(rollouts, VLAScope(n_components=4))
    out = beyond.early_abort(report, alphas=(0.2,), steps=(10, 30))["by_alpha"]["0.2"]
    assert 0 <= out["failed_steps_saved"] <= 1 and 0 <= out["false_alarm_rate"] <= 1
    # Fewer successes than split conformal needs at this alpha: skipped, named.
    tiny = beyond.early_abort(report, alphas=(0.01,), steps=(10, 30))["by_alpha"]["0.01"]
    assert tiny["skipped"] and tiny["recall"] is None


def test_paired_bootstrap_is_seeded_and_paired():
    rng = np.random.default_rng(0)
    y = rng.integers(0, 2, 300)
    good, bad = y + rng.normal(0, 0.5, 300), rng.normal(0, 1, 300)
    a = paired_bootstrap_auc(y, {"good": good, "bad": bad}, n_boot=200, seed=3)
    assert a == paired_bootstrap_auc(y, {"good": good, "bad": bad}, n_boot=200, seed=3)
    assert a["good"][0] > a["bad"][1]
    lo, hi = paired_bootstrap_difference(y, good, bad, n_boot=200, seed=3)
    assert 0 < lo < hi
    assert paired_bootstrap_auc(np.ones(5), {"x": np.arange(5.0)})["x"] is None
    with pytest.raises(ValueError, match="n_boot"):
        paired_bootstrap_auc(y, {"x": good}, n_boot=3)


@pytest.mark.parametrize("encoding", ["onehot", "proba", "joint"])
def test_a_session_opens_from_the_characterization_itself(rollouts, encoding):
    model = VLAScope(n_components=4, type_encoding=encoding).fit(rollouts)
    r = rollouts[-1]
    ood = model.characterize(r.z0)
    whole = model.session(ood)
    parts = model.session(ood.type, type_probs=ood.type_probs, ood_score=ood.score)
    for c, h in zip(r.commands[:20], r.representations[:20], strict=True):
        a, b = whole.update(c, h), parts.update(c, h)
        assert a == b or (np.isnan(a) and np.isnan(b))
    with pytest.raises(ValueError, match="not both"):
        model.session(ood, type_probs=ood.type_probs)


def test_the_best_is_named_among_honest_scorers_only():
    aucs = {
        "vla-scope": {"10": 0.6, "30": 0.7, "60": 0.7},
        "selected": {"10": 0.65, "30": 0.72, "60": 0.74},
        "proba-pc16": {"10": 0.9, "30": 0.9, "60": 0.9},  # a fixed candidate: not eligible
        "actprobe": {"10": None, "30": 0.99, "60": 0.99},  # undefined at 10: ranks last
    }
    assert beyond.best_scorer(aucs, ["vla-scope", "selected", "actprobe"]) == "selected"
    with pytest.raises(ValueError, match="no eligible scorer"):
        beyond.best_scorer(aucs, ["nothing"])


def test_the_evaluation_reports_the_selected_predictor_and_the_headline():
    from vlascope_gym.report import evaluation

    rollouts = make_synthetic_rollouts(
        n_tasks=4, n_id=4, n_ood=6, d_model=8, d_h=16, budget=120, seed=2, shift_strength=2.0
    ).materialize()
    ev = evaluation.run_evaluation(rollouts, VLAScope(n_components=4), alpha=0.2)
    b = ev.results["beyond"]
    assert set(b["choices"]) == {"0", "1", "2", "3"} and ev.selected is not None
    rel = b["calibration"]["reliability"]["selected"]
    active = [p for p in ev.selected.predictions if p.is_ood and p.T > 60]
    assert rel["step"] == 60 and sum(rel["bin_counts"]) == len(active)
    ev.results["data"] = {"n_rollouts": len(rollouts)}
    head, intervals = beyond.headline(ev, agent="synthetic")
    assert set(head) == {
        "rollouts", "agent", "risk_auc", "risk_auc_ci95", "best", "early_abort", "ece",
        "ood_auc", "type_accuracy", "ood_tpr_by_type", "id_fpr_fresh_seeds",
    }  # fmt: skip
    assert head["best"] in ("vla-scope", "selected")
    assert set(head["early_abort"]) == {"0.05", "0.1", "0.2"}
    assert head["risk_auc"]["selected"]["60"] == pytest.approx(held_out_auc(ev.selected, 60))
    lo, hi = head["risk_auc_ci95"]["vla-scope"]["30"]
    assert lo <= head["risk_auc"]["vla-scope"]["30"] <= hi
    assert intervals["reference"] == "vla-scope"


def test_selection_ranks_on_the_steps_every_candidate_can_be_judged_at(grid):
    # Budget 80: every success ends before step 60, so no AUC is defined there.
    short = make_synthetic_rollouts(
        n_tasks=4, n_id=4, n_ood=6, d_model=8, d_h=16, budget=80, seed=2, shift_strength=2.0
    ).materialize()
    choice = select_variant(short, grid, steps=(10, 30, 60))
    assert choice.steps_used == (10, 30)
    assert all(d[60] is None for d in choice.by_step.values())
    means = {n: np.mean([d[10], d[30]]) for n, d in choice.by_step.items()}
    assert choice.best == max(means, key=means.get)


def test_the_default_grid_trains_each_candidate_with_and_without_in_distribution():
    grid = default_grid(VLAScope())
    plain = [n for n in grid if not n.endswith("-id")]
    assert [n for n in grid if n.endswith("-id")] == [f"{n}-id" for n in plain]
    for name in plain:
        a, b = grid[name], grid[f"{name}-id"]
        assert (a.risk_rollouts, b.risk_rollouts) == ("ood", "all")
        assert {**a.get_params(), "risk_rollouts": "all"} == b.get_params()
    with pytest.raises(ValueError, match="risk_rollouts entries must be 'ood' or 'all'"):
        candidate_grid(VLAScope(), risk_rollouts=("id",))


def test_a_model_trained_on_every_rollout_characterizes_in_distribution_ones_held_out(rollouts):
    """risk_rollouts='all': the in-distribution training rollouts get the inner
    leave-one-task-out's type probabilities and OOD scores (from the classifiers fitted
    without their task), and the OOD ones keep exactly the numbers they have without them."""
    from vlascope_gym.scoring.characterizer import type_probabilities
    from vlascope_gym.scoring.prepared import PreparedRollouts

    model = VLAScope(n_components=4, type_encoding="joint", risk_rollouts="all")
    prep = PreparedRollouts.build(rollouts, k_min=10, aggregations=[], n_pca_prefixes=2)
    idx = np.arange(len(prep))
    rows, info = model._fit_characterizer(prep, idx, {}, True, with_in_distribution=True)
    ood, plain = model._fit_characterizer(prep, idx, {}, True)
    assert rows.tolist() == idx.tolist() and np.isfinite(info).all()
    np.testing.assert_array_equal(info[prep.is_ood], plain)
    in_dist = np.flatnonzero(~prep.is_ood)
    task = prep.tasks[in_dist[0]]
    others = ood[prep.tasks[ood] != task]
    clf = model._fit_inner_type_classifier(prep, others)
    mine = in_dist[prep.tasks[in_dist] == task]
    np.testing.assert_allclose(
        info[mine, :7], type_probabilities(clf, prep.z0_rows(mine)), rtol=0, atol=1e-12
    )
    # The risk predictor learns from more prefixes than the paper's, on the same store.
    paper = VLAScope(n_components=4, type_encoding="joint").fit(rollouts)
    every = model.fit(rollouts)
    n_id = int(sum(r.T - 10 for r in rollouts if not r.is_ood and r.T > 10))
    n_paper = paper.training_summary_["risk_prefixes"]
    assert every.training_summary_["risk_prefixes"] == n_paper + n_id
    used = (
        paper.training_summary_["risk_rollouts_used"],
        every.training_summary_["risk_rollouts_used"],
    )
    assert used == (sum(r.is_ood and r.T > 10 for r in rollouts), sum(r.T > 10 for r in rollouts))
    with pytest.raises(ValueError, match="risk_rollouts='all' fits its PCA"):
        VLAScope(n_components=4, risk_rollouts="all").fit_prepared(
            PreparedRollouts.build(
                rollouts, k_min=10, aggregations=[paper._aggregation], n_pca_prefixes=8
            ),
            idx,
        )


@pytest.mark.parametrize(
    "params, message",
    [
        ({"risk_rollouts": "id"}, "risk_rollouts must be one of"),
        ({"risk_rollouts": "all", "training_types": "true"}, "needs training_types='predicted'"),
    ],
)
def test_risk_rollouts_is_validated(params, message):
    with pytest.raises(ValueError, match=message):
        VLAScope(**params)


def test_platt_can_be_fitted_on_the_prefixes_up_to_a_step(rollouts):
    from vlascope_gym.scoring.recalibration import prefix_training_set

    predictions = cross_validate(rollouts, VLAScope(n_components=4)).predictions
    r_all, _, w_all = prefix_training_set(predictions, 10)
    r_win, y_win, w_win = prefix_training_set(predictions, 10, last_step=20)
    scored = [p for p in predictions if p.is_ood and p.T > 10]
    assert len(r_win) == sum(min(p.T - 1, 20) - 9 for p in scored) < len(r_all)
    assert w_win.sum() == pytest.approx(len(scored)) and w_all.sum() == pytest.approx(len(scored))
    assert fit_platt(predictions, 10, last_step=20).a_ != fit_platt(predictions, 10).a_
    for bad, message in ((5, "at least k_min"), (20.5, "integer step"), (True, "integer step")):
        with pytest.raises(ValueError, match=message):
            fit_platt(predictions, 10, last_step=bad)
