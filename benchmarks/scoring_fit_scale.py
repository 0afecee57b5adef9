"""Fit time and peak memory of ``VLAScope.fit`` on a paper-scale synthetic set, read lazily.

The set is :func:`vlascope_gym.scoring.make_synthetic_rollouts` at its defaults: 10 tasks x
(50 in-distribution + 7 x 20 shifted) = 1,900 rollouts, ``z0`` of 8,192 values,
``d_h = 4096``, failures running the whole 220-action budget. It is a lazy Sequence: each
rollout is regenerated from its own seed when the fit reads it, so at most one rollout's
representations (220 x 4096 float32) exist at a time, as with an on-disk store. Peak
memory is the process's maximum resident set size (``ru_maxrss``, imports included); with
``--tracemalloc`` also the peak of traced Python and NumPy allocations.

    python benchmarks/scoring_fit_scale.py                 # the paper's scale, one fit
    python benchmarks/scoring_fit_scale.py --n-id 10 --n-ood 4  # a quick, smaller run
    python benchmarks/scoring_fit_scale.py --cv            # also the whole cross-validation

Fit time includes regenerating the rollouts (``generation``, measured separately as one
pass over the set, is reported beside it).
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
import tracemalloc


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n-tasks", type=int, default=10)
    parser.add_argument("--n-id", type=int, default=50)
    parser.add_argument("--n-ood", type=int, default=20)
    parser.add_argument("--d-model", type=int, default=4096)
    parser.add_argument("--d-h", type=int, default=4096)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cv", action="store_true", help="also run cross_validate")
    parser.add_argument("--tracemalloc", action="store_true", help="trace allocations too")
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args(argv)

    from vlascope_gym import scoring

    rollouts = scoring.make_synthetic_rollouts(
        args.n_tasks,
        args.n_id,
        args.n_ood,
        d_model=args.d_model,
        d_h=args.d_h,
        seed=args.seed,
    )
    result = {
        "rollouts": len(rollouts),
        "z0_dim": 2 * args.d_model,
        "d_h": args.d_h,
        "rss_after_imports_mib": round(_rss_mib(), 1),
    }
    t0 = time.perf_counter()
    for i in range(len(rollouts)):
        rollouts[i]
    result["generation_pass_s"] = round(time.perf_counter() - t0, 1)
    print(f"one pass over {len(rollouts)} lazy rollouts: {result['generation_pass_s']} s")

    if args.tracemalloc:
        tracemalloc.start()
    t0 = time.perf_counter()
    model = scoring.VLAScope(verbose=True).fit(rollouts)
    result["fit_s"] = round(time.perf_counter() - t0, 1)
    if args.tracemalloc:
        result["fit_traced_peak_mib"] = round(tracemalloc.get_traced_memory()[1] / 2**20, 1)
        tracemalloc.stop()
    result["peak_rss_mib"] = round(_rss_mib(), 1)
    result["training_summary"] = model.training_summary_
    print(f"fit: {result['fit_s']} s, peak RSS {result['peak_rss_mib']} MiB")

    if args.cv:
        t0 = time.perf_counter()
        report = scoring.cross_validate(rollouts, scoring.VLAScope(), progress=True)
        result["cv_s"] = round(time.perf_counter() - t0, 1)
        result["cv_peak_rss_mib"] = round(_rss_mib(), 1)
        result["cv"] = {
            "ood": {k: v for k, v in report.ood.items() if k != "per_type"},
            "risk": [report.risk_at(k) for k in (10, 30, 60, 90, 120, 160, 200, 219)],
            "progress": [report.progress_at(f) for f in (0.25, 0.5, 0.75, 1.0)],
            "risk_change": report.risk_change(),
        }
        print(f"cross-validation: {result['cv_s']} s, peak RSS {result['cv_peak_rss_mib']} MiB")

    print(json.dumps(result, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
