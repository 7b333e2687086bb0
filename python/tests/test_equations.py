"""The hand-computed cases of the mapper's Rust tests (mapper/tests/equations.rs, localize.rs), through Python.

With α = β = 1/2 and γ = 1/4 every product is a binary fraction, so float32 is exact; the tolerance only guards
against a reordered evaluation.
"""

import numpy as np
import pytest

import topomap

EXACT = 1e-6
HAND = 1e-6


def params(**changes):
    p = dict(lambda_=0.9, alpha=0.5, tau=1.0, gamma=0.25, beta=0.5)
    p.update(changes)
    return p


def close(got, want, eps=EXACT):
    np.testing.assert_allclose(np.asarray(got, dtype=np.float64), want, rtol=0, atol=eps)


def test_eq1_2_winner_is_nearest_and_ties_go_to_lower_index():
    # Nodes at (0, 0) and (2, 0) (λ = 1.5, far apart when inserted).
    def two_nodes():
        m = topomap.Map(dims=2, features=1, **params(lambda_=1.5, alpha=0.5))
        m.step([0.0, 0.0], [0.0])
        m.step([2.0, 0.0], [0.0])
        return m

    # d_0 = 1.2, d_1 = 0.8: node 1 wins, both are within λ and consolidate.
    m = two_nodes()
    s = m.step([1.2, 0.0], [1.0])
    assert (s.winner, s.inserted, s.consolidated) == (1, False, [0, 1])
    # d_0 = d_1 = 1: a tie, the lower index wins.
    assert two_nodes().step([1.0, 0.0], [1.0]).winner == 0


def test_eq3_insertion_with_persistence():
    m = topomap.Map(dims=2, features=2, **params())
    # First node: no last visited node, c_0 = v.
    s = m.step([0.0, 0.0], [1.0, 2.0])
    assert (s.winner, s.inserted, s.consolidated) == (0, True, [])
    close(m.c[0], [1.0, 2.0])
    # 5 m away (> λ): c_1 = γ c_0 + (1 − γ) v = 0.25 [1, 2] + 0.75 [3, −2] = [2.5, −1.0].
    s = m.step([5.0, 0.0], [3.0, -2.0])
    assert s.inserted and s.winner == 1
    close(m.c[1], [2.5, -1.0])
    close(m.delta[1], [0.0, 0.0])
    assert m.positions[1].tolist() == [5.0, 0.0]
    assert m.edges.tolist() == [[0, 1]]
    assert (m.last_visited, m.steps, len(m)) == (1, 2, 2)


def test_eq3_insertion_without_persistence_copies_v():
    m = topomap.Map(dims=2, features=2, persistence=False, **params())
    m.step([0.0, 0.0], [1.0, 2.0])
    m.step([5.0, 0.0], [3.0, -2.0])
    # PM−VP: c_1 = v, but the edge 0–1 is still made.
    close(m.c[1], [3.0, -2.0])
    assert m.edges.tolist() == [[0, 1]]


def test_eq4_6_consolidation_uses_c_before_the_update():
    m = topomap.Map(dims=2, features=2, **params())
    m.step([0.0, 0.0], [1.0, 2.0])
    # v = [3, −2], c(k) = [1, 2]: v − c(k) = [2, −4].
    # Eq. (4): c = [1, 2] + 0.5 [2, −4] = [2, 0].  Eq. (6): δ = 0 + 0.5·0.5 (|[2, −4]| − 0) = [0.5, 1.0].
    s = m.step([0.5, 0.0], [3.0, -2.0])
    assert (s.winner, s.inserted, s.consolidated) == (0, False, [0])
    close(m.c[0], [2.0, 0.0])
    close(m.delta[0], [0.5, 1.0])
    # v = [2, 2]: Eq. (5) D = (2 − 3)² + (2 + 2)² = 17 ≥ τ = 1, so it updates.
    # v − c(k) = [0, 2]; Eq. (4): c = [2, 1]; Eq. (6): δ = [0.5 + 0.25 (0 − 0.5), 1 + 0.25 (2 − 1)] = [0.375, 1.25].
    m.step([0.0, 0.5], [2.0, 2.0])
    close(m.c[0], [2.0, 1.0])
    close(m.delta[0], [0.375, 1.25])
    # Neither consolidation adds an edge: the winner stayed node 0.
    assert m.edges.shape == (0, 2)


