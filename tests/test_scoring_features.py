"""Action features and representation aggregates: batch, per-prefix and streaming agree."""

import doctest

import numpy as np
import pytest

from vlascope_gym.scoring import aggregation, features
from vlascope_gym.scoring.aggregation import AGGREGATIONS, Aggregation, make_stream
from vlascope_gym.scoring.features import (
    ACTION_FEATURE_GROUPS,
    ACTION_FEATURE_NAMES,
    ActionFeatureStream,
    action_feature_prefixes,
    action_features,
)


def _sequences():
    rng = np.random.default_rng(0)
    alternating = np.zeros((40, 7))
    alternating[:, 6] = np.where(np.arange(40) % 2, 1.0, -1.0)
    boundary = rng.normal(size=(30, 7))
    boundary[::3, 6] = 0.0  # g = 0 counts as not closed (g > 0 is the test)
    boundary[1::3, 6] = -0.0
    huge = rng.normal(size=(50, 7)) * 1e150
    huge[::2] *= 1e-150  # huge next to ordinary magnitudes
    return {
        "random": rng.normal(size=(120, 7)),
        "constant": np.tile([0.3, -0.2, 0.1, 0.0, 0.05, -0.4, 1.0], (25, 1)),
        "alternating_gripper": alternating,
        "gripper_at_zero": boundary,
        "huge": huge,
    }


SEQUENCES = _sequences()


def test_hand_computed_values():
    a = np.array(
        [
            [0.1, -0.2, 0.0, 0.0, 0.0, 0.5, 1.0],
            [0.3, 0.2, 0.0, 0.0, 0.0, -0.5, -1.0],
            [0.3, 0.2, 0.6, 0.0, 0.0, -0.5, 1.0],
        ]
    )
    f = dict(zip(ACTION_FEATURE_NAMES, action_features(a), strict=True))
    assert f["gripper_mean"] == pytest.approx(1.0 / 3)
    assert f["abs_tx"] == pytest.approx(0.7 / 3)
    assert f["abs_ty"] == pytest.approx(0.2)
    assert f["abs_rz"] == pytest.approx(0.5)
    assert f["change_tx"] == pytest.approx(0.1)  # (0.2 + 0) / 2
    assert f["change_ty"] == pytest.approx(0.2)
    assert f["change_tz"] == pytest.approx(0.3)
    assert f["change_rz"] == pytest.approx(0.5)
    assert f["gripper_switch_rate"] == pytest.approx(1.0)
    assert len(ACTION_FEATURE_NAMES) == 14
    assert sorted(c for g in ACTION_FEATURE_GROUPS.values() for c in g) == list(range(14))


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros((1, 7)), "k >= 2"),
        (np.zeros((5, 6)), r"\(k, 7\)"),
        (np.zeros(7), r"\(k, 7\)"),
        (np.array([[0, 0, 0, 0, 0, 0, 1.0], [np.nan] * 7]), "finite; row 1"),
    ],
)
def test_action_features_rejects(bad, match):
    with pytest.raises(ValueError, match=match):
        action_features(bad)


@pytest.mark.parametrize("name", sorted(SEQUENCES))
def test_stream_equals_batch_on_every_prefix(name):
    a = SEQUENCES[name]
    stream = ActionFeatureStream()
    prefixes = action_feature_prefixes(a)
    for k in range(1, len(a) + 1):
        got = stream.update(a[k - 1])
        assert stream.k == k
        # the per-prefix computation uses the same summation order: bit for bit
        np.testing.assert_array_equal(got, prefixes[k - 1])
        if k >= 2:
            ref = action_features(a[:k])
            scale = np.abs(a[:k]).max() + 1.0
            np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-14 * scale)
    assert np.isnan(prefixes[0, 7:]).all()
    np.testing.assert_allclose(prefixes[0, :7], [a[0, 6], *np.abs(a[0, :6])])


def test_switch_rate_counts_sign_of_g():
    a = SEQUENCES["alternating_gripper"]
    assert action_features(a)[13] == 1.0
    assert action_features(SEQUENCES["constant"])[13] == 0.0
    zero = np.zeros((4, 7))
    zero[:, 6] = [0.0, -0.0, 0.0, 1e-300]
    assert action_features(zero)[13] == pytest.approx(1 / 3)


def test_stream_rejects_bad_command_without_changing_state():
    stream = ActionFeatureStream()
    for c in SEQUENCES["random"][:5]:
        stream.update(c)
    before = stream.state()
    for bad, match in [
        (np.zeros(6), r"shape \(7,\)"),
        (np.zeros((1, 7)), r"shape \(7,\)"),
        ([0, 0, 0, np.inf, 0, 0, 1], "finite"),
        ([0, 0, 0, 0, 0, 0, np.nan], "finite"),
    ]:
        with pytest.raises(ValueError, match=match):
            stream.update(bad)
        assert stream.state() == before
    np.testing.assert_array_equal(stream.features, action_feature_prefixes(SEQUENCES["random"])[4])


@pytest.mark.parametrize("kind", AGGREGATIONS)
def test_aggregate_streams_match_prefixes_and_direct(kind):
    agg = Aggregation(kind, ema_alpha=0.3, window=4)
    X = np.random.default_rng(1).normal(size=(25, 6))
    prefixes = agg.prefixes(X)
    stream = agg.stream(6)
    for i in range(len(X)):
        stream.update(X[i])
        np.testing.assert_allclose(stream.value, prefixes[i], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(agg.of(X[: i + 1]), prefixes[i], rtol=1e-12, atol=1e-12)
        if i:
            np.testing.assert_allclose(stream.previous_value, prefixes[i - 1], atol=1e-12)
    # linear: aggregating projections equals projecting aggregates
    A = np.random.default_rng(2).normal(size=(6, 3))
    np.testing.assert_allclose(agg.prefixes(X @ A), prefixes @ A, atol=1e-12)


def test_cumulative_mean_is_a_running_sum():
    s = make_stream("cumulative", 3)
    X = np.arange(12.0).reshape(4, 3)
    for x in X:
        s.update(x)
    np.testing.assert_array_equal(s.total, X.sum(axis=0))
    np.testing.assert_allclose(s.value, X.mean(axis=0))
    assert s.n == 4


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"kind": "median"}, "aggregation must be one of"),
        ({"kind": "ema", "ema_alpha": 0.0}, "ema_alpha"),
        ({"kind": "window", "window": 0}, "window"),
    ],
)
def test_aggregation_rejects(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Aggregation(**kwargs)


def test_docstring_examples():
    for module in (features, aggregation):
        assert doctest.testmod(module).failed == 0
