"""The levers of cnfctl/learners/search/strata.py: stratified starts (the cells the environment
really draws, every cell in every block, the paper's distribution kept, + and − from the same
starts, validation starts), and rank-based fitness (an ARS update invariant to monotone transforms
of the returns)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import stats

from cnfctl.learners.search.strata import CELLS, cell_of, centered_ranks, stratified_seeds

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

# 2 x 4 candidates per update, few environments (the rollouts are fabricated below)
TINY = ["algo=ars", "algo.n_delta=4", "algo.n_top=2", "train.episodes_per_epoch=8"]
TINY += ["train.eval_episodes=4"]


def _gaps(env, seed: int) -> np.ndarray:
    """(socket x, socket y, peg x, peg y) of the start the env reaches from reset(seed)."""
    obs, _ = env.reset(seed=seed)
    return np.array([obs[0], obs[1], obs[6], obs[7]], dtype=np.float64)


def test_cell_of_is_the_cell_the_environment_starts_in():
    from cnfctl.envs.dual_arm import DualArmPegInHoleEnv

    nominal = _gaps(DualArmPegInHoleEnv(start_noise=0.0, horizon=2), 0)
    env = DualArmPegInHoleEnv(horizon=2)
    seeds = stratified_seeds([7], CELLS)
    for s in seeds:
        shift = _gaps(env, s) - nominal  # the perturbation, to the IK tolerance
        assert np.abs(shift).max() <= 0.05 + 2e-3  # within the square (start_noise = 0.05)
        bits = sum(1 << k for k in range(4) if shift[k] > 0)
        # near-zero coordinates are within the IK tolerance of either sign
        clear = np.abs(shift) > 2e-3
        assert all(((bits >> k) & 1) == ((cell_of(s) >> k) & 1) for k in range(4) if clear[k])
    assert sorted(cell_of(s) for s in seeds) == list(range(CELLS))


def test_every_block_of_16_starts_holds_every_cell_and_the_starts_stay_uniform():
    from gymnasium.utils import seeding

    seeds = stratified_seeds([3, 5], 40 * CELLS)
    cells = [cell_of(s) for s in seeds]
    for b in range(40):
        assert sorted(cells[b * CELLS : (b + 1) * CELLS]) == list(range(CELLS))
    assert cells[:CELLS] != list(range(CELLS))  # the order is shuffled
    assert stratified_seeds([3, 5], 20) == seeds[:20]  # deterministic in the key
    assert not set(stratified_seeds([3, 6], 20)) & set(seeds)
    u = np.array([seeding.np_random(s)[0].uniform(-1, 1, size=4) for s in seeds])
    for k in range(4):  # each coordinate still U(-1, 1): the paper's square
        assert stats.kstest(u[:, k], "uniform", args=(-1, 2)).pvalue > 0.01
    # the widest lateral gaps (socket towards +y, peg towards -y) are a quarter of every block
    assert np.mean((u[:, 1] > 0) & (u[:, 3] < 0)) == 0.25


def test_stratified_directions_cover_the_square_with_plus_and_minus_from_the_same_start():
    from cnfctl.learners.search.loop import start_seeds

    seeds = start_seeds(run_seed=3, n_delta=16, E=1, update=5, starts="stratified")
    assert seeds[:16] == seeds[16:]
    assert sorted(cell_of(s) for s in seeds[:16]) == list(range(CELLS))
    assert start_seeds(run_seed=3, n_delta=16, E=1, update=6, starts="stratified") != seeds


def test_stratified_validation_starts_cover_the_square_apart_from_the_evaluation():
    from cnfctl.learners.search.loop import VALIDATION_SEED
    from cnfctl.learners.search.strata import validation_seeds

    uniform = validation_seeds("uniform", VALIDATION_SEED, 32)
    assert uniform == [VALIDATION_SEED + j for j in range(32)]
    strat = validation_seeds("stratified", VALIDATION_SEED, 32)
    assert sorted(cell_of(s) for s in strat) == sorted(list(range(CELLS)) * 2)
    taken = set(range(10**6, 10**6 + 10**4)) | set(range(1000)) | set(uniform)
    assert not taken & set(strat)


def test_centered_ranks_keep_the_order_and_span_minus_to_plus_half():
    x = np.array([5.0, -3.0, 100.0, 0.5])
    r = centered_ranks(x)
    np.testing.assert_array_equal(np.argsort(r), np.argsort(x))
    assert r.min() == -0.5 and r.max() == 0.5 and abs(r.mean()) < 1e-12
    np.testing.assert_array_equal(centered_ranks(np.exp(x / 10) * 7 - 2), r)


def _update(monkeypatch, fitness: str, transform) -> torch.Tensor:
    """One ARS update on fabricated returns ``transform(r)`` (r fixed per candidate)."""
    from cnfctl.config import compose
    from cnfctl.learners import loop
    from cnfctl.learners.search import ars
    from cnfctl.learners.search import loop as search
    from cnfctl.schema import parse

    overrides = [*TINY, f"algo.fitness={fitness}"]
    cfg = parse(compose("train", overrides))
    model = ars.LEARNER.build(cfg, loop.make_vec_env(cfg))

    def fake(envs, act, seeds, stop=None):  # noqa: ARG001
        r = np.array([np.sin(7.0 * p + 1.0) * 50 for p in range(len(seeds))])
        return search.Rollout(transform(r), 20 * len(seeds), [])

    monkeypatch.setattr(search, "rollout", fake)
    torch.manual_seed(0)
    search.update(model, 1.0)
    return model.weights.clone()


def test_rank_fitness_makes_the_update_blind_to_monotone_transforms(monkeypatch):
    def squash(r):
        return np.tanh(r / 20) * 3 + 1

    rank = _update(monkeypatch, "rank", lambda r: r)
    assert torch.allclose(_update(monkeypatch, "rank", squash), rank)
    plain = _update(monkeypatch, "returns", lambda r: r)
    assert not torch.allclose(_update(monkeypatch, "returns", squash), plain)
    assert not torch.allclose(plain, rank)


def test_wide_validation_starts_are_the_widest_lateral_gaps_the_environment_draws():
    from cnfctl.envs.dual_arm import DualArmPegInHoleEnv
    from cnfctl.learners.search.loop import VALIDATION_SEED
    from cnfctl.learners.search.strata import WIDE, validation_seeds, widening

    nominal = _gaps(DualArmPegInHoleEnv(start_noise=0.0, horizon=2), 0)
    env = DualArmPegInHoleEnv(horizon=2)
    seeds = validation_seeds("wide", VALIDATION_SEED, 32)
    assert seeds[0::2] == validation_seeds("stratified", VALIDATION_SEED, 16)
    assert len(set(seeds)) == 32
    for s in seeds[1::2]:
        shift = _gaps(env, s) - nominal
        # the peg-socket gap in y is wider than nominal by the perturbations' difference
        assert shift[1] - shift[3] >= WIDE * 0.05 - 4e-3
        assert widening(s) >= WIDE
    # the failing evaluation starts (results/failing_starts/) are wide, the rest of the 20 not all
    assert [j for j in range(20) if widening(10**6 + j) >= WIDE] == [1, 2, 6]
    taken = set(range(10**6, 10**6 + 10**4)) | set(range(1000))
    assert not taken & set(seeds)
