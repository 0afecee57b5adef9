"""A deterministic, offline instruction encoder for the instruction-conditioned baselines.

ActProbe conditions its recurrent state on a fixed sentence embedding of the task
instruction (1,024-dimensional in its authors' code, from a pretrained sentence encoder),
and the instruction-context logistic baseline shares that embedding. Nothing here may
download weights, so this module replaces the sentence encoder with a documented,
dependency-free one of the same dimension.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import scipy.sparse as sp
from sklearn.feature_extraction.text import HashingVectorizer

DEFAULT_DIM = 1024
"""Output dimension, chosen to match ActProbe's 1,024-dimensional sentence embedding (which
also gives its published ~24 K parameter count)."""


class InstructionEncoder:
    """Hashed character n-grams, projected to ``dim`` dimensions by a seeded random projection.

    The encoding of an instruction is computed in three steps:

    1. Lower-case the text and take its character n-grams of lengths ``ngram_range``
       inside word boundaries (scikit-learn's ``char_wb`` analyzer, which pads each word
       with one space), count them and hash each into one of ``n_buckets`` signed buckets
       with MurmurHash3 (scikit-learn's :class:`~sklearn.feature_extraction.text.HashingVectorizer`,
       seed 0; the hash does not depend on ``PYTHONHASHSEED``, the platform or the version).
    2. Project the ``n_buckets``-dimensional count vector to ``dim`` dimensions with a sparse
       random sign matrix: bucket ``b`` adds its value, times a random sign, to
       ``nnz_per_bucket`` random output coordinates. The matrix is drawn once from
       ``numpy.random.default_rng(seed)``.
    3. L2-normalise the result (the empty string maps to the zero vector).

    Instructions that share words and word fragments therefore get high cosine similarity
    (a paraphrase keeps most character n-grams), unrelated instructions near zero. It knows
    no synonyms, which a pretrained sentence encoder would; the baselines only need a fixed,
    reproducible instruction signature.

    Example:
        >>> enc = InstructionEncoder()
        >>> a = enc.encode("pick up the black bowl on the plate and place it on the plate")
        >>> b = enc.encode("pick up the black bowl next to the plate and place it on the plate")
        >>> c = enc.encode("open the top drawer of the cabinet")
        >>> a.shape, round(float(a @ a), 6)
        ((1024,), 1.0)
        >>> bool(a @ b > 0.8 > 0.5 > a @ c)
        True
    """

    def __init__(
        self,
        dim: int = DEFAULT_DIM,
        *,
        ngram_range: tuple[int, int] = (2, 4),
        n_buckets: int = 2**18,
        nnz_per_bucket: int = 8,
        seed: int = 0,
    ) -> None:
        if not isinstance(dim, int | np.integer) or dim < 1:
            raise ValueError(f"dim must be a positive integer, got {dim!r}")
        lo, hi = ngram_range
        if not (isinstance(lo, int) and isinstance(hi, int) and 1 <= lo <= hi):
            raise ValueError(
                f"ngram_range must be (lo, hi) with 1 <= lo <= hi, got {ngram_range!r}"
            )
        if n_buckets < dim:
            raise ValueError(f"n_buckets must be at least dim ({dim}), got {n_buckets}")
        if not 1 <= nnz_per_bucket <= dim:
            raise ValueError(f"nnz_per_bucket must be in [1, dim={dim}], got {nnz_per_bucket}")
        self.dim = int(dim)
        self.ngram_range = (lo, hi)
        self.n_buckets = int(n_buckets)
        self.nnz_per_bucket = int(nnz_per_bucket)
        self.seed = int(seed)
        self._hasher = HashingVectorizer(
            analyzer="char_wb",
            ngram_range=self.ngram_range,
            n_features=self.n_buckets,
            lowercase=True,
            alternate_sign=True,
            norm=None,
        )
        self._projection = _projection(self.n_buckets, self.dim, self.nnz_per_bucket, self.seed)
        self._cache: dict[str, np.ndarray] = {}

    def encode(self, instruction: str) -> np.ndarray:
        """The ``(dim,)`` float32 unit vector of one instruction (a fresh copy)."""
        if not isinstance(instruction, str):
            raise TypeError(
                f"instruction must be a str, got {type(instruction).__name__}; pass the text "
                "the policy was shown (Rollout.instruction)"
            )
        cached = self._cache.get(instruction)
        if cached is None:
            counts = self._hasher.transform([instruction])
            vec = np.asarray((counts @ self._projection).todense(), dtype=np.float64).ravel()
            norm = np.linalg.norm(vec)
            cached = (vec / norm if norm > 0 else vec).astype(np.float32)
            self._cache[instruction] = cached
        return cached.copy()

    def encode_many(self, instructions) -> np.ndarray:
        """``(n, dim)`` float32 encodings of a sequence of instructions."""
        instructions = list(instructions)
        if not instructions:
            return np.zeros((0, self.dim), dtype=np.float32)
        return np.stack([self.encode(text) for text in instructions])

    def __repr__(self) -> str:
        return (
            f"InstructionEncoder(dim={self.dim}, ngram_range={self.ngram_range}, "
            f"n_buckets={self.n_buckets}, nnz_per_bucket={self.nnz_per_bucket}, seed={self.seed})"
        )


@lru_cache(maxsize=4)
def _projection(n_buckets: int, dim: int, nnz: int, seed: int) -> sp.csr_matrix:
    # Cached across encoders with the same settings: it takes ~0.1 s and ~25 MB to build.
    rng = np.random.default_rng(seed)
    cols = _distinct_columns(rng, n_buckets, dim, nnz)
    signs = rng.choice(np.array([-1.0, 1.0]), size=(n_buckets, nnz))
    rows = np.repeat(np.arange(n_buckets), nnz)
    # 1/sqrt(nnz) keeps the squared norm of a count vector unchanged in expectation.
    values = signs.ravel() / np.sqrt(nnz)
    return sp.csr_matrix((values, (rows, cols.ravel())), shape=(n_buckets, dim))


def _distinct_columns(rng: np.random.Generator, n_rows: int, dim: int, nnz: int) -> np.ndarray:
    """``(n_rows, nnz)`` column indices, distinct within each row, uniform over subsets."""
    cols = rng.integers(0, dim, size=(n_rows, nnz))
    while True:
        srt = np.sort(cols, axis=1)
        dup_rows = np.flatnonzero((srt[:, 1:] == srt[:, :-1]).any(axis=1))
        if dup_rows.size == 0:
            return cols
        # Redraw whole rows that collided: rejection sampling stays uniform over subsets.
        cols[dup_rows] = rng.integers(0, dim, size=(dup_rows.size, nnz))
