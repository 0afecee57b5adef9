"""Per-step risk scoring latency: ``session.update`` against the paper's recompute-per-step way.

The paper's scorer recomputes everything at each call (action features over actions 1..k,
the mean of the representations 10..k, standardisation, PCA, concatenation,
classification): 0.608 ms at step 30 and 0.893 ms at step 60 on a server CPU. This script
measures, in one run on this machine, with ``d_h = 4096`` and one BLAS thread (the paper's
setting):

- ``paper``: that recompute-per-step way, with the fitted scikit-learn components called
  one after the other (``S_h``, PCA, concatenation, ``S_x``, the classifier), as the paper
  describes its scorer; checked against the model before timing;
- ``pipeline``: the same through the whole fitted ``Pipeline`` in one ``predict_proba``
  (:meth:`VLAScope.recompute_risk`; scikit-learn's per-call validation makes it slower);
- ``onnx``: the same recomputation fed to ``risk.onnx`` through onnxruntime;
- ``session``: :meth:`RiskSession.update` for step ``k`` after ``k - 1`` untimed updates;
  the timed step's command and float32 representation are fresh copies, as a policy's
  output would be (replaying rows of a stored 220-step rollout would otherwise make the
  timed row cold in cache at late steps only, which is not what a live rollout sees).

Ratios are ``paper / session``.

Inputs are in memory (float32 representations, as a recorded store holds them); every
cell is the median over ``--runs`` runs of the median of that run's timed calls.

    python benchmarks/scoring_latency.py            # steps 10 30 60 120 219, d_h = 4096
    python benchmarks/scoring_latency.py --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time

import numpy as np
from threadpoolctl import threadpool_limits


def _fit(d_h: int, seed: int):
    from vlascope_gym import scoring

    rollouts = scoring.make_synthetic_rollouts(
        n_tasks=3, n_id=4, n_ood=3, d_model=64, d_h=d_h, seed=seed
    ).materialize()
    model = scoring.VLAScope().fit(rollouts)
    cases = [r for r in rollouts if r.is_ood and r.T == 220][:4]
    return model, cases


def paper_scorer(model):
    """The paper's scorer: each call recomputes the features and applies each component."""
    from vlascope_gym.scoring.features import action_features
    from vlascope_gym.taxonomy import SHIFT_TYPES

    pipe = model.risk_pipeline_
    rep = pipe.named_steps["features"].named_transformers_["representation"]
    s_h, pca = rep.named_steps["scale"], rep.named_steps["pca"]
    s_x, clf = pipe.named_steps["scale"], pipe.named_steps["classifier"]
    k_min = model.k_min

    def score(ood_type, commands, representations):
        onehot = np.zeros(len(SHIFT_TYPES))
        onehot[SHIFT_TYPES.index(ood_type)] = 1.0
        s = action_features(commands)
        h_bar = representations[k_min - 1 : len(commands)].mean(axis=0, dtype=np.float64)
        r = pca.transform(s_h.transform(h_bar[None]))[0]
        x = np.concatenate([onehot, s, r])[None]
        return float(clf.predict_proba(s_x.transform(x))[0, 1])

    return score


def _time_recompute(fn, case, k: int, repeats: int, warmup: int) -> list[float]:
    commands, reps = case.commands[:k], case.representations[:k]
    for _ in range(warmup):
        fn(commands, reps)
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn(commands, reps)
        out.append(time.perf_counter_ns() - t0)
    return out


