"""Graphs and Laplacians (docs/method.md): builders, validation, Laplacians, connectivity."""

from __future__ import annotations

import itertools

import pytest
import torch

from cnfctl.config import ConfigError
from cnfctl.core.graphs import (
    GRAPHS,
    GraphError,
    adjacency,
    check_connected,
    complete,
    edges,
    incidence,
    is_connected,
    is_tree,
    laplacian,
    path,
    ring,
    star,
    validate_adjacency,
)


def random_graph(n: int, p: float, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    upper = torch.triu((torch.rand(n, n, generator=g) < p).double(), 1)
    return upper + upper.T


def _reachable(A: torch.Tensor) -> bool:
    """Independent connectivity check: (I + A)^(n-1) has no zero entry."""
    n = A.shape[0]
    R = torch.linalg.matrix_power(torch.eye(n, dtype=torch.float64) + A.double(), n - 1)
    return bool((R > 0).all())


RANDOM = [
    random_graph(n, p, s) for n, p, s in itertools.product((2, 3, 5, 8), (0.2, 0.5, 0.9), range(4))
]
BUILT = [adjacency(name, n) for name in GRAPHS for n in (3, 4, 7)] + [complete(2), path(2)]


@pytest.mark.parametrize("A", RANDOM + BUILT)
def test_laplacian_properties(A: torch.Tensor) -> None:
    L = laplacian(A).double()
    n = L.shape[0]
    assert torch.equal(L, L.T)
    assert torch.allclose(L.sum(1), torch.zeros(n, dtype=torch.float64))
    assert torch.equal(L.diagonal(), A.double().sum(1))
    eig = torch.linalg.eigvalsh(L)
    assert eig[0] > -1e-9  # positive semi-definite, 1 is in the kernel
    assert (eig[1] > 1e-9) == _reachable(A) == is_connected(A)  # algebraic connectivity
    assert torch.allclose(laplacian(A, normalize=True).double(), L / n)


@pytest.mark.parametrize("A", RANDOM)
def test_incidence_factors_the_laplacian(A: torch.Tensor) -> None:
    B = incidence(A)
    assert torch.allclose(B @ B.T, laplacian(A))
    assert B.shape[1] == len(edges(A)) == int(A.sum().item()) // 2
    assert (B.sum(0) == 0).all()


@pytest.mark.parametrize("n", [2, 3, 6])
def test_builders(n: int) -> None:
    assert len(edges(complete(n))) == n * (n - 1) // 2
    assert edges(path(n)) == [(i, i + 1) for i in range(n - 1)]
    assert edges(star(n)) == [(0, j) for j in range(1, n)]
    for A in (complete(n), path(n), star(n)):
        assert torch.equal(validate_adjacency(A), A) and is_connected(A)
    assert is_tree(path(n)) and is_tree(star(n))
    assert is_tree(complete(n)) == (n == 2)
    if n >= 3:
        R = ring(n)
        assert edges(R) == sorted([(i, i + 1) for i in range(n - 1)] + [(0, n - 1)])
        assert is_connected(R) and not is_tree(R)
        assert (R.sum(1) == 2).all()


def test_adjacency_by_name_and_matrix() -> None:
    assert torch.equal(adjacency("ring", 5), ring(5))
    A = [[0, 1, 1], [1, 0, 0], [1, 0, 0]]
    assert torch.equal(adjacency(A), torch.tensor(A, dtype=torch.float32))
    assert adjacency("path", 3, dtype=torch.float64).dtype == torch.float64
    with pytest.raises(GraphError, match="3 agents but n=4"):
        adjacency(A, 4)


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: adjacency("grid", 4), "unknown graph 'grid'"),
        (lambda: adjacency("path"), "needs the number of agents"),
        (lambda: ring(2), "n >= 3"),
        (lambda: complete(1), "n >= 2"),
        (lambda: path(0), "n >= 2"),
        (lambda: star(2.5), "n=2.5"),
        (lambda: validate_adjacency([[0, 1, 0], [1, 0, 1]]), "square"),
        (lambda: validate_adjacency([[0.0]]), "n >= 2"),
        (lambda: validate_adjacency([[0, 2], [2, 0]]), "0 or 1"),
        (lambda: validate_adjacency([[0, 0.5], [0.5, 0]]), "0 or 1"),
        (lambda: validate_adjacency([[1, 1], [1, 0]]), "zero diagonal"),
        (lambda: validate_adjacency([[0, 1], [0, 0]]), "symmetric"),
        (lambda: validate_adjacency("abc"), "numeric"),
        (
            lambda: check_connected(torch.tensor([[0.0, 1, 0], [1, 0, 0], [0, 0, 0]])),
            "graph is disconnected",
        ),
    ],
)
def test_errors_are_one_line_graph_errors(call, message: str) -> None:
    with pytest.raises(GraphError) as err:
        call()
    text = str(err.value)
    assert message in text and "\n" not in text
    assert isinstance(err.value, ConfigError) and isinstance(err.value, ValueError)


def test_disconnected_message_names_components_and_theorem() -> None:
    A = torch.zeros(4, 4)
    A[0, 1] = A[1, 0] = A[2, 3] = A[3, 2] = 1.0
    with pytest.raises(GraphError, match=r"2 components \[0, 1\], \[2, 3\].*connected graph"):
        check_connected(A)
    assert not is_connected(A) and not is_tree(A)
    check_connected(path(4))  # no error
