"""Write a synthetic rollout store, by default at the paper's scale, for `vlascope evaluate`.

The rollouts come from the scoring core's generator
(:func:`vlascope_gym.scoring.make_synthetic_rollouts`: 10 tasks x (50 in-distribution + 7 x
20 shifted) = 1,900 rollouts, ``d_model = d_h = 4096``, budget 220) and go through the
store's own writer, so the result is exactly what `vlascope collect` would leave on disk
(one HDF5 file per rollout, float16 representations; about 2.7 GB at paper scale).
Writing resumes: rollouts already in the store are skipped.

    python benchmarks/synthetic_store.py /work/data/paper-scale [--n-id 50 --n-ood 20 ...]

`benchmarks/evaluate_paper_scale.py` times `vlascope evaluate` on such a store.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tqdm import tqdm

from vlascope_gym.data import RolloutWriter, list_rollout_ids
from vlascope_gym.scoring import make_synthetic_rollouts


def write_store(out: Path, *, progress: bool = True, **generator) -> int:
    """Write ``make_synthetic_rollouts(**generator)`` into ``out``; return how many
    rollouts were written now (the ones already there are skipped)."""
    rollouts = make_synthetic_rollouts(**generator)
    writer = RolloutWriter(
        out, agent={"name": "synthetic", "generator": "make_synthetic_rollouts", **generator}
    )
    done = set(list_rollout_ids(out))
    written = 0
    for i in tqdm(range(len(rollouts)), desc="writing rollouts", disable=not progress):
        rollout = rollouts[i]
        if rollout.rollout_id in done:
            continue
        writer.write(rollout)
        written += 1
    return written


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("out", type=Path, help="store directory (created; resumed if it exists)")
    p.add_argument("--n-tasks", type=int, default=10)
    p.add_argument("--n-id", type=int, default=50, help="in-distribution rollouts per task")
    p.add_argument("--n-ood", type=int, default=20, help="rollouts per task and shift type")
    p.add_argument("--d-model", type=int, default=4096, help="half the z0 length")
    p.add_argument("--d-h", type=int, default=4096, help="representation length")
    p.add_argument("--budget", type=int, default=220, help="action budget")
    p.add_argument("--seed", type=int, default=0)
    a = vars(p.parse_args())
    out = a.pop("out")
    n = write_store(out, **a)
    print(f"wrote {n} rollouts to {out}")


if __name__ == "__main__":
    main()