def _time_session(model, case, ood_type: str, k: int, repeats: int, warmup: int) -> list[float]:
    commands = list(case.commands)
    reps = list(case.representations)
    out = []
    for i in range(warmup + repeats):
        session = model.session(ood_type)
        for j in range(k - 1):
            session.update(commands[j], reps[j])
        # the policy has just produced this step's command and (float32) representation
        command, h = commands[k - 1].copy(), reps[k - 1].copy()
        t0 = time.perf_counter_ns()
        session.update(command, h)
        if i >= warmup:
            out.append(time.perf_counter_ns() - t0)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--d-h", type=int, default=4096, help="representation dimension")
    parser.add_argument("--steps", type=int, nargs="+", default=[10, 30, 60, 120, 219])
    parser.add_argument("--runs", type=int, default=5, help="independent timing runs")
    parser.add_argument("--repeats", type=int, default=40, help="timed calls per case and run")
    parser.add_argument("--warmup", type=int, default=10, help="untimed calls per case and run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args(argv)

    from vlascope_gym import scoring

    with threadpool_limits(1):
        print(f"fitting a model with d_h = {args.d_h} on a small synthetic set ...", flush=True)
        model, cases = _fit(args.d_h, args.seed)
        scorer = scoring.load(model.export(tempfile.mkdtemp(prefix="vlascope-latency-")))
        types = [model.characterize(c.z0).type for c in cases]
        paper = paper_scorer(model)
        for case, t in zip(cases, types, strict=True):
            for k in args.steps:
                c, h = case.commands[:k], case.representations[:k]
                assert abs(paper(t, c, h) - model.recompute_risk(t, c, h)) < 1e-9
        names = ("paper", "pipeline", "onnx", "session")
        runs = {name: {k: [] for k in args.steps} for name in names}
        for run in range(args.runs):
            for k in args.steps:
                calls = {name: [] for name in runs}
                for case, t in zip(cases, types, strict=True):
                    calls["paper"] += _time_recompute(
                        lambda c, h, t=t: paper(t, c, h),
                        case,
                        k,
                        args.repeats,
                        args.warmup,
                    )
                    calls["pipeline"] += _time_recompute(
                        lambda c, h, t=t: model.recompute_risk(t, c, h),
                        case,
                        k,
                        args.repeats,
                        args.warmup,
                    )
                    calls["onnx"] += _time_recompute(
                        lambda c, h, t=t: scorer.recompute_risk(t, c, h),
                        case,
                        k,
                        args.repeats,
                        args.warmup,
                    )
                    calls["session"] += _time_session(
                        model, case, t, k, 5 * args.repeats, args.warmup
                    )
                for name, values in calls.items():
                    runs[name][k].append(float(np.median(values)))
            print(f"run {run + 1}/{args.runs} done", flush=True)

    # median over runs of each run's median, in microseconds
    table = {k: {name: np.median(runs[name][k]) / 1000.0 for name in runs} for k in args.steps}
    print()
    print(
        f"d_h = {args.d_h}, one BLAS thread, {platform.processor() or platform.machine()}, "
        f"Python {sys.version.split()[0]}, NumPy {np.__version__}, "
        f"{args.runs} runs, medians in microseconds"
    )
    print()
    print(
        "| step | paper's recompute, scikit-learn | whole Pipeline | recompute, ONNX "
        "| session.update | paper / session |"
    )
    print("|---:|---:|---:|---:|---:|---:|")
    for k, row in table.items():
        ratio = row["paper"] / row["session"]
        print(
            f"| {k} | {row['paper']:.1f} | {row['pipeline']:.1f} | {row['onnx']:.1f} "
            f"| {row['session']:.1f} | {ratio:.0f}x |"
        )
    first, last = args.steps[0], args.steps[-1]
    flat = table[last]["session"] / table[first]["session"]
    print()
    print(f"session step {last} / step {first}: {flat:.2f} (target < 1.2, flat in k)")
    if 60 in table:
        at60 = table[60]["paper"] / table[60]["session"]
        print(f"paper's recompute / session at step 60: {at60:.0f}x (target >= 20x)")
    worst = max(r["session"] for r in table.values())
    print(f"slowest session median: {worst:.1f} us (target <= 8 us)")
    print(f"load average at the end: {os.getloadavg()[0]:.2f} (a shared machine inflates all)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {"d_h": args.d_h, "steps": {str(k): v for k, v in table.items()}}, f, indent=2
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
