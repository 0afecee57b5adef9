"""FastStandardScaler fits what scikit-learn's StandardScaler fits, and exports like it."""

import numpy as np
import pytest
from sklearn.preprocessing import StandardScaler

from vlascope_gym.scoring.scaler import FastStandardScaler


@pytest.mark.parametrize("weighted", [False, True])
def test_same_fit_as_standard_scaler(weighted):
    rng = np.random.default_rng(0)
    X = rng.normal(3.0, 2.0, size=(500, 6))
    X[:, 2] = 7.0  # constant: scale 1
    X[:, 3] *= 1e-9
    w = rng.uniform(0.1, 2.0, size=500) if weighted else None
    ours = FastStandardScaler().fit(X, sample_weight=w)
    # scikit-learn's weighted variance of the constant column can come out a rounding error
    # below 0; the sqrt of that is NaN (a RuntimeWarning) until its constant-feature mask
    # sets the scale to 1. The reference's own rounding, not a property of ours.
    with np.errstate(invalid="ignore"):
        ref = StandardScaler().fit(X, sample_weight=w)
    for attr in ("mean_", "var_", "scale_"):
        # atol: the constant column's variance is 0 up to rounding (1e-30 vs 1e-44)
        np.testing.assert_allclose(getattr(ours, attr), getattr(ref, attr), rtol=1e-12, atol=1e-25)
    assert ours.scale_[2] == 1.0 and ours.n_features_in_ == 6
    assert ours.n_samples_seen_ == pytest.approx(ref.n_samples_seen_)
    np.testing.assert_allclose(ours.transform(X), ref.transform(X), rtol=1e-10, atol=1e-12)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="finite"):
        FastStandardScaler().fit(np.array([[1.0], [np.nan]]))
    with pytest.raises(ValueError, match="non-negative weights"):
        FastStandardScaler().fit(np.ones((3, 2)), sample_weight=[1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="non-empty 2-D"):
        FastStandardScaler().fit(np.ones(3))
