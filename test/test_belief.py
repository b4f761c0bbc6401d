"""The belief p(mu | tau) (``belief.Belief``): marginals, support, never empty; and the
configurations the planner rolls out (``sample_configurations``): exact enumeration weighted by
prod_i p(b_i), or distinct members drawn without replacement.

How the belief is updated from what the sensors report is the estimator's work:
``test_estimation.py``."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from numpy.typing import NDArray

from contingency_ros.belief import Belief, sample_configurations
from contingency_ros.simulator import AGGRESSIVE, COOPERATIVE

N = 8


def config_probability(belief: Belief, mu: NDArray[np.int8]) -> NDArray[np.float64]:
    """prod_i p(b_i = mu_i) [S] of each row, computed directly."""
    p = belief.probabilities
    return np.array([math.prod(float(p[i, b]) for i, b in enumerate(row)) for row in mu])


def rows(mu: NDArray[np.int8]) -> set[tuple[int, ...]]:
    return {tuple(int(x) for x in r) for r in mu}


def members(belief: Belief, relevant: NDArray[np.bool_] | None = None) -> set[tuple[int, ...]]:
    """The configurations the sampler may return: the product of the supports, with the
    irrelevant undetermined targets fixed to aggressive."""
    support = belief.support
    choices = []
    for i in range(belief.target_count):
        both = bool(support[i].all())
        if both and (relevant is None or relevant[i]):
            choices.append([COOPERATIVE, AGGRESSIVE])
        elif both:
            choices.append([AGGRESSIVE])
        else:
            choices.append([int(np.flatnonzero(support[i])[0])])
    return set(itertools.product(*choices))


# ----------------------------------------------------------------------------------- Belief
def test_uniform_belief_has_2_to_the_n_members() -> None:
    for n in (1, 3, 8, 20):
        b = Belief.uniform(n)
        assert b.size == 2 ** n and b.target_count == n
        assert b.support.shape == (n, 2) and b.support.all()
        np.testing.assert_array_equal(b.probabilities, np.full((n, 2), 0.5))
        np.testing.assert_array_equal(b.p_aggressive(), np.full(n, 0.5))
    assert Belief.uniform(0).size == 1


def test_rows_are_normalised_and_p_aggressive_is_a_copy() -> None:
    b = Belief(np.array([[1.0, 3.0], [2.0, 2.0], [0.0, 5.0]]))
    np.testing.assert_array_equal(b.probabilities, [[0.25, 0.75], [0.5, 0.5], [0.0, 1.0]])
    pa = b.p_aggressive()
    np.testing.assert_array_equal(pa, [0.75, 0.5, 1.0])
    pa[:] = 0.0
    assert b.p_aggressive()[0] == 0.75


def test_support_is_the_behaviours_above_the_threshold() -> None:
    p = np.array([[0.995, 0.005], [0.5, 0.5], [0.02, 0.98], [0.01, 0.99], [1.0, 0.0]])
    b = Belief(p, support_threshold=0.01)
    np.testing.assert_array_equal(b.support, [[True, False], [True, True], [True, True],
                                              [True, True], [True, False]])
    assert b.size == 2 ** 3
    # Threshold 0: every behaviour of non-zero probability is possible, a zero one is not.
    np.testing.assert_array_equal(Belief(p).support[:, COOPERATIVE], True)
    np.testing.assert_array_equal(Belief(p).support[:, AGGRESSIVE],
                                  [True, True, True, True, False])


def test_from_support_is_uniform_over_what_is_possible() -> None:
    support = np.ones((N, 2), dtype=bool)
    support[0, AGGRESSIVE] = False
    support[3, COOPERATIVE] = False
    b = Belief.from_support(support)
    assert b.size == 2 ** (N - 2)
    np.testing.assert_array_equal(b.support, support)
    assert b.p_aggressive()[0] == 0.0 and b.p_aggressive()[3] == 1.0
    np.testing.assert_array_equal(b.probabilities[[1, 2, 4, 5, 6, 7]], 0.5)


@pytest.mark.parametrize("bad", [
    np.array([[0.5, 0.5], [0.0, 0.0]]),           # empty for target 1
    np.array([[0.5, -0.1]]),
    np.array([[np.nan, 0.5]]),
    np.array([[np.inf, 0.5]]),
    np.full((3, 3), 1.0 / 3),                      # three behaviours
    np.full(4, 0.5),                               # not [N, 2]
])
def test_a_bad_belief_is_refused(bad: NDArray[np.float64]) -> None:
    with pytest.raises(ValueError):
        Belief(bad)


@pytest.mark.parametrize("threshold", [-0.01, 0.5, 0.7])
def test_a_support_threshold_outside_0_to_half_is_refused(threshold: float) -> None:
    with pytest.raises(ValueError, match="support_threshold"):
        Belief.uniform(3, threshold)


def test_an_empty_support_is_refused() -> None:
    support = np.ones((N, 2), dtype=bool)
    support[2] = False
    with pytest.raises(ValueError, match="empty"):
        Belief.from_support(support)
    with pytest.raises(ValueError, match=r"\[N, 2\]"):
        Belief.from_support(np.ones((N, 3), dtype=bool))


# -------------------------------------------------------------------- sample_configurations
def partial_belief() -> Belief:
    """Targets 0 and 5 known cooperative, 2 known aggressive, 5 undetermined: 32 members."""
    support = np.ones((N, 2), dtype=bool)
    support[[0, 5], AGGRESSIVE] = False
    support[2, COOPERATIVE] = False
    return Belief.from_support(support)


def uneven_belief() -> Belief:
    """Like ``partial_belief`` but the five undetermined targets have uneven marginals."""
    p = partial_belief().probabilities.copy()
    p_aggr = {1: 0.2, 3: 0.7, 4: 0.5, 6: 0.9, 7: 0.35}
    for i, q in p_aggr.items():
        p[i] = [1.0 - q, q]
    return Belief(p, support_threshold=0.01)


@pytest.mark.parametrize("max_samples", [32, 33, 200])
def test_small_support_is_enumerated_exactly(max_samples: int) -> None:
    belief = partial_belief()
    assert belief.size == 32
    mu, w, enumerated = sample_configurations(belief, max_samples, np.random.default_rng(0))
    assert enumerated
    assert mu.shape == (32, N) and mu.dtype == np.int8
    assert len(rows(mu)) == 32, "all distinct"
    assert rows(mu) == members(belief), "exactly the product of the supports"
    assert w.shape == (32,)
    np.testing.assert_allclose(w, 1.0 / 32, rtol=1e-15)
    assert w.sum() == pytest.approx(1.0)


@pytest.mark.parametrize("max_samples", [32, 500])
def test_an_enumeration_is_weighted_by_the_configuration_probability(max_samples: int) -> None:
    belief = uneven_belief()
    assert belief.size == 32
    mu, w, enumerated = sample_configurations(belief, max_samples, np.random.default_rng(0))
    assert enumerated and rows(mu) == members(belief)
    expected = config_probability(belief, mu)
    assert expected.sum() == pytest.approx(1.0)          # the enumeration is the whole mass
    np.testing.assert_allclose(w, expected, rtol=1e-12)
    assert w.sum() == pytest.approx(1.0, abs=1e-12)
    # The most probable member: targets 3 and 6 aggressive, 1, 7 cooperative, 4 either.
    best = mu[int(np.argmax(w))]
    assert best[[1, 3, 6, 7]].tolist() == [COOPERATIVE, AGGRESSIVE, AGGRESSIVE, COOPERATIVE]


def test_uniform_eight_targets_fit_200_samples_only_by_sampling() -> None:
    belief = Belief.uniform(N)
    mu, w, enumerated = sample_configurations(belief, 200, np.random.default_rng(1))
    assert not enumerated
    assert mu.shape == (200, N)
    assert len(rows(mu)) == 200
    assert set(np.unique(mu).tolist()) <= {0, 1}
    np.testing.assert_allclose(w, 1.0 / 200)
    assert w.sum() == pytest.approx(1.0)


@pytest.mark.parametrize("n_targets", [12, 40])   # rng.choice path and the set-based path
def test_large_support_is_sampled_without_replacement_inside_it(n_targets: int) -> None:
    support = np.ones((n_targets, 2), dtype=bool)
    support[1, AGGRESSIVE] = False
    support[4, COOPERATIVE] = False
    belief = Belief.from_support(support)
    mu, w, enumerated = sample_configurations(belief, 150, np.random.default_rng(3))
    assert not enumerated
    assert mu.shape == (150, n_targets)
    assert len(rows(mu)) == 150
    assert (mu[:, 1] == COOPERATIVE).all() and (mu[:, 4] == AGGRESSIVE).all()
    assert support[np.arange(n_targets)[None, :], mu].all()
    assert len(set(w.tolist())) == 1
    assert w.sum() == pytest.approx(1.0)
    # The undetermined targets really vary, about half the time each way (uniform draws).
    free = [i for i in range(n_targets) if i not in (1, 4)]
    share = mu[:, free].mean()
    assert 0.45 < share < 0.55


def test_an_uneven_belief_is_sampled_in_proportion_to_its_probability() -> None:
    """12 free targets, each aggressive with p = 0.9, 50 of 4096 members drawn: distinct,
    drawn from prod Bernoulli(p) (repeats skipped), weighted by their probability. Uniform
    draws would hold 6 aggressive targets on average; these hold 9.9 when measured (an i.i.d.
    draw: 10.8; skipping repeats lowers it)."""
    p = np.tile([0.1, 0.9], (12, 1))
    belief = Belief(p, support_threshold=0.01)
    counts = []
    for seed in range(20):
        mu, w, enumerated = sample_configurations(belief, 50, np.random.default_rng(seed))
        assert not enumerated
        assert mu.shape == (50, 12) and len(rows(mu)) == 50
        expected = config_probability(belief, mu)
        np.testing.assert_allclose(w, expected / expected.sum(), rtol=1e-12)
        assert w.sum() == pytest.approx(1.0, abs=1e-12)
        counts.append(mu.sum(axis=1).mean())
        # The single most probable member (all aggressive, p = 0.28) is always drawn.
        assert (1,) * 12 in rows(mu)
    assert 9.0 < float(np.mean(counts)) < 10.8


def test_a_peaked_belief_may_give_fewer_distinct_members() -> None:
    """2^20 members but nearly all the mass on a few: after a few rounds of draws the sampler
    returns the distinct ones it found (measured: 21), never a repeat."""
    p = np.tile([1.0 - 1e-3, 1e-3], (20, 1))
    belief = Belief(p, support_threshold=1e-4)
    assert belief.size == 2 ** 20
    mu, w, enumerated = sample_configurations(belief, 200, np.random.default_rng(0))
    assert not enumerated
    assert 1 <= mu.shape[0] < 200
    assert len(rows(mu)) == mu.shape[0]
    assert (0,) * 20 in rows(mu)
    assert w.sum() == pytest.approx(1.0, abs=1e-12)
    assert w[rows_index(mu, (0,) * 20)] == w.max()


def rows_index(mu: NDArray[np.int8], row: tuple[int, ...]) -> int:
    return int(np.flatnonzero((mu == np.array(row)).all(axis=1))[0])


def test_behaviours_below_the_threshold_are_not_rolled_out() -> None:
    p = np.tile([0.5, 0.5], (N, 1))
    p[2] = [0.995, 0.005]          # below 0.01: fixed cooperative
    p[5] = [0.004, 0.996]          # fixed aggressive
    belief = Belief(p, support_threshold=0.01)
    mu, w, enumerated = sample_configurations(belief, 200, np.random.default_rng(0))
    assert enumerated and mu.shape == (64, N)
    assert (mu[:, 2] == COOPERATIVE).all() and (mu[:, 5] == AGGRESSIVE).all()
    np.testing.assert_allclose(w, 1.0 / 64, rtol=1e-12)


def test_irrelevant_targets_are_fixed() -> None:
    belief = Belief.uniform(N)
    relevant = np.ones(N, dtype=bool)
    relevant[[0, 1, 2]] = False            # already past the conflict zone
    mu, w, enumerated = sample_configurations(belief, 200, np.random.default_rng(0), relevant)
    assert enumerated, "2^5 = 32 members once three targets are fixed"
    assert mu.shape == (32, N)
    assert (mu[:, [0, 1, 2]] == AGGRESSIVE).all()
    assert rows(mu[:, 3:]) == set(itertools.product((0, 1), repeat=N - 3))
    assert rows(mu) == members(belief, relevant)
    np.testing.assert_allclose(w, 1.0 / 32)
    # An irrelevant target with a determined behaviour keeps that behaviour.
    support = np.ones((N, 2), dtype=bool)
    support[0, AGGRESSIVE] = False
    mu2, _, _ = sample_configurations(Belief.from_support(support), 200,
                                      np.random.default_rng(0), relevant)
    assert (mu2[:, 0] == COOPERATIVE).all()
    # Uneven marginals of irrelevant targets do not weigh the configurations.
    p = uneven_belief().probabilities.copy()
    p[0] = [0.3, 0.7]
    rel = np.ones(N, dtype=bool)
    rel[0] = False
    mu3, w3, _ = sample_configurations(Belief(p, 0.01), 200, np.random.default_rng(0), rel)
    assert (mu3[:, 0] == AGGRESSIVE).all()
    free = [1, 3, 4, 6, 7]
    sub = Belief(p[free], 0.01)
    np.testing.assert_allclose(w3, config_probability(sub, mu3[:, free]), rtol=1e-12)


@pytest.mark.parametrize("belief", [Belief.uniform(10), Belief(np.tile([0.3, 0.7], (10, 1)),
                                                                0.01)],
                         ids=["uniform", "uneven"])
def test_sampling_is_deterministic_for_a_seeded_rng(belief: Belief) -> None:
    a = sample_configurations(belief, 100, np.random.default_rng(42))
    b = sample_configurations(belief, 100, np.random.default_rng(42))
    c = sample_configurations(belief, 100, np.random.default_rng(43))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert rows(a[0]) != rows(c[0])


@pytest.mark.parametrize("bad", [0, -1, -200])
def test_bad_max_samples_is_refused(bad: int) -> None:
    with pytest.raises(ValueError, match="max_samples"):
        sample_configurations(Belief.uniform(N), bad, np.random.default_rng(0))