def test_eq5_habituation_blocks_small_changes():
    m = topomap.Map(dims=2, features=2, **params(tau=20.0))
    m.step([0.0, 0.0], [1.0, 2.0])
    # u is none: the first consolidation always happens; c = [2, 0], u = [3, −2].
    assert m.step([0.0, 0.0], [3.0, -2.0]).consolidated == [0]
    # D = (2 − 3)² + (2 + 2)² = 17 < τ = 20: held back, nothing changes.
    before = (m.c, m.delta)
    s = m.step([0.0, 0.0], [2.0, 2.0])
    assert (s.winner, s.consolidated) == (0, [])
    assert np.array_equal(m.c, before[0]) and np.array_equal(m.delta, before[1])
    # D = (−3 − 3)² + (−2 + 2)² = 36 ≥ 20: consolidates.
    assert m.step([0.0, 0.0], [-3.0, -2.0]).consolidated == [0]

    # PM−VH: habituation off ignores τ, even for D = 0.
    m = topomap.Map(dims=2, features=2, habituation=False, **params(tau=20.0))
    m.step([0.0, 0.0], [1.0, 2.0])
    m.step([0.0, 0.0], [3.0, -2.0])
    assert m.step([0.0, 0.0], [3.0, -2.0]).consolidated == [0]
    # c = [2, 0] + 0.5 ([3, −2] − [2, 0]) = [2.5, −1].
    close(m.c[0], [2.5, -1.0])


def test_every_node_within_lambda_consolidates():
    # Nodes at x = 0, 1, 2 with c = 0 (λ = 0.9: each insertion is 1 m from the last), persistence off.
    m = topomap.Map(dims=2, features=1, persistence=False, **params())
    for x in (0.0, 1.0, 2.0):
        m.step([x, 0.0], [0.0])
    # d_0 = d_1 = 0.5 ≤ λ, d_2 = 1.5 > λ. Nodes 0 and 1 already hold u = none; c = 0 + 0.5 (4 − 0) = 2.
    s = m.step([0.5, 0.0], [4.0])
    assert s.consolidated == [0, 1]
    close(m.c[:, 0], [2.0, 2.0, 0.0])


def test_transition_edge_joins_previous_and_current_winner():
    m = topomap.Map(dims=2, features=1, **params())
    for x in (0.0, 5.0, 10.0):
        m.step([x, 0.0], [0.0])
    # Back at node 0 after node 2: transition edge 0–2; staying at node 0 adds nothing.
    assert m.step([0.0, 0.1], [0.0]).winner == 0
    m.step([0.1, 0.0], [0.0])
    assert m.edges.tolist() == [[0, 1], [0, 2], [1, 2]]
    # Moving 2 → … → 1 through an existing edge does not duplicate it.
    m.step([5.0, 0.0], [0.0])
    m.step([0.0, 0.0], [0.0])
    assert len(m.edges) == 3


def test_three_dimensional_positions():
    m = topomap.Map(dims=3, features=1, **params())
    m.step([0.0, 0.0, 0.0], [1.0])
    # ‖(0.5, 0.5, 0.5)‖ = √0.75 ≈ 0.866 ≤ 0.9: consolidates; ‖(0.6, 0.6, 0.6)‖ ≈ 1.04 > 0.9: inserts.
    assert not m.step([0.5, 0.5, 0.5], [1.0]).inserted
    assert m.step([-0.6, 0.6, -0.6], [1.0]).inserted
    assert len(m) == 2 and m.positions.shape == (2, 3)


def test_step_many_is_step_by_step():
    rng = np.random.default_rng(1)
    positions = np.cumsum(rng.normal(0, 0.3, (200, 2)), axis=0)
    features = rng.random((200, 4), dtype=np.float32)
    one, many = topomap.Map(dims=2, features=4), topomap.Map(dims=2, features=4)
    winners = [one.step(s, v).winner for s, v in zip(positions, features)]
    got = many.step_many(positions, features)
    assert got.dtype == np.int64 and got.tolist() == winners
    assert one.to_bytes() == many.to_bytes()


