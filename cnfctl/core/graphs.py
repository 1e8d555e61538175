"""Communication graphs of the agents and their Laplacians.

docs/method.md, "Agents, graphs and consensus".

An undirected, static graph on ``n >= 2`` agents is given by its adjacency matrix ``A``: square,
symmetric, entries 0/1, zero diagonal. Built-in graphs: ``complete``, ``path``, ``ring`` (needs
``n >= 3``) and ``star`` (agent 0 in the centre); a user-given adjacency is validated the same way.
The Laplacian is ``L = D_g − A`` with the degree matrix ``D_g``; ``normalize=True`` gives ``L / n``
(the reference prototype's scaling for the complete graph).

The consensus theorems need a **connected** graph; :func:`check_connected` rejects any other with
a :class:`GraphError` saying so. CNF-TI on trees (docs/method.md, "Controllers") also needs
:func:`is_tree`.

>>> A = adjacency("path", 3)
>>> A.tolist()
[[0.0, 1.0, 0.0], [1.0, 0.0, 1.0], [0.0, 1.0, 0.0]]
>>> laplacian(A).tolist()
[[1.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 1.0]]
>>> is_connected(A), is_tree(A), edges(A)
(True, True, [(0, 1), (1, 2)])
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from cnfctl.errors import GraphError

__all__ = [
    "GRAPHS",
    "GraphError",
    "adjacency",
    "check_connected",
    "complete",
    "edges",
    "incidence",
    "is_connected",
    "is_tree",
    "laplacian",
    "path",
    "ring",
    "star",
    "validate_adjacency",
]

#: Names accepted by :func:`adjacency`.
GRAPHS = ("complete", "path", "ring", "star")


def _check_n(n: object, name: str, minimum: int = 2) -> int:
    if isinstance(n, bool) or not isinstance(n, int) or n < minimum:
        raise GraphError(
            f"{name} graph needs an integer number of agents n >= {minimum}, got n={n!r}"
        )
    return n


def complete(n: int, dtype: torch.dtype | None = None) -> Tensor:
    """Adjacency of the complete graph: every pair of agents communicates."""
    n = _check_n(n, "complete")
    return torch.ones(n, n, dtype=dtype) - torch.eye(n, dtype=dtype)


def path(n: int, dtype: torch.dtype | None = None) -> Tensor:
    """Adjacency of the path 0 - 1 - … - (n−1) (a tree)."""
    n = _check_n(n, "path")
    off = torch.ones(n - 1, dtype=dtype)
    return torch.diag(off, 1) + torch.diag(off, -1)


def ring(n: int, dtype: torch.dtype | None = None) -> Tensor:
    """Adjacency of the ring (cycle) 0 - 1 - … - (n−1) - 0; needs n >= 3."""
    n = _check_n(n, "ring", minimum=3)
    A = path(n, dtype)
    A[0, n - 1] = A[n - 1, 0] = 1.0
    return A


def star(n: int, dtype: torch.dtype | None = None) -> Tensor:
    """Adjacency of the star with agent 0 in the centre (a tree)."""
    n = _check_n(n, "star")
    A = torch.zeros(n, n, dtype=dtype)
    A[0, 1:] = 1.0
    A[1:, 0] = 1.0
    return A


_BUILDERS = {"complete": complete, "path": path, "ring": ring, "star": star}


def validate_adjacency(
    A: Tensor | Sequence[Sequence[float]], dtype: torch.dtype | None = None
) -> Tensor:
    """``A`` as a float tensor after checking it is an adjacency matrix, else :class:`GraphError`.

    Checks: 2-D and square with ``n >= 2``, entries 0 or 1, zero diagonal, symmetric.
    """
    try:
        A = torch.as_tensor(A, dtype=dtype if dtype is not None else torch.get_default_dtype())
    except (TypeError, ValueError, RuntimeError) as exc:
        raise GraphError(f"adjacency is not a numeric matrix: {exc}") from None
    if A.dim() != 2 or A.shape[0] != A.shape[1]:
        raise GraphError(f"adjacency must be a square matrix, got shape {tuple(A.shape)}")
    n = A.shape[0]
    if n < 2:
        raise GraphError(f"adjacency must describe n >= 2 agents, got n={n}")
    if not bool(((A == 0) | (A == 1)).all()):
        raise GraphError(
            "adjacency entries must be 0 or 1 (an unweighted graph), got "
            f"{sorted(set(A.flatten().tolist()) - {0.0, 1.0})[:3]}"
        )
    if bool(A.diagonal().any()):
        raise GraphError(
            "adjacency must have a zero diagonal (no self-loops), got "
            f"A[i, i] = 1 for i in {A.diagonal().nonzero().flatten().tolist()}"
        )
    if not torch.equal(A, A.T):
        i, j = (A != A.T).nonzero()[0].tolist()
        raise GraphError(
            f"adjacency must be symmetric (undirected graph), but A[{i}, {j}] = "
            f"{A[i, j].item():g} != A[{j}, {i}] = {A[j, i].item():g}"
        )
    return A


def adjacency(
    graph: str | Tensor | Sequence[Sequence[float]],
    n: int | None = None,
    dtype: torch.dtype | None = None,
) -> Tensor:
    """Adjacency of a built-in graph by name (``complete``, ``path``, ``ring``, ``star``) with
    ``n`` agents, or a user-given matrix, validated (``n``, if given, must match its size)."""
    if isinstance(graph, str):
        if graph not in _BUILDERS:
            raise GraphError(
                f"unknown graph '{graph}'; allowed: {', '.join(GRAPHS)} or an adjacency matrix"
            )
        if n is None:
            raise GraphError(f"graph '{graph}' needs the number of agents n")
        return _BUILDERS[graph](n, dtype)
    A = validate_adjacency(graph, dtype)
    if n is not None and A.shape[0] != n:
        raise GraphError(f"adjacency has {A.shape[0]} agents but n={n} was requested")
    return A


def laplacian(A: Tensor, normalize: bool = False) -> Tensor:
    """Graph Laplacian ``L = D_g − A``, or ``(D_g − A) / n`` with ``normalize=True``."""
    A = validate_adjacency(A, A.dtype if isinstance(A, Tensor) else None)
    L = torch.diag(A.sum(1)) - A
    return L / A.shape[0] if normalize else L


def edges(A: Tensor) -> list[tuple[int, int]]:
    """Undirected edges ``(i, j)`` with ``i < j``, in lexicographic order."""
    A = validate_adjacency(A, A.dtype if isinstance(A, Tensor) else None)
    return [(int(i), int(j)) for i, j in torch.triu(A, 1).nonzero().tolist()]


def incidence(A: Tensor) -> Tensor:
    """Oriented incidence matrix ``B`` (n × E) of :func:`edges`: ``B[i, e] = 1``, ``B[j, e] = −1``
    for edge ``e = (i, j)``, so ``B.T @ x`` stacks the edge differences ``x_i − x_j``."""
    A = validate_adjacency(A, A.dtype if isinstance(A, Tensor) else None)
    E = edges(A)
    B = torch.zeros(A.shape[0], len(E), dtype=A.dtype)
    for e, (i, j) in enumerate(E):
        B[i, e], B[j, e] = 1.0, -1.0
    return B


def _components(A: Tensor) -> list[list[int]]:
    n = A.shape[0]
    nbrs = [[j for j, a in enumerate(row) if a] for row in A.tolist()]
    seen = [False] * n
    comps = []
    for start in range(n):
        if seen[start]:
            continue
        seen[start] = True
        comp, stack = [], [start]
        while stack:
            i = stack.pop()
            comp.append(i)
            for j in nbrs[i]:
                if not seen[j]:
                    seen[j] = True
                    stack.append(j)
        comps.append(sorted(comp))
    return comps


def is_connected(A: Tensor) -> bool:
    """Whether every agent can reach every other one."""
    A = validate_adjacency(A, A.dtype if isinstance(A, Tensor) else None)
    return len(_components(A)) == 1


def is_tree(A: Tensor) -> bool:
    """Connected with exactly ``n − 1`` edges (no cycles)."""
    A = validate_adjacency(A, A.dtype if isinstance(A, Tensor) else None)
    return is_connected(A) and int(A.sum().item()) // 2 == A.shape[0] - 1


def check_connected(A: Tensor) -> None:
    """Raise :class:`GraphError` unless the graph is connected (Theorems 1-2 need it)."""
    A = validate_adjacency(A, A.dtype if isinstance(A, Tensor) else None)
    comps = _components(A)
    if len(comps) > 1:
        raise GraphError(
            f"graph is disconnected: {len(comps)} components "
            f"{', '.join(str(c) for c in comps[:4])}; the consensus theorems need "
            "a connected graph"
        )
