"""Baselines: ActProbe, SAFE-MLP, SAFE-LSTM, the cosine 1-NN detector and their protocol."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from sklearn.metrics import roc_auc_score

from vlascope_gym.baselines import CosineNearestNeighbourOOD, InstructionEncoder
from vlascope_gym.baselines.cosine_nn import cosine_nn_cross_validate
from vlascope_gym.baselines.latency import MethodScorer, feed, measure_latency, prefix
from vlascope_gym.baselines.logistic import ContextLogistic
from vlascope_gym.baselines.protocol import (
    characterizer_types,
    choose_validation_task,
    evaluate_baselines,
    roc_auc_at_step,
    select_and_refit,
)
from vlascope_gym.baselines.registry import (
    BASELINES,
    SAFE_GRID,
    BaselineSpec,
    get_baseline,
    parse_baselines,
)
from vlascope_gym.scoring.rollout import Rollout
from vlascope_gym.taxonomy import SHIFT_TYPES

torch = pytest.importorskip("torch")

from vlascope_gym.baselines.actprobe import (  # noqa: E402
    ActProbe,
    _ActProbeNet,
    actprobe_features,
    actprobe_loss,
)
from vlascope_gym.baselines.neural import Sequences, class_weights  # noqa: E402
from vlascope_gym.baselines.safe import SafeLSTM, SafeMLP  # noqa: E402

INSTRUCTIONS = [
    "pick up the black bowl between the plate and the ramekin and place it on the plate",
    "pick up the black bowl next to the ramekin and place it on the plate",
    "pick up the black bowl from table center and place it on the plate",
    "pick up the black bowl on the cookie box and place it on the plate",
    "pick up the black bowl in the top drawer of the wooden cabinet and place it on the plate",
]


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    # Two shared cores: one torch thread is faster here than two contending ones.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def make_rollouts(n_tasks=5, per_task=12, d_h=16, seed=0, signal=1.0, with_id=False):
    """Synthetic rollouts whose outcome shows in the actions and the representations.

    Failures jitter more from step to step (ActProbe's consistency error) and their
    representations are shifted along the first axis (what SAFE reads); successes end
    between steps 65 and 99, failures run to 110.
    """
    rng = np.random.default_rng(seed)
    out = []
    for task in range(n_tasks):
        for i in range(per_task):
            failed = bool(i % 2)
            T = 110 if failed else int(rng.integers(65, 100))
            jitter = 0.1 + 0.15 * signal * failed
            smooth = np.cumsum(rng.normal(0, 0.02, (T, 6)), axis=0)
            arm = np.clip(smooth + rng.normal(0, jitter, (T, 6)), -1, 1)
            g = (np.arange(T) > T // 2).astype(float)
            commands = np.concatenate([arm, g[:, None]], axis=1)
            actions = commands.copy()
            actions[:, 6] = -np.sign(2 * g - 1)
            reps = rng.normal(0, 1, (T, d_h))
            reps[:, 0] += signal * (1.0 if failed else -1.0)
            category = "id" if with_id and i % 4 == 0 else SHIFT_TYPES[i % 7]
            # ID inputs cluster around one direction; each shift type pulls along its own axis.
            shift = 0.0 if category == "id" else 3.0 * np.eye(12)[i % 7]
            z0 = 3.0 + rng.normal(0, 0.5, 12) + shift
            out.append(
                Rollout(
                    f"t{task}-{i:02d}",
                    task,
                    category,
                    INSTRUCTIONS[task % len(INSTRUCTIONS)],
                    z0,
                    commands,
                    reps,
                    success=not failed,
                    actions=actions,
                )
            )
    return out


@pytest.fixture(scope="module")
def rollouts():
    return make_rollouts()


def split(rollouts, test_task=4):
    return (
        [r for r in rollouts if r.task_id != test_task],
        [r for r in rollouts if r.task_id == test_task],
    )


def auc_at(model, test, k):
    preds = model.predict_rollouts(test)
    return roc_auc_score([r.failed for r in test], [p[k - 1] for p in preds])


def stream(model, rollout):
    s = model.session(instruction=rollout.instruction)
    return np.array([feed(s, rollout, i) for i in range(rollout.T)])


# -- the instruction encoder ---------------------------------------------------------------


def test_encoder_is_a_deterministic_unit_vector_of_documented_dimension():
    enc = InstructionEncoder()
    v = enc.encode(INSTRUCTIONS[0])
    assert v.shape == (1024,) and v.dtype == np.float32
    assert np.linalg.norm(v) == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_array_equal(v, InstructionEncoder().encode(INSTRUCTIONS[0]))
    assert not np.allclose(v, InstructionEncoder(seed=1).encode(INSTRUCTIONS[0]))
    assert np.all(enc.encode("") == 0)
    # Independent of Python's per-process string hash salt.
    code = (
        "from vlascope_gym.baselines.text import InstructionEncoder;"
        f"print(repr(float(InstructionEncoder().encode({INSTRUCTIONS[0]!r})[:8].sum())))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        env={**os.environ, "PYTHONHASHSEED": "12345"},
        capture_output=True,
        text=True,
        check=True,
    )
    outs = {out.stdout.strip()}
    assert outs == {repr(float(v[:8].sum()))}


def test_encoder_similarity_follows_shared_wording():
    enc = InstructionEncoder()
    a, b = enc.encode(INSTRUCTIONS[1]), enc.encode(INSTRUCTIONS[2])
    other = enc.encode("open the top drawer and put the bowl inside")
    assert a @ b > a @ other
    assert enc.encode("PICK up") @ enc.encode("pick up") == pytest.approx(1.0)


def test_encoder_rejects_bad_input():
    with pytest.raises(TypeError, match="instruction must be a str"):
        InstructionEncoder().encode(None)
    with pytest.raises(ValueError, match="dim must be a positive integer"):
        InstructionEncoder(dim=0)


# -- cosine 1-NN -------------------------------------------------------------------------


def test_cosine_nn_score_is_one_minus_max_cosine_to_id_references():
    ref = np.array([[1.0, 0.0], [0.0, 2.0]])
    det = CosineNearestNeighbourOOD().fit(ref)
    x = np.array([[1.0, 1.0], [3.0, 0.0], [-1.0, 0.0]])
    np.testing.assert_allclose(det.decision_function(x), [1 - np.sqrt(0.5), 0.0, 1.0])
    assert det.ood_score([0.0, -5.0]) == pytest.approx(1.0)


def test_cosine_nn_uses_only_id_rollouts_and_separates_shifted_inputs():
    rs = make_rollouts(per_task=8, with_id=True)
    det = CosineNearestNeighbourOOD().fit(rs)
    assert len(det.reference_) == sum(r.category == "id" for r in rs)
    res = cosine_nn_cross_validate(rs)
    assert res["roc_auc"] > 0.9
    assert set(res["n_reference"]) == set(range(5))
    with pytest.raises(ValueError, match="none of the rollouts is in-distribution"):
        CosineNearestNeighbourOOD().fit([r for r in rs if r.is_ood])
    with pytest.raises(ValueError, match="features"):
        det.decision_function(np.zeros((1, 3)))


# -- ActProbe ----------------------------------------------------------------------------


def test_actprobe_features_on_hand_made_actions():
    a = np.zeros((3, 7))
    a[0, 0] = 7.0  # RMS sqrt(49 / 7)
    a[1, :] = 1.0
    feats = actprobe_features(a)
    np.testing.assert_allclose(feats[:, 0], [np.sqrt(7.0), 1.0, 0.0])
    np.testing.assert_allclose(feats[:, 1], [0.0, (36 + 6) / 7, 1.0])


def test_actprobe_parameter_count_and_shapes(rollouts):
    model = ActProbe(epochs=1).fit(rollouts[:6])
    # Linear(1024,16) + 2 x Linear(16,32) + LSTM(3,32) + MLP 35-16-8-1
    expected = (
        (1024 * 16 + 16)
        + 2 * (16 * 32 + 32)
        + 4 * 32 * (3 + 32 + 2)
        + (35 * 16 + 16 + 16 * 8 + 8 + 8 + 1)
    )
    assert model.n_parameters() == expected == 22945
    preds = model.predict_rollouts(rollouts[:3])
    assert [p.shape for p in preds] == [(r.T,) for r in rollouts[:3]]
    assert all(((p > 0) & (p < 1)).all() for p in preds)


def test_actprobe_loss_is_masked_bce():
    torch.manual_seed(0)
    net = _ActProbeNet(8, 16, 32, 0.0).eval()
    batch = Sequences.from_arrays(
        [np.ones((3, 3)), np.ones((1, 3))], [True, False], np.ones((2, 8))
    )
    with torch.no_grad():
        logits, _ = net(batch.x, net.initial_state(batch.context))
        p = torch.sigmoid(logits)
        manual = -(torch.log(p[0, :3]).sum() + torch.log(1 - p[1, 0])) / 4
        assert float(actprobe_loss(net, batch)) == pytest.approx(float(manual), rel=1e-5)


def test_actprobe_stream_equals_offline_and_needs_actions(rollouts):
    model = ActProbe(epochs=3).fit(rollouts[:24])
    for r in rollouts[24:27]:
        np.testing.assert_allclose(stream(model, r), model.predict_rollout(r), atol=1e-5)
    s = model.session(instruction=rollouts[0].instruction)
    with pytest.raises(ValueError, match="pass action=step.action"):
        s.update(rollouts[0].commands[0], rollouts[0].representations[0])
    with pytest.raises(ValueError, match="action must have shape"):
        s.update(None, None, action=np.zeros(6))
    with pytest.raises(ValueError, match="NaN or inf"):
        s.update(None, None, action=np.full(7, np.nan))
    assert s.step == 0
    first = s.update(None, None, action=rollouts[0].actions[0])
    assert first == pytest.approx(stream(model, rollouts[0])[0], abs=1e-6)
    no_actions = Rollout(**{**vars(rollouts[0]), "actions": None})
    with pytest.raises(ValueError, match="action_source='commands'"):
        ActProbe(epochs=1).fit([no_actions, rollouts[1]])


def test_actprobe_is_deterministic_with_a_seed(rollouts):
    a = ActProbe(epochs=3, seed=1).fit(rollouts[:24]).predict_rollout(rollouts[30])
    b = ActProbe(epochs=3, seed=1).fit(rollouts[:24]).predict_rollout(rollouts[30])
    c = ActProbe(epochs=3, seed=2).fit(rollouts[:24]).predict_rollout(rollouts[30])
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_actprobe_learns_and_early_stopping_keeps_the_best_epoch(rollouts):
    train, test = split(rollouts)
    model = ActProbe(epochs=60, patience=10).fit(train, validation=test)
    log = model.training_log_
    assert log.best_epoch == int(np.argmin(log.val_loss)) + 1
    assert log.val_loss[log.best_epoch - 1] < log.val_loss[0]
    assert auc_at(model, test, 60) > 0.8


# -- SAFE --------------------------------------------------------------------------------


def test_safe_parameter_counts(rollouts):
    d = rollouts[0].representations.shape[1]
    mlp = SafeMLP(epochs=1).fit(rollouts[:4])
    lstm = SafeLSTM(epochs=1).fit(rollouts[:4])
    assert mlp.n_parameters() == d * 256 + 256 + 256 + 1
    assert lstm.n_parameters() == 4 * 256 * (d + 256) + 2 * 4 * 256 + 256 + 1


def test_safe_class_weights_follow_safe_code():
    w_fail, w_success = class_weights([True, False, False, False])
    assert (w_fail, w_success) == (4 / 2, 4 / 4)


def _zeroed(net):
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
    return net


def test_safe_mlp_loss_on_a_hand_made_batch():
    # Zero weights: p_t = sigmoid(0) = 0.5, so s_t = 0.5 t.
    model = SafeMLP(lam=0.25)
    model.n_features_in_ = 2
    net = _zeroed(model._build_net())
    batch = Sequences.from_arrays([np.zeros((2, 2)), np.zeros((3, 2))], [False, True])
    success = np.mean([0.5, 1.0])  # +s_t over the success's two steps
    failure = -np.mean([0.5, 1.0, 1.5])  # -s_t over the failure's three steps
    expected = (3.0 * failure + 2.0 * success) / 2  # weights (w_fail, w_success) = (3, 2)
    with torch.no_grad():
        assert float(model.loss(net, batch, 3.0, 2.0)) == pytest.approx(expected)
    with torch.no_grad():
        net.mlp[0].weight.fill_(1.0)  # 2 x 256 ones: penalty 512, the bias is not penalised
        net.mlp[0].bias.fill_(-10.0)  # keep the ReLU off so the monitor term is unchanged
    with torch.no_grad():
        assert float(model.loss(net, batch, 3.0, 2.0)) == pytest.approx(expected + 0.25 * 512)


def test_safe_lstm_loss_on_a_hand_made_batch():
    model = SafeLSTM(lam=0.0)
    model.n_features_in_ = 2
    net = _zeroed(model._build_net())
    with torch.no_grad():
        net.fc.bias.fill_(np.log(3.0))  # p_t = 0.75 at every step
    batch = Sequences.from_arrays([np.zeros((2, 2)), np.zeros((4, 2))], [False, True])
    expected = (1.0 * -np.log(0.75) + 2.0 * -np.log(0.25)) / 2
    with torch.no_grad():
        assert float(model.loss(net, batch, 1.0, 2.0)) == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("cls", [SafeMLP, SafeLSTM])
def test_safe_stream_equals_offline_and_readout_is_a_running_max(rollouts, cls):
    model = cls(epochs=3, hidden_size=32).fit(rollouts[:24])
    for r in rollouts[24:27]:
        offline = model.predict_rollout(r)
        np.testing.assert_allclose(stream(model, r), offline, rtol=1e-5, atol=1e-5)
        assert (np.diff(offline) >= 0).all()
    s = model.session()
    with pytest.raises(ValueError, match=r"representation must have shape \(16,\)"):
        s.update(None, np.zeros(5))
    assert s.step == 0
    with pytest.raises(ValueError, match="d_h = 8"):
        model.predict_rollout(make_rollouts(n_tasks=1, per_task=1, d_h=8)[0])


def test_safe_mlp_learns_on_held_out_tasks(rollouts):
    train, test = split(rollouts)
    model = SafeMLP(epochs=150, lr=1e-3, lam=1e-3).fit(train)
    assert auc_at(model, test, 30) > 0.8
    assert auc_at(model, test, 60) > 0.8


def test_safe_lstm_learns_on_held_out_tasks(rollouts):
    train, test = split(rollouts)
    model = SafeLSTM(epochs=40, lr=1e-3, lam=1e-3, hidden_size=32).fit(train)
    assert auc_at(model, test, 60) > 0.8


def test_safe_is_deterministic_with_a_seed(rollouts):
    runs = [SafeLSTM(epochs=2, hidden_size=16, seed=s).fit(rollouts[:20]) for s in (3, 3, 4)]
    preds = [m.predict_rollout(rollouts[40]) for m in runs]
    np.testing.assert_array_equal(preds[0], preds[1])
    assert not np.allclose(preds[0], preds[2])


def test_neural_baselines_reject_bad_input(rollouts):
    with pytest.raises(RuntimeError, match="not fitted"):
        SafeMLP().predict_rollout(rollouts[0])
    with pytest.raises(ValueError, match="only successes"):
        SafeMLP(epochs=1).fit([r for r in rollouts if r.success])
    with pytest.raises(ValueError, match="is empty"):
        ActProbe(epochs=1).fit([])
    with pytest.raises(ValueError, match="positive integer"):
        SafeLSTM(epochs=0)
    with pytest.raises(ValueError, match="action_source"):
        ActProbe(action_source="env")
    mixed = [rollouts[0], make_rollouts(n_tasks=1, per_task=2, d_h=8)[1]]
    with pytest.raises(ValueError, match="mixed representation dimensions"):
        SafeMLP(epochs=1).fit(mixed)


def test_fitting_leaves_the_callers_torch_state_alone(rollouts):
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    SafeMLP(epochs=1, seed=7).fit(rollouts[:4])
    np.testing.assert_array_equal(torch.rand(3), expected)
    assert not torch.are_deterministic_algorithms_enabled()


# -- registry, selection and the outer protocol ------------------------------------------


def test_registry_names_and_grids():
    assert [s.label for s in parse_baselines("actprobe, safe-mlp,safe-lstm")] == [
        "ActProbe",
        "SAFE-MLP",
        "SAFE-LSTM",
    ]
    assert len(SAFE_GRID) == 12 and {"lr": 3e-4, "lam": 0.1} in SAFE_GRID
    assert (
        get_baseline("safe-mlp").build({"lr": 1e-4}, seed=5, epochs=7).get_params()["epochs"] == 7
    )
    with pytest.raises(ValueError, match="unknown baseline 'safe'; expected one of"):
        parse_baselines("safe")
    assert set(BASELINES) >= {"actprobe", "safe-mlp", "safe-lstm"}


def test_validation_task_is_the_next_task_with_both_outcomes(rollouts):
    train = [r for r in rollouts if r.task_id != 2]
    assert choose_validation_task(train, held_out_task=2) == 3
    assert choose_validation_task(train, held_out_task=4) == 0
    # Task 3 loses its failures: the next qualifying task is used.
    no_fail = [r for r in train if not (r.task_id == 3 and r.failed)]
    assert choose_validation_task(no_fail, held_out_task=2) == 4
    assert choose_validation_task([r for r in train if r.success], held_out_task=2) is None


def test_selection_picks_the_best_candidate_on_the_validation_task(rollouts):
    train, _ = split(rollouts)
    spec = BaselineSpec(
        "safe-mlp-test",
        "SAFE-MLP",
        "vlascope_gym.baselines.safe:SafeMLP",
        grid=({"lr": 1e-6}, {"lr": 1e-3}),
        fixed={"lam": 1e-3},
        neural=True,
    )
    model, sel = select_and_refit(spec, train, held_out_task=4, seed=0, epochs=40)
    assert sel.validation_task == 0
    aucs = [c["roc_auc"] for c in sel.candidates]
    assert sel.chosen == spec.grid[int(np.argmax(aucs))]
    assert model.get_params()["lr"] == sel.chosen["lr"]
    assert len({r.task_id for r in train}) == 4  # the refit saw all training tasks
    act, sel = select_and_refit("actprobe", train, held_out_task=4, epochs=30)
    assert sel.refit_epochs == sel.candidates[0]["best_epoch"]
    assert act.training_log_.epochs_run == sel.refit_epochs


def test_evaluate_baselines_tiny_budget_is_deterministic(rollouts):
    small = [r for r in rollouts if r.task_id < 4]
    kwargs = dict(seeds=(0, 1), epochs=2, progress=False, latency_cases_per_fold=1)
    specs = [
        BaselineSpec(
            "safe-mlp",
            "SAFE-MLP",
            "vlascope_gym.baselines.safe:SafeMLP",
            grid=({"lr": 1e-3}, {"lr": 1e-4}),
            neural=True,
        ),
        "actprobe",
    ]
    a = evaluate_baselines(small, specs, **kwargs)
    b = evaluate_baselines(small, specs, **kwargs, latency=False)
    for name in ("safe-mlp", "actprobe"):
        for seed in (0, 1):
            preds = a[name].predictions[seed]
            assert set(preds) == {r.rollout_id for r in small}
            for rid, p in preds.items():
                np.testing.assert_array_equal(p, b[name].predictions[seed][rid])
        auc = a[name].roc_auc_at(60)
        assert auc["per_seed"][0] == roc_auc_at_step(a[name].predictions[0], small, 60)
        assert auc["mean"] == pytest.approx(np.mean(auc["per_seed"]))
        assert auc["n_success"] + auc["n_failure"] == sum(r.T > 60 for r in small)
        assert len(a[name].selections[0]) == 4
        assert a[name].latency["stream"][30]["median_ms"] > 0
    table = a.to_markdown(method={"label": "VLA-Scope", "roc_auc": {30: 0.7, 60: 0.8}})
    assert "| SAFE-MLP |" in table and "| **VLA-Scope** | 0.7000 |" in table
    assert a.to_dict()["baselines"]["actprobe"]["roc_auc"]["60"]["per_seed"]


def test_evaluate_baselines_in_workers_equals_in_process(rollouts):
    # Each (baseline, seed, fold) fit runs on one thread wherever it runs: n_jobs changes
    # nothing but the wall time.
    small = [r for r in rollouts if r.task_id < 3]
    spec = BaselineSpec(
        "safe-lstm",
        "SAFE-LSTM",
        "vlascope_gym.baselines.safe:SafeLSTM",
        grid=({"lr": 1e-3, "hidden_size": 4}, {"lr": 1e-4, "hidden_size": 4}),
        neural=True,
    )
    kwargs = dict(seeds=(0,), epochs={"safe-lstm": 2}, progress=False, latency=False)
    one = evaluate_baselines(small, [spec], **kwargs)
    two = evaluate_baselines(small, [spec], **kwargs, n_jobs=2)
    for rid, p in one["safe-lstm"].predictions[0].items():
        np.testing.assert_array_equal(p, two["safe-lstm"].predictions[0][rid])
    sel = [s.to_dict() for s in one["safe-lstm"].selections[0]]
    assert sel == [s.to_dict() for s in two["safe-lstm"].selections[0]]
    assert one.settings["epochs"] == {"safe-lstm": 2}
    with pytest.raises(ValueError, match="n_jobs must be a positive integer"):
        evaluate_baselines(small, [spec], **kwargs, n_jobs=0)


def test_segmented_lstm_equals_the_full_run_on_valid_steps():
    from vlascope_gym.baselines.neural import segmented_lstm

    torch.manual_seed(0)
    lstm = torch.nn.LSTM(5, 4, batch_first=True)
    lengths = torch.tensor([30, 5, 17, 30, 22, 1, 9, 12])
    mask = (torch.arange(30)[None] < lengths[:, None]).float()
    x = torch.randn(8, 30, 5) * mask[..., None]
    full = lstm(x)[0] * mask[..., None]
    seg = segmented_lstm(lstm, x, mask)
    torch.testing.assert_close(seg, full, rtol=0, atol=1e-6)
    g_full = torch.autograd.grad(full.sum(), lstm.weight_hh_l0)[0]
    g_seg = torch.autograd.grad(seg.sum(), lstm.weight_hh_l0)[0]
    torch.testing.assert_close(g_seg, g_full, rtol=1e-5, atol=1e-5)


def test_baseline_epochs_option():
    import argparse

    from vlascope_gym.commands.baseline_options import parse_epochs

    assert parse_epochs("50") == 50
    assert parse_epochs("actprobe=100, safe-lstm=3") == {"actprobe": 100, "safe-lstm": 3}
    for bad, match in [
        ("0", "positive integer"),
        ("x", "positive integer"),
        ("safe=3", "NAME=N with NAME one of actprobe"),
        ("logistic-type=3", "NAME=N"),
        ("actprobe=2,actprobe=3", "given twice"),
        ("actprobe=-1", "epochs of actprobe"),
    ]:
        with pytest.raises(argparse.ArgumentTypeError, match=match):
            parse_epochs(bad)


def test_evaluate_baselines_rejects_unusable_sets(rollouts):
    with pytest.raises(ValueError, match="at least 3 tasks"):
        evaluate_baselines([r for r in rollouts if r.task_id < 2], progress=False)
    with pytest.raises(ValueError, match="one outcome only"):
        evaluate_baselines([r for r in rollouts if r.success], progress=False)
    with pytest.raises(ValueError, match="seeds is empty"):
        evaluate_baselines(rollouts, seeds=(), progress=False)


# -- latency and the optional torch dependency -------------------------------------------


def test_latency_counts_active_rollouts_and_matches_prefix_scores(rollouts):
    model = SafeMLP(epochs=1, hidden_size=8).fit(rollouts[:6])
    res = measure_latency(model, rollouts[:6], (30, 105), warmup=1, repeats=2)
    assert res[30]["n_rollouts"] == 6 and res[30]["n_calls"] == 12
    assert res[105]["n_rollouts"] == sum(r.T > 105 for r in rollouts[:6])
    assert res[30]["median_ms"] > 0
    rec = measure_latency(model, rollouts[:2], (30,), mode="recompute", warmup=0, repeats=1)
    assert rec[30]["n_calls"] == 2
    r = rollouts[0]
    assert model.predict_rollout(prefix(r, 30))[-1] == pytest.approx(
        model.predict_rollout(r)[29], rel=1e-6
    )
    with pytest.raises(ValueError, match="mode must be one of"):
        measure_latency(model, rollouts[:1], mode="batch")


def test_baselines_import_without_torch():
    code = (
        "import sys\n"
        "class NoTorch:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'torch' or name.startswith('torch.'):\n"
        "            raise ModuleNotFoundError(\"No module named 'torch'\")\n"
        "sys.meta_path.insert(0, NoTorch())\n"
        "import vlascope_gym.baselines as b\n"
        "b.InstructionEncoder(); b.CosineNearestNeighbourOOD()\n"
        "from vlascope_gym.baselines.registry import parse_baselines\n"
        "parse_baselines('actprobe')\n"
        "try:\n"
        "    b.ActProbe\n"
        "except ImportError as e:\n"
        "    print('ImportError:', e)\n"
        "if 'torch' in sys.modules: print(\"'torch' imported\")\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "'torch' imported" not in out.stdout
    assert "need PyTorch" in out.stdout and "vlascope-gym[vla]" in out.stdout


# -- the logistic context baselines ------------------------------------------------------


@pytest.mark.parametrize("context", [None, "instruction", "type"])
def test_context_logistic_streams_what_it_predicts_offline(rollouts, context):
    train, test = split(rollouts)
    model = ContextLogistic(context, C=1.0).fit(train)
    assert model.coef_.shape == (14 + model.context_dim,)
    for r in test[:3]:
        offline = model.predict_rollout(r, ood_type=r.category)
        assert np.isnan(offline[:9]).all() and np.isfinite(offline[9:]).all()
        s = model.session(instruction=r.instruction, ood_type=r.category)
        streamed = np.array([feed(s, r, i) for i in range(r.T)])
        np.testing.assert_allclose(streamed, offline, rtol=1e-9, equal_nan=True)
    assert auc_at(model, test, 60) > 0.8


def test_context_logistic_trains_on_weighted_prefixes_from_k_min(rollouts):
    train, _ = split(rollouts)
    model = ContextLogistic().fit(train)
    from vlascope_gym.scoring.features import action_feature_prefixes
    from vlascope_gym.scoring.risk import fit_risk_classifier

    X, y, w = [], [], []
    for r in train:
        X.append(action_feature_prefixes(r.commands)[9 : r.T - 1])
        y += [int(r.failed)] * (r.T - 10)
        w += [1.0 / (r.T - 10)] * (r.T - 10)
    _, clf = fit_risk_classifier(
        np.vstack(X), np.array(y), np.array(w), C=1.0, tol=1e-4, max_iter=3000
    )
    np.testing.assert_allclose(model.classifier_.coef_, clf.coef_)


def test_context_logistic_rejects_bad_context(rollouts):
    with pytest.raises(ValueError, match="context must be one of"):
        ContextLogistic("language")
    with pytest.raises(ValueError, match="C must be a positive number"):
        ContextLogistic(C=0)
    model = ContextLogistic("type").fit(rollouts[:12])
    with pytest.raises(ValueError, match="pass ood_type="):
        model.session()
    with pytest.raises(ValueError, match="unknown shift type 'id'"):
        model.session(ood_type="id")
    s = model.session(ood_type="camera")
    with pytest.raises(ValueError, match=r"command must have shape \(7,\)"):
        s.update(np.zeros(6))
    assert s.step == 0
    with pytest.raises(ValueError, match="pass instruction="):
        ContextLogistic("instruction").fit(rollouts[:12]).session()
    with pytest.raises(ValueError, match="types has 1 entries for 12 rollouts"):
        ContextLogistic("type").fit(rollouts[:12], types=["camera"])


def test_type_context_baseline_runs_with_predicted_types(rollouts):
    small = [r for r in rollouts if r.task_id < 4]
    rep = evaluate_baselines(
        small, ["logistic-type", "logistic-actions"], progress=False, latency=False
    )
    res = rep["logistic-type"]
    assert res.seeds == (0,)  # deterministic: one run
    assert [s.chosen["C"] for s in res.selections[0]] == [
        max(s.candidates, key=lambda c: c["roc_auc"])["params"]["C"] for s in res.selections[0]
    ]
    assert res.roc_auc_at(10)["mean"] is not None
    assert rep["logistic-actions"].roc_auc_at(60)["mean"] > 0.8
    types = characterizer_types(small[:30], small[30:])
    assert np.mean([t == r.category for t, r in zip(types, small[30:], strict=True)]) > 0.9


def test_method_latency_through_the_same_harness():
    from vlascope_gym.scoring.model import VLAScope
    from vlascope_gym.scoring.synthetic import make_synthetic_rollouts

    rs = make_synthetic_rollouts(n_tasks=3, n_id=3, n_ood=1, d_model=8, d_h=16, budget=80)
    rs = rs.materialize()
    model = VLAScope(n_components=4).fit(rs)
    scorer = MethodScorer(model)
    r = next(r for r in rs if r.is_ood and r.T > 30)
    s = scorer.session(instruction=r.instruction, ood_type=r.category)
    risks = [feed(s, r, i) for i in range(30)]
    direct = model.session(r.category)
    expected = [direct.update(r.commands[i], r.representations[i]) for i in range(30)]
    np.testing.assert_allclose(risks, expected, equal_nan=True)
    assert s.step == 30
    res = measure_latency(
        scorer, [r], (30,), warmup=1, repeats=3, ood_types={r.rollout_id: r.category}
    )
    assert res[30]["n_calls"] == 3 and res[30]["median_ms"] > 0


# -- vlascope evaluate --baselines -------------------------------------------------------


@pytest.mark.slow
def test_evaluate_cli_with_baselines(tmp_path, capsys):
    from store_builders import N_COMPONENTS, run_cli, small_rollouts, write_store

    store = write_store(tmp_path / "store", small_rollouts())
    out = tmp_path / "report"
    argv = ["evaluate", str(store), "--out", str(out), "--n-components", str(N_COMPONENTS)]
    rc, _, err = run_cli(
        [
            *argv,
            "--baselines",
            "actprobe,logistic-type",
            "--baseline-seeds",
            "0",
            "1",
            "--baseline-epochs",
            "2",
        ],
        capsys,
    )
    assert rc == 0, err
    report = json.loads((out / "report.json").read_text())
    rows = {b["name"]: b for b in report["baselines"]}
    assert set(rows) == {"actprobe", "logistic-type"}
    proto = report["baseline_protocol"]
    assert proto["settings"]["seeds"] == [0, 1]
    assert proto["settings"]["epochs"] == {"actprobe": 2}
    per_seed = proto["baselines"]["actprobe"]["roc_auc"]["60"]["per_seed"]
    assert len(per_seed) == 2 and rows["actprobe"]["roc_auc"]["60"] == pytest.approx(
        np.mean(per_seed)
    )
    assert rows["actprobe"]["latency_ms"]["30"] > 0
    assert report["method_latency_ms"]["60"] > 0
    md = (out / "report.md").read_text()
    assert "## Failure-risk baselines" in md and "| ActProbe |" in md
    assert "Seeds 0, 1; training epochs: actprobe 2" in md
    assert "no recorded env actions" in err  # synthetic stores hold no env actions

    rc, _, err = run_cli([*argv, "--baselines", "actprobe,safe"], capsys)
    assert rc == 2 and "unknown baseline 'safe'" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exit_info:  # refused by the parser, like any bad flag
        run_cli([*argv, "--baselines", "all", "--baseline-epochs", "0"], capsys)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and "--baseline-epochs" in err and "positive integer" in err
