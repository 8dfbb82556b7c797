"""Points of the unit cube $[0, 1)^d$ for workspace sampling: uniform random, Sobol,
Halton and a regular grid. Plain NumPy, no SciPy.

Sobol uses the Joe–Kuo direction numbers (`new-joe-kuo-6.21201`, the first 21
dimensions, as in SciPy) in Gray-code order with 30 bits, so the unshifted sequence is
SciPy's `qmc.Sobol(d, scramble=False)`; Halton is the radical inverse in the first $d$
primes (SciPy's `qmc.Halton(d, scramble=False)`). A seed randomises both: a random
digital shift (XOR) for Sobol, which keeps its net property, and a random shift modulo 1
for Halton.
"""

import math

import numpy as np

SCHEMES = ("random", "sobol", "halton", "grid")

SOBOL_BITS = 30

# (primitive polynomial with its leading and trailing 1 bits, initial direction numbers
# m_1..m_s) for dimensions 2..21; dimension 1 is the van der Corput sequence.
_SOBOL_TABLE = (
    (3, (1,)),
    (7, (1, 3)),
    (11, (1, 3, 1)),
    (13, (1, 1, 1)),
    (19, (1, 1, 3, 3)),
    (25, (1, 3, 5, 13)),
    (37, (1, 1, 5, 5, 17)),
    (41, (1, 1, 5, 5, 5)),
    (47, (1, 1, 7, 11, 19)),
    (55, (1, 1, 5, 1, 1)),
    (59, (1, 1, 1, 3, 11)),
    (61, (1, 3, 5, 5, 31)),
    (67, (1, 3, 3, 9, 7, 49)),
    (91, (1, 1, 1, 15, 21, 21)),
    (97, (1, 3, 1, 13, 27, 49)),
    (103, (1, 1, 1, 15, 7, 5)),
    (109, (1, 3, 1, 15, 13, 25)),
    (115, (1, 1, 5, 5, 19, 61)),
    (131, (1, 3, 7, 11, 23, 15, 103)),
    (137, (1, 3, 7, 13, 13, 15, 69)),
)
SOBOL_MAX_DIM = 1 + len(_SOBOL_TABLE)


def _sobol_directions(dim: int) -> np.ndarray:
    """Direction numbers $V_{k,j}$ (integers of `SOBOL_BITS` bits), shape (dim, bits)."""
    if dim > SOBOL_MAX_DIM:
        raise ValueError(
            f"scheme 'sobol' supports at most {SOBOL_MAX_DIM} actuators, got {dim}; "
            "use 'halton' or 'random'"
        )
    B = SOBOL_BITS
    V = np.zeros((dim, B), dtype=np.int64)
    if dim == 0:
        return V
    V[0] = [1 << (B - 1 - j) for j in range(B)]
    for k in range(1, dim):
        poly, m_init = _SOBOL_TABLE[k - 1]
        s = poly.bit_length() - 1
        m = list(m_init)
        for j in range(s, B):
            new = m[j - s] ^ (m[j - s] << s)
            for i in range(1, s):
                if (poly >> (s - i)) & 1:
                    new ^= m[j - i] << i
            m.append(new)
        V[k] = [m[j] << (B - 1 - j) for j in range(B)]
    return V


def sobol(num: int, dim: int, start: int = 0, shift=None) -> np.ndarray:
    """Points `start, …, start + num - 1` of the Sobol sequence, shape (num, dim).

    `shift`: optional integers (dim,) of `SOBOL_BITS` bits XOR-ed onto every point."""
    V = _sobol_directions(dim)
    index = np.arange(start, start + num, dtype=np.int64)
    gray = index ^ (index >> 1)
    x = np.zeros((num, dim), dtype=np.int64)
    for j in range(SOBOL_BITS):
        bit = ((gray >> j) & 1).astype(bool)
        x[bit] ^= V[:, j]
    if shift is not None:
        x ^= np.asarray(shift, dtype=np.int64)
    return x / float(1 << SOBOL_BITS)


def _primes(count: int) -> list[int]:
    primes: list[int] = []
    candidate = 2
    while len(primes) < count:
        if all(candidate % p for p in primes if p * p <= candidate):
            primes.append(candidate)
        candidate += 1
    return primes


def halton(num: int, dim: int, start: int = 0, shift=None) -> np.ndarray:
    """Points `start, …, start + num - 1` of the Halton sequence, shape (num, dim).

    `shift`: optional offsets (dim,) added modulo 1."""
    out = np.zeros((num, dim))
    for k, base in enumerate(_primes(dim)):
        index = np.arange(start, start + num, dtype=np.int64)
        value = np.zeros(num)
        factor = 1.0 / base
        while np.any(index > 0):
            value += factor * (index % base)
            index //= base
            factor /= base
        out[:, k] = value
    if shift is not None:
        out = np.mod(out + np.asarray(shift, dtype=float), 1.0)
    return out


def grid_points_per_axis(num: int, dim: int) -> int:
    """The largest $k$ with $k^d \\le$ `num` (at least 1)."""
    if dim == 0:
        return 1
    k = max(1, int(math.floor(num ** (1.0 / dim) + 1e-9)))
    while (k + 1) ** dim <= num:
        k += 1
    while k > 1 and k**dim > num:
        k -= 1
    return k


def grid(num: int, dim: int) -> np.ndarray:
    """A regular grid of $k^d \\le$ `num` points including the cube's faces (the centre
    when $k = 1$), last axis fastest. With `dim == 0`, `num` empty points."""
    if dim == 0:
        return np.zeros((num, 0))
    k = grid_points_per_axis(num, dim)
    axis = np.array([0.5]) if k == 1 else np.linspace(0.0, 1.0, k)
    mesh = np.meshgrid(*([axis] * dim), indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], axis=-1)


class UnitSequence:
    """An endless, deterministic stream of unit-cube points for one scheme and seed
    (the grid is finite). `take(n)` returns the next `n` points."""

    def __init__(self, scheme: str, dim: int, seed: int):
        if scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {', '.join(SCHEMES)}; got {scheme!r}")
        self.scheme, self.dim, self.position = scheme, dim, 0
        rng = np.random.default_rng(seed)
        self._rng = rng
        if scheme == "sobol":
            _sobol_directions(dim)  # fail early on too many dimensions
            self._shift = rng.integers(0, 1 << SOBOL_BITS, size=dim)
        elif scheme == "halton":
            self._shift = rng.random(dim)

    def take(self, num: int) -> np.ndarray:
        start = self.position
        self.position += num
        if self.scheme == "random":
            return self._rng.random((num, self.dim))
        if self.scheme == "sobol":
            return sobol(num, self.dim, start, self._shift)
        if self.scheme == "halton":
            return halton(num, self.dim, start, self._shift)
        raise AssertionError("the grid is not a stream")  # pragma: no cover
