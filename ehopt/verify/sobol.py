"""Scrambled Sobol points without importing ``scipy.stats`` (0.5-2 s per process).

``sobol(d, n, seed)`` returns the same points, bit for bit, as
``scipy.stats.qmc.Sobol(d, scramble=True, seed=seed).random(n)`` (tests/test_sobol.py compares
them): the Joe-Kuo direction numbers that SciPy ships, a left linear-matrix scramble and a
digital shift drawn from the same random stream in the same order, and the Gray-code order of
the points. Every command that checks a claim samples it first, so without this the verifier's
start-up would pay for all of ``scipy.stats`` (distributions, tests, ...) to get one sequence.

If SciPy's direction-number file cannot be found (a SciPy that moved it), the points come from
``scipy.stats.qmc`` itself: slower to import, the same numbers.
"""

from __future__ import annotations

import functools
import importlib.util
import zipfile
from pathlib import Path

import numpy as np

__all__ = ["sobol"]

_BITS = 30  # SciPy's default: 2**30 points at most, uint32 arithmetic


def _direction_file() -> Path | None:
    spec = importlib.util.find_spec("scipy")  # finds, does not import, the package
    for folder in (spec.submodule_search_locations or []) if spec else []:
        path = Path(folder) / "stats" / "_sobol_direction_numbers.npz"
        if path.is_file():
            return path
    return None


def _first_rows(path: Path, name: str, d: int) -> np.ndarray | None:
    """The first ``d`` rows of array ``name`` of the .npz (inflating only what precedes them)."""
    with zipfile.ZipFile(path) as archive, archive.open(f"{name}.npy") as f:
        version = np.lib.format.read_magic(f)
        read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                       else np.lib.format.read_array_header_2_0)
        shape, fortran, dtype = read_header(f)
        if dtype.hasobject or not shape or shape[0] < d:
            return None
        per_row = int(np.prod(shape[1:], dtype=np.int64))
        rows = shape[0] if fortran else d  # column-major: every column holds a part
        data = f.read(rows * per_row * dtype.itemsize)
    array = np.frombuffer(data, dtype=dtype).reshape((rows, *shape[1:]),
                                                     order="F" if fortran else "C")
    return array[:d]


@functools.cache
def _directions(d: int) -> tuple[tuple[int, ...], ...] | None:
    """Direction numbers ``v[dim][bit]`` (bit 0 the most significant of ``_BITS``), unscrambled."""
    path = _direction_file()
    if path is None:
        return None
    poly, vinit = (_first_rows(path, name, d) for name in ("poly", "vinit"))
    if poly is None or vinit is None:
        return None
    poly, vinit = [int(p) for p in poly], vinit.astype(np.int64).tolist()
    rows = []
    for k in range(d):
        if k == 0:  # the first coordinate is the van der Corput sequence
            m_k = [1] * _BITS
        else:
            # Bratley & Fox's recurrence for the primitive polynomial poly[k] of degree s
            p = poly[k]
            s = p.bit_length() - 1
            m_k = [int(v) for v in vinit[k][:s]]
            for j in range(s, _BITS):
                new = m_k[j - s]
                for i in range(1, s + 1):
                    if (p >> (s - i)) & 1:
                        new ^= m_k[j - i] << i
                m_k.append(new)
        rows.append(tuple(m << (_BITS - 1 - j) for j, m in enumerate(m_k)))
    return tuple(rows)


def _scrambled(v: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
    """Digital shift and linear-matrix-scrambled directions, drawn as SciPy draws them."""
    d = v.shape[0]
    shift = _integers(rng, (d, _BITS)) @ (np.uint32(1) << np.arange(_BITS, dtype=np.uint32))
    lower = np.tril(_integers(rng, (d, _BITS, _BITS)))
    lower[:, np.arange(_BITS), np.arange(_BITS)] = 1
    # bits of each direction number, most significant first: bit c of row j is column c
    msb_first = (_BITS - 1 - np.arange(_BITS)).astype(np.uint32)
    vbits = (v[:, :, None] >> msb_first) & np.uint32(1)  # (d, bit j, c)
    # bit p (from the top) of the scrambled number: <row p of the lower matrix, bits> mod 2
    out = (vbits @ lower.transpose(0, 2, 1)) & np.uint32(1)  # (d, j, p)
    sv = (out << msb_first).sum(axis=2, dtype=np.uint32)
    return shift.astype(np.uint32), sv


def _integers(rng, size) -> np.ndarray:
    return rng.integers(0, 2, size=size, dtype=np.uint32)


def sobol(d: int, n: int, seed: int | None = None) -> np.ndarray:
    """The first ``n`` points of a scrambled Sobol sequence in ``[0, 1)^d``, shape ``(n, d)``.

    Parameters
    ----------
    d : int
        Dimension (>= 1).
    n : int
        Number of points (a power of 2 keeps the sequence's balance), at most ``2**30``.
    seed : int, optional
        As ``scipy.stats.qmc.Sobol``'s integer ``seed`` (``numpy.random.default_rng(seed)``):
        the same seed gives the same points.
    """
    if d < 1 or not 1 <= n <= 2**_BITS:
        raise ValueError(f"sobol: d = {d} must be >= 1 and n = {n} in [1, 2**{_BITS}]")
    rows = _directions(d)
    if rows is None:  # pragma: no cover - a SciPy without the file
        from scipy.stats import qmc

        return qmc.Sobol(d, scramble=True, seed=seed).random(n)
    shift, sv = _scrambled(np.array(rows, dtype=np.uint32),
                           np.random.default_rng(seed))
    # point k is the shift xor the directions of the bits of k's Gray code; the Gray codes of
    # 2**b .. 2**(b+1) - 1 are those of 2**b - 1 .. 0 with bit b set, so each block is the
    # previous one reversed, xor direction b
    q = np.empty((1 << max(0, int(n - 1).bit_length()), d), dtype=np.uint32)
    q[0] = shift
    size = 1
    for b in range(int(n - 1).bit_length()):
        np.bitwise_xor(q[size - 1 :: -1] if size > 1 else q[:1], sv[:, b], out=q[size : 2 * size])
        size *= 2
    return q[:n].astype(np.float64) * (1.0 / 2**_BITS)
