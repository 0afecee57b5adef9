"""Type gates: a shift type's predicted probability also opens the OOD gate."""

from __future__ import annotations

import numpy as np
import pytest

from vlascope_gym import scoring
from vlascope_gym.scoring.characterizer import check_type_gates, gate_opens
from vlascope_gym.scoring.validation import cross_validate
from vlascope_gym.taxonomy import SHIFT_TYPES


@pytest.fixture(scope="module")
def rollouts():
    return scoring.make_synthetic_rollouts(
        n_tasks=3, n_id=4, n_ood=2, d_model=8, d_h=16, budget=40, seed=0
    )


def test_check_type_gates():
    assert check_type_gates(None) == {}
    # returned in SHIFT_TYPES order, as floats
    assert list(check_type_gates({"robot": 1, "language": 0.25})) == ["language", "robot"]
    for bad, match in (
        ({"weather": 0.5}, "unknown shift types"),
        ({"language": 1.5}, r"must be a probability in \[0, 1\]"),
        ({"language": float("nan")}, "got nan"),
        ({"language": True}, "got True"),
        ([("language", 0.5)], "must be None or a mapping"),
    ):
        with pytest.raises(ValueError, match=match):
            check_type_gates(bad)
    with pytest.raises(ValueError, match="unknown shift types"):
        scoring.VLAScope(type_gates={"weather": 0.5})


def test_gate_opens():
    probs = np.zeros(len(SHIFT_TYPES))
    probs[SHIFT_TYPES.index("language")] = 0.6
    assert not gate_opens(0.2, probs, 0.5, {})
    assert gate_opens(0.2, probs, 0.5, {"language": 0.5})
    assert not gate_opens(0.2, probs, 0.5, {"language": 0.7})
    assert not gate_opens(0.2, probs, 0.5, {"camera": 0.5})
    assert gate_opens(0.6, probs, 0.5, {})


def test_a_type_gate_admits_what_the_binary_detector_does_not(rollouts, tmp_path):
    plain = scoring.VLAScope(n_components=4).fit(rollouts)
    Z = np.stack([r.z0 for r in rollouts])
    t = float(np.median(plain.predict_type_proba(Z)[:, SHIFT_TYPES.index("background")]))
    gated = scoring.VLAScope(n_components=4, type_gates={"background": t}).fit(rollouts)
    bundle = scoring.load(gated.export(tmp_path / "bundle"))
    assert bundle.type_gates == {"background": t}
    opened_by_type = 0
    for r in rollouts:
        a, b, c = plain.characterize(r.z0), gated.characterize(r.z0), bundle.characterize(r.z0)
        assert a.score == b.score and a.type_probs == b.type_probs  # the gate only
        assert b.gate == (b.score > 0.5 or b.type_probs["background"] > t)
        assert c.gate == b.gate
        opened_by_type += b.gate and not a.gate
    assert opened_by_type > 0


def test_cross_validation_gates_with_the_type_gates(rollouts):
    report = cross_validate(rollouts, scoring.VLAScope(n_components=4, type_gates={"camera": 0.0}))
    for p in report.predictions:
        camera = p.type_probs[SHIFT_TYPES.index("camera")]
        assert p.gate == (p.ood_score > 0.5 or camera > 0.0)


def test_an_empty_or_unordered_type_gates_bundle_loads(rollouts, tmp_path):
    for i, gates in enumerate(({}, {"robot": 0.9, "language": 0.5})):
        model = scoring.VLAScope(n_components=4, type_gates=gates).fit(rollouts)
        bundle = scoring.load(model.export(tmp_path / f"b{i}"))
        assert bundle.type_gates == check_type_gates(gates)
