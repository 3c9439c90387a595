"""Gaussian radial basis functions on a per-axis lattice of centres (docs/rbf.md, "Basis").

The Gaussian factorises over axes, so the features of n points cost n * sum(counts)
exponentials, and evaluation contracts one axis at a time in chunks, never holding more than
:data:`CHUNK_ENTRIES` feature entries.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["CHUNK_ENTRIES", "GaussianRBF", "as_counts"]

#: Feature-matrix entries evaluated at once (chunking of large point sets).
CHUNK_ENTRIES = 1 << 22


@dataclass(frozen=True)
class GaussianRBF:
    """Gaussian RBFs on a per-axis lattice of centres over the box ``[lower, upper]``.

    Feature ``i`` (C order over ``counts``) is ``exp(-sum_d eps_d^2 (x_d - c_{i,d})^2)``.
    """

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    counts: tuple[int, ...]
    epsilon: tuple[float, ...]

    def __post_init__(self) -> None:
        lo = tuple(float(v) for v in self.lower)
        hi = tuple(float(v) for v in self.upper)
        d = len(lo)
        counts = tuple(int(c) for c in np.broadcast_to(np.asarray(self.counts), (d,)))
        eps = tuple(float(e) for e in np.broadcast_to(np.asarray(self.epsilon, float), (d,)))
        if len(hi) != d or d == 0:
            raise ValueError(f"RBF box bounds differ in dimension: {lo} vs {hi}")
        if any(not (h > low) for low, h in zip(lo, hi)):
            raise ValueError(f"RBF box upper bound must exceed the lower bound: {lo} .. {hi}")
        if any(c < 1 for c in counts):
            raise ValueError(f"RBF centres per axis must be at least 1, got {counts}")
        if any(not (np.isfinite(e) and e > 0) for e in eps):
            raise ValueError(f"RBF epsilon must be positive and finite, got {eps}")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)
        object.__setattr__(self, "counts", counts)
        object.__setattr__(self, "epsilon", eps)

    @property
    def ndim(self) -> int:
        return len(self.counts)

    @property
    def n_features(self) -> int:
        return int(np.prod(self.counts))

    def axis_centres(self, axis: int) -> np.ndarray:
        lo, hi, m = self.lower[axis], self.upper[axis], self.counts[axis]
        return lo + (np.arange(m) + 0.5) * (hi - lo) / m

    def centres(self) -> np.ndarray:
        """All centres, ``(n_features, ndim)``, in feature order."""
        mesh = np.meshgrid(*[self.axis_centres(a) for a in range(self.ndim)], indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=1)

    def features(self, points: np.ndarray) -> np.ndarray:
        """Feature matrix ``(n, n_features)`` of ``points`` (n, ndim)."""
        factors = self.axis_factors(points)
        out = np.ones((len(factors[0]), 1))
        for fa in factors:
            out = (out[:, :, None] * fa[:, None, :]).reshape(len(fa), -1)
        return out

    def axis_factors(self, points: np.ndarray) -> list[np.ndarray]:
        """Per-axis Gaussian factors ``exp(-eps_d^2 (x_d - c_d)^2)``, each ``(n, counts[d])``."""
        x = np.asarray(points, float).reshape(-1, self.ndim)
        return [np.exp(-(self.epsilon[a] ** 2) * (x[:, a : a + 1] - self.axis_centres(a)) ** 2)
                for a in range(self.ndim)]

    def evaluate(self, points: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
        """``features(points) @ coeffs`` for coefficients ``(n_features, K)``, chunked.

        One function (K = 1, the value form) is evaluated by contracting one axis at a time
        (a matrix product for the first axis, then per-point products), which never forms the
        ``(n, n_features)`` feature matrix; several (the Q-form's one per action) go through
        chunks of the feature matrix and one matrix product, which is faster there.
        """
        x = np.asarray(points, float).reshape(-1, self.ndim)
        c = np.asarray(coeffs, float).reshape(self.n_features, -1)
        k = c.shape[1]
        out = np.empty((len(x), k))
        if k > 1 or self.ndim == 1:
            step = max(1, CHUNK_ENTRIES // self.n_features)
            for s in range(0, len(x), step):
                out[s : s + step] = self.features(x[s : s + step]) @ c
            return out
        rest = self.n_features // self.counts[0]
        step = max(1, CHUNK_ENTRIES // rest)
        c0 = c.reshape(self.counts[0], rest)
        for s in range(0, len(x), step):
            factors = self.axis_factors(x[s : s + step])
            t = factors[0] @ c0  # (n, m_1 * ... * m_{d-1})
            for f in factors[1:]:
                t = np.einsum("ni,nir->nr", f, t.reshape(len(f), f.shape[1], -1))
            out[s : s + step, 0] = t.reshape(-1)
        return out

    def evaluate_shifted_lattice(self, axes: Sequence[np.ndarray], shifts: np.ndarray,
                                 coeffs: np.ndarray) -> np.ndarray:
        """The fitted functions on the lattice ``axes[0] x axes[1] x ...`` (state-axis order)
        moved by each row of ``shifts`` (J, ndim), contracting one axis factor at a time.

        Returns ``(J, len(axes[0]), ..., len(axes[-1]), K)`` for coefficients
        ``(n_features, K)``; batched over the shifts.
        """
        d = np.asarray(shifts, float).reshape(-1, self.ndim)
        c = np.asarray(coeffs, float).reshape(self.n_features, -1)
        n_shift, k = len(d), c.shape[1]
        t = np.broadcast_to(c.reshape(1, 1, self.counts[0], -1),
                            (n_shift, 1, self.counts[0], c.size // self.counts[0]))
        for a, pts in enumerate(axes):
            p = np.asarray(pts, float).reshape(1, -1, 1) + d[:, a].reshape(-1, 1, 1)
            f = np.exp(-(self.epsilon[a] ** 2) * (p - self.axis_centres(a)) ** 2)  # (J, n, m)
            n_pts, n_in, rest = t.shape[1], t.shape[2], t.shape[3]
            # batched (n_a x m_a) @ (m_a x P*R), then back to (J, P, n_a, R)
            t = np.matmul(f, t.transpose(0, 2, 1, 3).reshape(n_shift, n_in, n_pts * rest))
            t = t.reshape(n_shift, -1, n_pts, rest).transpose(0, 2, 1, 3)
            nxt = self.counts[a + 1] if a + 1 < self.ndim else 1
            t = t.reshape(n_shift, -1, nxt, t.shape[-1] // nxt)
        return t.reshape(n_shift, *[len(np.asarray(x).reshape(-1)) for x in axes], k)

    def to_dict(self) -> dict:
        return {"lower": list(self.lower), "upper": list(self.upper),
                "centres": list(self.counts), "epsilon": list(self.epsilon)}



def as_counts(centres: Sequence[int] | int, ndim: int) -> tuple[int, ...]:
    """Centres per axis from one number (every axis) or one per axis.

    Parameters
    ----------
    centres : int or sequence of int
        Centres per axis, or one count for all axes.
    ndim : int
        Number of state axes.

    Returns
    -------
    tuple of int
        ``ndim`` positive counts (``ValueError`` otherwise).
    """
    arr = np.atleast_1d(np.asarray(centres))
    if arr.size == 1:
        arr = np.repeat(arr, ndim)
    if arr.shape != (ndim,) or not np.all(arr == np.round(arr)) or np.any(arr < 1):
        raise ValueError(f"RBF centres must be {ndim} positive integers (per axis), got {centres}")
    return tuple(int(v) for v in arr)