def test_hand_computed_relevance_distance_activation():
    # One consolidation leaves c = [1, 2, 3], δ = [0, 1, 2] (α = β = 1/2): c(k) = [1, 0, −1], v = [1, 4, 7],
    # v − c(k) = [0, 4, 8]; Eq. (4): c = c(k) + 0.5 [0, 4, 8] = [1, 2, 3]; Eq. (6): δ = 0.25 [0, 4, 8] = [0, 1, 2].
    m = topomap.Map(dims=2, features=3, **params())
    m.step([0.0, 0.0], [1.0, 0.0, -1.0])
    m.step([0.0, 0.0], [1.0, 4.0, 7.0])
    close(m.c[0], [1.0, 2.0, 3.0])
    close(m.delta[0], [0.0, 1.0, 2.0])
    # s = 1: mean δ = 1, max − min = 2, exponents (δ − 1)/2 = [−0.5, 0, 0.5]:
    # ω = [0.622459, 0.5, 0.377541], ‖ω‖₁ = 1.5.  x = [2, 2, 5]: x − c = [1, 0, 2],
    # D_ω² = 0.622459·1 + 0.5·0 + 0.377541·4 = 2.132622, D_ω = 1.460350; ac = 1.5 / (1.460350 + 1.5 + 1e−6) = 0.506697.
    ids, scores = m.localize([[2.0, 2.0, 5.0]], top=3, slope=1.0)
    assert ids.dtype == np.int64 and scores.dtype == np.float32
    assert ids.tolist() == [[0]]
    close(scores, [[0.5066967]], HAND)


def test_ranking_ties_and_sizes():
    # Fresh nodes (δ = 0, so ω = 1): c_0 = c_2 = [0, 0], c_1 = [1, 1], 5 m apart, persistence off.
    m = topomap.Map(dims=2, features=2, persistence=False)
    for x, v in [(0.0, [0.0, 0.0]), (5.0, [1.0, 1.0]), (10.0, [0.0, 0.0])]:
        m.step([x, 0.0], v)
    # Node 1 sits on the first query: 1 first, then 0 before 2 (a tie, lower index first).
    ids, scores = m.localize([[1.0, 1.0], [0.0, 0.0]], top=5, slope=1.0)
    assert ids.tolist() == [[1, 0, 2], [0, 2, 1]]
    # x = c_1, ω = 1: ac = 2 / (0 + 2 + ε), ε = 1e−6.
    close(scores[0, 0], 2.0 / (2.0 + 1e-6), HAND)
    assert m.localize([[1.0, 1.0]], top=1)[0].tolist() == [[1]]
    # No queries, and an empty map.
    ids, scores = m.localize(np.zeros((0, 2)), top=3)
    assert ids.shape == (0, 3) and scores.shape == (0, 3)
    ids, scores = topomap.Map(dims=2, features=2).localize([[1.0, 1.0]], top=3)
    assert ids.shape == (1, 0)


def test_localize_follows_steps_as_a_fresh_map_would():
    # The localizer is kept between calls and brought up to date with the nodes steps change.
    rng = np.random.default_rng(2)
    positions = np.cumsum(rng.normal(0, 0.4, (120, 2)), axis=0)
    features = rng.random((120, 6), dtype=np.float32)
    queries = rng.random((10, 6), dtype=np.float32)
    m = topomap.Map(dims=2, features=6, tau=0.0)
    for k in range(0, 120, 30):
        m.step_many(positions[k : k + 30], features[k : k + 30])
        m.step(positions[k], features[k])
        fresh = topomap.Map.from_bytes(m.to_bytes())
        for got, want in zip(m.localize(queries, top=4), fresh.localize(queries, top=4)):
            assert np.array_equal(got, want)


@pytest.mark.parametrize("dims", [2, 3])
def test_defaults_are_the_mappers(dims):
    m = topomap.Map(dims=dims)
    assert (m.dims, m.features, len(m), m.steps, m.last_visited) == (dims, 1024, 0, 0, None)
    assert m.params == {
        "lambda": 0.9,
        "alpha": 0.01,
        "tau": 1.0,
        "gamma": 0.5,
        "beta": 0.1,
        "persistence": True,
        "habituation": True,
    }
    assert m.positions.shape == (0, dims) and m.c.shape == (0, 1024) and m.edges.shape == (0, 2)
