"""The rows ``S_h`` and the representation PCA are fitted on, stored in bounded blocks.

A risk model's representation transform is fitted on the aggregated representation of
each OOD training rollout at up to ``n_pca_prefixes`` (8) evenly spaced prefixes: about
11,200 rows of ``d_h = 4096`` at the paper's scale, 368 MB in float64. They are formed in
float64 from the rollout's own dtype (float16 in a store) one rollout at a time while
the collection is read, and kept here in blocks of :data:`BLOCK_BYTES`, so that

* nothing of the size of the whole set is ever allocated twice: a fit copies the rows it
  uses into the one matrix it fits on, and with ``consume=True`` (a one-off fit, which
  reads the collection for itself) drops each block as soon as it is copied, so the
  rows and the matrix coexist for one block at most;
* each block is its own allocation (at full size larger than glibc's largest mmap
  threshold, 32 MiB), so a dropped block goes back to the operating system instead of
  staying in the heap; blocks start small and double up to that size, so a small
  collection does not reserve 64 MiB.

Rows are stored in ``dtype``: float64 for the aggregates that are means (formed in
float64), the representations' own dtype for ``aggregation = "current"``, whose rows are
single steps and so exact in it (float16 from a store: a quarter of the memory). A row
that ``dtype`` cannot hold exactly widens the whole store to float64 once.

The values are exactly those the fit has always used: float64 aggregates; the head
columns of the matrix (one-hot type and action features) are passthrough columns of the
fitted ``ColumnTransformer``, which learns nothing from them, so they are left zero.
"""

from __future__ import annotations

import numpy as np

BLOCK_BYTES = 64 << 20
"""Size of one full storage block (the rows of one block are contiguous)."""


class PcaRows:
    """Per-rollout blocks of ``d``-dimensional rows, appended in rollout order.

    Example:
        >>> import numpy as np
        >>> rows = PcaRows(n_rollouts=3, dim=2)
        >>> rows.append(0, np.ones((2, 2))); rows.append(2, np.full((1, 2), 5.0))
        >>> rows.counts.tolist(), rows.n_rows
        ([2, 0, 1], 3)
        >>> rows.matrix([0, 2], head=1).tolist()
        [[0.0, 1.0, 1.0], [0.0, 1.0, 1.0], [0.0, 5.0, 5.0]]
    """

    def __init__(
        self, n_rollouts: int, dim: int, block_bytes: int = BLOCK_BYTES, dtype=np.float64
    ) -> None:
        self.dim = int(dim)
        self.dtype = np.dtype(dtype)
        self.block_rows = max(1, int(block_bytes) // (self.dtype.itemsize * self.dim))
        self.starts = np.zeros(n_rollouts, dtype=np.int64)
        self.counts = np.zeros(n_rollouts, dtype=np.int64)
        self.n_rows = 0
        self._blocks: list[np.ndarray | None] = []
        self._block_starts: list[int] = []
        self._capacity = 0

    def append(self, i: int, rows: np.ndarray) -> None:
        """Store rollout ``i``'s ``(m, dim)`` rows (rollouts must come in ascending order)."""
        rows = np.asarray(rows)
        if self.dtype != np.float64 and not np.array_equal(rows.astype(self.dtype), rows):
            self._widen()
        self.starts[i], self.counts[i] = self.n_rows, len(rows)
        done = 0
        while done < len(rows):
            if self.n_rows == self._capacity:
                size = min(self.block_rows, max(64, self._capacity))
                self._blocks.append(np.empty((size, self.dim), dtype=self.dtype))
                self._block_starts.append(self._capacity)
                self._capacity += size
            block, offset = self._blocks[-1], self.n_rows - self._block_starts[-1]
            n = min(len(rows) - done, len(block) - offset)
            block[offset : offset + n] = rows[done : done + n]
            done += n
            self.n_rows += n

    def _widen(self) -> None:
        self.dtype = np.dtype(np.float64)
        self._blocks = [b.astype(np.float64) for b in self._blocks]

    def trim(self) -> None:
        """Shrink the last block to the rows it holds (the end of the reading pass)."""
        if self._blocks and self.n_rows < self._capacity:
            self._blocks[-1] = self._blocks[-1][: self.n_rows - self._block_starts[-1]].copy()
            self._capacity = self.n_rows

    def _copy_into(self, out: np.ndarray, positions: np.ndarray, consume: bool) -> None:
        """``out[j] = row positions[j]`` block by block (``positions`` ascending)."""
        bounds = np.searchsorted(positions, [*self._block_starts, self._capacity])
        for b, start in enumerate(self._block_starts):
            lo, hi = bounds[b], bounds[b + 1]
            if hi > lo:
                if self._blocks[b] is None:
                    raise ValueError("these PCA rows were consumed by an earlier fit")
                first = positions[lo] - start
                if positions[hi - 1] - positions[lo] == hi - lo - 1:  # a run: no temporary
                    out[lo:hi] = self._blocks[b][first : first + hi - lo]
                else:
                    out[lo:hi] = self._blocks[b][positions[lo:hi] - start]
            if consume:
                self._blocks[b] = None

    def matrix(self, rollouts, head: int, consume: bool = False) -> np.ndarray:
        """The rows of ``rollouts`` (ascending indices) as one ``(n, head + dim)`` float64
        matrix whose first ``head`` columns are zero.

        ``consume=True`` drops every block once it is copied (also blocks of rollouts not
        asked for): the store cannot be used again, and never coexists with the matrix
        for more than one block.
        """
        idx = np.asarray(rollouts, dtype=np.int64)
        if len(idx) > 1 and (np.diff(idx) <= 0).any():
            raise ValueError("rollouts must be ascending indices")
        counts = self.counts[idx]
        positions = np.repeat(self.starts[idx] - np.cumsum(counts) + counts, counts)
        positions += np.arange(int(counts.sum()))
        out = np.zeros((len(positions), head + self.dim))
        self._copy_into(out[:, head:], positions, consume)
        return out
