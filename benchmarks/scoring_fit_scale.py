"""Fit time and peak memory of ``VLAScope.fit`` on a paper-scale synthetic set, read lazily.

The set is :func:`vlascope_gym.scoring.make_synthetic_rollouts` at its defaults: 10 tasks x
(50 in-distribution + 7 x 20 shifted) = 1,900 rollouts, ``z0`` of 8,192 values,
``d_h = 4096``, failures running the whole 220-action budget, in ``--dtype`` (float16 by
default, as the rollout store holds representations). It is a lazy Sequence: each
rollout is regenerated from its own seed when the fit reads it, so at most one rollout's
representations exist at a time, as with an on-disk store.

Memory is the resident set size (RSS) above the baseline after imports (the lazy set
built, nothing read), sampled every 5 ms from ``/proc/self/statm`` by a thread, overall and
per stage of the fit; the stages are the fit's own (``training_summary_["read_seconds"]``
and ``["stage_seconds"]``, consecutive, in this order): ``read`` (one pass over the set:
metadata, ``z0``, action features, the PCA rows), ``representation_transform`` (``S_h``
and the PCA), ``characterizer`` (Module 1, with the inner type classifiers) and
``risk_classifier`` (a second pass projecting every step, ``S_x``, the classifier). With
``--tracemalloc`` also the peak of traced Python and NumPy allocations, overall and as
sampled per stage (LIBLINEAR's copy of its input is C memory that tracemalloc does not
see). The load average is
recorded, and the CPU time beside the wall time: the machine is shared, so wall times
vary with the load; memory does not.

    python benchmarks/scoring_fit_scale.py                      # paper scale, float16
    python benchmarks/scoring_fit_scale.py --dtype float32
    python benchmarks/scoring_fit_scale.py --n-id 9 --n-ood 3   # 300 rollouts, quick
    python benchmarks/scoring_fit_scale.py --cv                 # also cross_validate
    python benchmarks/scoring_fit_scale.py --store DIR          # a store on disk, e.g. one
                                            # written by benchmarks/synthetic_store.py

Fit time includes regenerating the rollouts, twice (``generation_pass_s``, one pass over
the set measured alone, is reported beside it), or with ``--store`` reading them.

What is held at each stage's peak, paper scale, float16 input: peak RSS in MiB above the
after-imports baseline (about 185 MiB), per stage; "before" is the fit of commit bcfd996
(staged by wrapping its methods, tracemalloc on), "after" this one (this script). Sizes:
``z0`` 1,900 x 8,192; 11,200 PCA rows (8 prefixes of 1,400 OOD rollouts) x 4,096;
213,021 risk prefixes x 53; action features of every step, 31 MiB, both times.

    stage            before  after  held at the stage's peak (MiB)
    read                578    506  before: z0 in float64 (119), the PCA rows with 21
                                    head columns (352); after: z0 in float32 (59), the
                                    PCA rows in 64 MiB blocks (350)
    S_h + PCA         1,638    527  before: + the rows concatenated (352), S_h's output
                                    (350), the PCA's centred copy (350), S_h's variance
                                    two temporaries of 350 before those; after: the one
                                    matrix (350) and at most one block, standardised and
                                    centred in place, each block dropped once copied
    characterizer     1,036    642  both: + z0 rows in float64 (119), the text half
                                    standardised (60) and weighted (60), the
                                    ColumnTransformer's hstack (119), LIBLINEAR's sparse
                                    copy (238, C memory that tracemalloc misses); after,
                                    the PCA rows are gone by then (S_h/PCA run first)
    risk classifier     817    344  before: prefix blocks (86), their vstack (86), S_x's
                                    variance (2 x 86) and output (86); after: one
                                    preallocated matrix (86), standardised in place, and
                                    one variance temporary (86)

The whole fit peaked at 1,638 MiB before (373 s at load average 5-7.5) and 642 MiB after.
Idle (load average 0.7-2.4): from a float16 store (``--store``) 631 MiB in 68.6 s wall
(96.6 s CPU); lazily generated float16 642 MiB in 116.2 s, float32 643 MiB in 107.6 s (each
regenerates the rollouts twice; one pass alone takes 42-58 s).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import threading
import time
import tracemalloc

import numpy as np

STAGES = ("read", "representation_transform", "characterizer", "risk_classifier")


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class RssSampler(threading.Thread):
    """``(perf_counter, RSS MiB, traced MiB)`` every ``interval`` seconds until :meth:`stop`
    (traced: tracemalloc's current total, 0 when it is not tracing)."""

    def __init__(self, interval: float = 0.005) -> None:
        super().__init__(daemon=True)
        self.interval, self.samples = interval, []
        self._stop_event = threading.Event()

    def run(self) -> None:
        while not self._stop_event.is_set():
            traced = tracemalloc.get_traced_memory()[0] / 2**20
            self.samples.append((time.perf_counter(), _rss_mib(), traced))
            self._stop_event.wait(self.interval)

    def stop(self) -> np.ndarray:
        self._stop_event.set()
        self.join()
        return np.array(self.samples)


def stage_table(samples: np.ndarray, start: float, summary: dict, baseline: float) -> dict:
    """Per stage: seconds and peak RSS above ``baseline``, from the fit's stage times."""
    seconds = [summary["read_seconds"]] + [summary["stage_seconds"][s] for s in STAGES[1:]]
    out, t = {}, start
    for name, s in zip(STAGES, seconds, strict=True):
        inside = (samples[:, 0] >= t) & (samples[:, 0] <= t + s)
        peak = samples[inside, 1:].max(axis=0) if inside.any() else np.full(2, np.nan)
        out[name] = {"s": round(s, 1), "peak_rss_above_baseline_mib": round(peak[0] - baseline)}
        if peak[1] > 0:
            out[name]["traced_peak_mib"] = round(peak[1])
        t += s
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n-tasks", type=int, default=10)
    parser.add_argument("--n-id", type=int, default=50)
    parser.add_argument("--n-ood", type=int, default=20)
    parser.add_argument("--d-model", type=int, default=4096)
    parser.add_argument("--d-h", type=int, default=4096)
    parser.add_argument("--dtype", choices=("float16", "float32"), default="float16")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--store", help="fit on this rollout store (RolloutDataset) instead of the lazy set"
    )
    parser.add_argument("--cv", action="store_true", help="also run cross_validate")
    parser.add_argument("--tracemalloc", action="store_true", help="trace allocations too")
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args(argv)

    from vlascope_gym import scoring

    if args.store:
        from vlascope_gym.data import RolloutDataset

        rollouts = RolloutDataset(args.store)
        first = rollouts[0]
        dims = first.z0.shape[0], first.representations.shape[1]
        dtype = str(first.representations.dtype)
    else:
        rollouts = scoring.make_synthetic_rollouts(
            args.n_tasks,
            args.n_id,
            args.n_ood,
            d_model=args.d_model,
            d_h=args.d_h,
            seed=args.seed,
            dtype=getattr(np, args.dtype),
        )
        dims, dtype = (2 * args.d_model, args.d_h), args.dtype
    baseline = _rss_mib()
    result = {
        "source": args.store or "make_synthetic_rollouts (lazy)",
        "rollouts": len(rollouts),
        "z0_dim": dims[0],
        "d_h": dims[1],
        "dtype": dtype,
        "rss_after_imports_mib": round(baseline, 1),
        "loadavg_before": os.getloadavg(),
    }
    t0, cpu0 = time.perf_counter(), time.process_time()
    for i in range(len(rollouts)):
        rollouts[i]
    result["generation_pass_s"] = round(time.perf_counter() - t0, 1)
    result["generation_pass_cpu_s"] = round(time.process_time() - cpu0, 1)
    print(f"one pass over {len(rollouts)} rollouts: {result['generation_pass_s']} s")

    if args.tracemalloc:
        tracemalloc.start()
    sampler = RssSampler()
    sampler.start()
    t0, cpu0 = time.perf_counter(), time.process_time()
    model = scoring.VLAScope(verbose=True).fit(rollouts)
    result["fit_s"] = round(time.perf_counter() - t0, 1)
    result["fit_cpu_s"] = round(time.process_time() - cpu0, 1)
    samples = sampler.stop()
    if args.tracemalloc:
        result["fit_traced_peak_mib"] = round(tracemalloc.get_traced_memory()[1] / 2**20, 1)
        tracemalloc.stop()
    result["loadavg_after"] = os.getloadavg()
    result["peak_rss_above_baseline_mib"] = round(samples[:, 1].max() - baseline)
    result["max_rss_mib"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    result["stages"] = stage_table(samples, t0, model.training_summary_, baseline)
    result["training_summary"] = model.training_summary_
    print(
        f"fit: {result['fit_s']} s ({result['fit_cpu_s']} s CPU), peak RSS "
        f"{result['peak_rss_above_baseline_mib']} MiB above the {baseline:.0f} MiB after "
        f"imports; load {result['loadavg_after'][0]:.1f}"
    )
    for name, row in result["stages"].items():
        traced = f"  traced {row['traced_peak_mib']} MiB" if "traced_peak_mib" in row else ""
        print(
            f"  {name:<26} {row['s']:>7.1f} s  {row['peak_rss_above_baseline_mib']:>6} MiB{traced}"
        )

    if args.cv:
        t0 = time.perf_counter()
        report = scoring.cross_validate(rollouts, scoring.VLAScope(), progress=True)
        result["cv_s"] = round(time.perf_counter() - t0, 1)
        result["cv_peak_rss_mib"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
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
