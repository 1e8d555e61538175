"""Levers of parameter-space search that keep the training distribution: stratified starts and
rank-based fitness (docs/learning.md, "Parameter-space search (ARS)").

**Stratified starts.** The dual-arm environment perturbs both start targets by
``U(-start_noise, start_noise)`` in x and y (docs/environment.md): four numbers, drawn first
from the environment's ``np_random`` after ``reset(seed=s)``. Their signs split the
perturbation square into ``CELLS = 2⁴ = 16`` equally likely cells (socket x, socket y, peg x,
peg y each below or above its target). :func:`cell_of` computes a seed's cell without an
environment; :func:`stratified_seeds` picks, for each of ``n`` slots, the first seed of a
slot-specific stream that lands in the slot's cell, the cells taken as shuffled blocks of all 16.
Within a cell the start is uniform, and every cell is equally often drawn, so the distribution
of a start is the paper's (the square at the nominal heights, no Table I offset); what changes
is that every 16 starts hold every corner of the square once, among them the four cells with
the socket towards +y and the peg towards −y, where the widest lateral gaps are
(results/failing_starts/).

**Rank-based fitness.** :func:`centered_ranks` replaces the candidates' returns by their ranks
mapped to ``[−0.5, 0.5]`` (as in evolution strategies): one episode flipping between "in the
hole" and "against the wall" then moves a candidate by its rank, not by the return gap, and
the update (L1) steps by ``α / (n_top σ_R)`` of rank differences.

**Wide validation starts.** The lateral gap between peg and socket widens by
``start_noise (u_sy − u_py)`` (:func:`widening`, at most ``2 start_noise``); the evaluation
starts every CNF-TI seed below 0.9 misses are the ones with ``u_sy − u_py`` ≥ 1.1
(results/failing_starts/), about the widest 10 % of the square. ``validation_starts=wide``
(:func:`validation_seeds`) takes every other validation start from that tail
(:func:`wide_seeds`) and the rest stratified: still starts of the paper's square, but the
selection sees the widest gaps in half of its episodes instead of in about 1 in 10.

>>> centered_ranks(np.array([3.0, -10.0, 7.0]))
array([ 0. , -0.5,  0.5])
"""

from __future__ import annotations

import numpy as np
from gymnasium.utils import seeding

__all__ = [
    "CELLS",
    "WIDE",
    "cell_of",
    "centered_ranks",
    "stratified_seeds",
    "validation_seeds",
    "wide_seeds",
    "widening",
]

#: cells of the start perturbation square: the signs of socket x, socket y, peg x, peg y
CELLS = 16
#: a wide start: ``u_sy − u_py`` (:func:`widening`) at least this (of at most 2)
WIDE = 1.1
#: seeds tried per slot before giving up (each lands in a given cell with probability 1/16)
_TRIES = 2000


def _perturbation(seed: int) -> np.ndarray:
    """(socket x, socket y, peg x, peg y) of the start perturbation that ``reset(seed=seed)``
    draws, in units of ``start_noise`` (``U(−n, n)`` is ``n (2U − 1)``)."""
    rng, _ = seeding.np_random(int(seed))
    return rng.uniform(-1.0, 1.0, size=(2, 2)).reshape(-1)


def cell_of(seed: int) -> int:
    """The cell (0–15) of the start perturbation that ``reset(seed=seed)`` draws: bit k is set
    when coordinate k of (socket x, socket y, peg x, peg y) is above its target. The sign does
    not depend on ``start_noise``."""
    u = _perturbation(seed)
    return int(sum(1 << k for k in range(4) if u[k] > 0))


def widening(seed: int) -> float:
    """How much wider than nominal the lateral gap of ``reset(seed=seed)``'s start is, in
    units of ``start_noise``: ``u_sy − u_py`` in ``[−2, 2]`` (socket towards +y, peg towards
    −y widen it)."""
    u = _perturbation(seed)
    return float(u[1] - u[3])


def _cells(key: list[int], n: int) -> list[int]:
    """``n`` cells: shuffled blocks of all ``CELLS`` (the shuffles seeded by ``key``)."""
    rng = np.random.default_rng(np.random.SeedSequence([*key, 0]))
    blocks = -(-n // CELLS)
    return [int(c) for _ in range(blocks) for c in rng.permutation(CELLS)][:n]


def stratified_seeds(key: list[int], n: int) -> list[int]:
    """``n`` reset seeds whose starts cover the cells in shuffled blocks (see the module doc);
    slot ``i`` takes the first seed of its stream ``SeedSequence([*key, i + 1, try])`` in its
    cell. Deterministic in ``key``."""
    out = []
    for i, cell in enumerate(_cells(key, n)):
        for t in range(_TRIES):
            s = int(np.random.SeedSequence([*key, i + 1, t]).generate_state(1)[0])
            if cell_of(s) == cell:
                out.append(s)
                break
        else:  # pragma: no cover - probability (15/16)^2000
            raise RuntimeError(f"no seed in cell {cell} after {_TRIES} tries")
    return out


def wide_seeds(key: list[int], n: int) -> list[int]:
    """``n`` reset seeds of wide starts (:func:`widening` ≥ :data:`WIDE`): slot ``i`` takes the
    first seed of its stream ``SeedSequence([*key, i + 1, try])`` that is wide. Within the tail
    the start is the paper's (uniform on the square, conditioned on the gap)."""
    out = []
    for i in range(n):
        for t in range(_TRIES):
            s = int(np.random.SeedSequence([*key, i + 1, t]).generate_state(1)[0])
            if widening(s) >= WIDE:
                out.append(s)
                break
        else:  # pragma: no cover - probability (0.9)^2000
            raise RuntimeError(f"no wide start after {_TRIES} tries")
    return out


def validation_seeds(kind: str, seed0: int, n: int) -> list[int]:
    """Reset seeds of the ``n`` validation episodes (``algo.validation_starts``): ``seed0 + j``
    (``uniform``), ``stratified``: :func:`stratified_seeds` keyed by ``seed0``, or ``wide``:
    the odd slots :func:`wide_seeds`, the even ones stratified (see the module doc)."""
    if kind == "stratified":
        return stratified_seeds([seed0], n)
    if kind == "wide":
        even, odd = stratified_seeds([seed0], n - n // 2), wide_seeds([seed0, 1], n // 2)
        return [even[j // 2] if j % 2 == 0 else odd[j // 2] for j in range(n)]
    return [seed0 + j for j in range(n)]


def centered_ranks(returns: np.ndarray) -> np.ndarray:
    """Ranks of ``returns`` (ties by position) scaled to ``[−0.5, 0.5]``: ``rank / (N − 1) −
    0.5`` (0 for a single return)."""
    x = np.asarray(returns, dtype=np.float64).reshape(-1)
    if x.size < 2:
        return np.zeros_like(x)
    ranks = np.empty(x.size)
    ranks[np.argsort(x, kind="stable")] = np.arange(x.size)
    return ranks / (x.size - 1) - 0.5
