"""The design search's decision procedure on synthetic Bernoulli candidates: its error rates, its
winner, its budget, and the fixed-sample design it is compared with."""

import math

import numpy as np
import pytest
from scipy import stats

from uasim.errors import InputError
from uasim.sweep.sequential import (Request, Search, SearchRule, clopper_pearson_lower, fixed_n, fixed_n_certifies,
                                    simulate_search, wilson_interval)

TRIALS = 4000


def _tolerance(rate: float, trials: int) -> float:
    """Three Monte Carlo standard errors of an estimated rate."""
    return 3.0 * math.sqrt(rate * (1.0 - rate) / trials)


@pytest.mark.parametrize("candidates, batch", [(1, 5), (4, 20)])
def test_candidates_exactly_at_the_target_are_certified_at_most_one_minus_confidence_of_the_time(candidates, batch):
    # p = p0 is the worst case for a false certification (the likelihood ratio is then a martingale).
    rule = SearchRule(target=0.9, delta=0.05, confidence=0.95, beta=0.1, batch=batch, candidates=candidates,
                      confirm_replicates=0)
    sim = simulate_search(rule, [0.9] * candidates, np.random.default_rng(20240611), TRIALS)
    false_certified = float(np.mean(sim.winner_rank >= 0))
    assert false_certified <= rule.alpha + _tolerance(rule.alpha, TRIALS), false_certified
    assert np.all(sim.winner_rank != -2)  # no budget: every search ends with a decision


def test_a_candidate_at_p1_is_rejected_at_most_beta_of_the_time():
    rule = SearchRule(target=0.8, delta=0.1, confidence=0.95, beta=0.1, batch=10, candidates=1, confirm_replicates=0)
    sim = simulate_search(rule, [0.9], np.random.default_rng(7), 2000)
    assert sim.rate(-1) <= rule.beta + _tolerance(rule.beta, 2000)


def test_a_clearly_good_candidate_is_certified_and_a_clearly_bad_one_rejected_quickly():
    rule = SearchRule(target=0.9, delta=0.05, batch=20, candidates=1, confirm_replicates=0)
    good = simulate_search(rule, [0.995], np.random.default_rng(1), 500)
    assert good.rate(0) >= 0.99
    bad = simulate_search(rule, [0.4], np.random.default_rng(2), 500)
    assert bad.rate(-1) == 1.0 and np.all(bad.flights == 20)  # one batch is enough evidence


def test_the_right_winner_is_found_among_a_synthetic_set():
    # Objective order: two poor light candidates, then the first good one, then a heavier, better one.
    rule = SearchRule(target=0.9, delta=0.05, batch=20, candidates=4, confirm_replicates=0)
    sim = simulate_search(rule, [0.3, 0.6, 0.97, 0.99], np.random.default_rng(3), 1000)
    assert sim.rate(2) >= 0.95
    assert sim.rate(0) == 0.0 and sim.rate(1) == 0.0
    # The poor candidates cost one batch each; the flights are far fewer than the fixed design's.
    assert np.all(sim.flights >= 40) and sim.flights.mean() < 0.3 * 4 * fixed_n(rule)


def test_the_same_seed_gives_the_same_searches():
    rule = SearchRule(target=0.7, delta=0.1, batch=5, candidates=3, confirm_replicates=0)
    a = simulate_search(rule, [0.6, 0.75, 0.9], np.random.default_rng(11), 200)
    b = simulate_search(rule, [0.6, 0.75, 0.9], np.random.default_rng(11), 200)
    np.testing.assert_array_equal(a.winner_rank, b.winner_rank)
    np.testing.assert_array_equal(a.flights, b.flights)


def _drive(search: Search, outcomes: dict[int, np.ndarray]) -> list[Request]:
    """Answer every request from fixed outcome arrays per candidate; return the requests made."""
    asked = []
    while (req := search.request()) is not None:
        asked.append(req)
        search.record(outcomes[(req.stage, req.candidate)][req.start:req.stop])
    return asked


def test_candidates_are_tested_in_objective_order_and_the_first_certified_wins_then_is_confirmed():
    rule = SearchRule(target=0.7, delta=0.15, batch=5, candidates=3, confirm_replicates=8)
    outcomes = {("search", 2): np.zeros(100, bool), ("search", 0): np.ones(100, bool), ("search", 1): np.ones(100, bool),
                ("confirm", 0): np.array([1, 1, 1, 1, 1, 1, 1, 0], bool)}
    search = Search(rule, order=[2, 0, 1])
    asked = _drive(search, outcomes)
    d = search.decision()
    # Candidate 2 (first in order) fails its first batch; candidate 0 needs ceil(upper / log(p1/p0)) successes.
    need = math.ceil(rule.upper / math.log(rule.p1 / rule.target))
    batches = math.ceil(need / rule.batch)
    assert asked[0] == Request("search", 2, 0, 5)
    assert asked[1:1 + batches] == [Request("search", 0, 5 * i, 5 * i + 5) for i in range(batches)]
    assert asked[-1] == Request("confirm", 0, 0, 8)
    assert d.status == "certified" and d.winner == 0 and d.search_runs == 5 + 5 * batches
    assert [c.status for c in d.candidates] == ["rejected", "certified", "untested"]
    assert [c.candidate for c in d.candidates] == [2, 0, 1]
    cf = d.confirmation
    assert (cf.runs, cf.successes) == (8, 7)
    assert cf.lower == pytest.approx(stats.beta.ppf(0.05, 7, 2)) and not cf.meets_target
    assert cf.wilson == pytest.approx(wilson_interval(7, 8, 0.95))


def test_max_runs_caps_the_flights_and_leaves_the_search_undecided():
    rule = SearchRule(target=0.9, delta=0.05, batch=20, candidates=2, confirm_replicates=10)
    # Exactly at the boundary of neither decision: 23 of 25 successes keep the test going.
    middle = np.tile(np.array([True] * 23 + [False] * 2), 10)
    search = Search(rule, order=[0, 1], max_runs=45)
    asked = _drive(search, {("search", 0): middle, ("search", 1): np.ones(500, bool)})
    d = search.decision()
    assert [r.runs for r in asked] == [20, 20, 5]  # the last batch is cut to the budget
    assert d.status == "undecided" and d.winner is None and d.search_runs == 45 and d.confirmation is None
    assert [c.status for c in d.candidates] == ["undecided", "untested"]


def test_every_candidate_rejected_means_none_meets_the_target():
    rule = SearchRule(target=0.9, delta=0.05, batch=10, candidates=2, confirm_replicates=10)
    search = Search(rule, order=[1, 0])
    _drive(search, {("search", 0): np.zeros(10, bool), ("search", 1): np.zeros(10, bool)})
    d = search.decision()
    assert d.status == "none-meets-target" and d.winner is None and d.search_runs == 20
    assert [c.status for c in d.candidates] == ["rejected", "rejected"]


def test_the_boundaries_are_the_verdicts_counts():
    rule = SearchRule(target=0.8, delta=0.1, batch=1, candidates=3)
    for n in range(1, 150):
        certify, reject = rule.boundaries(n)
        for s in range(n + 1):
            v = rule.verdict(s, n)
            assert (v == "certified") == (s >= math.ceil(certify - 1e-9)), (n, s)
            assert (v == "rejected") == (s <= math.floor(reject + 1e-9)), (n, s)


@pytest.mark.parametrize("target, delta, candidates", [(0.9, 0.05, 4), (0.7, 0.1, 1), (0.5, 0.2, 3)])
def test_fixed_n_is_the_smallest_sample_a_clopper_pearson_test_certifies_p1_with_power(target, delta, candidates):
    rule = SearchRule(target=target, delta=delta, beta=0.1, candidates=candidates)

    def power(n: int) -> float:
        # The one-sided Clopper-Pearson lower bound of every count at once, straight from scipy.stats.beta.
        s = np.arange(1, n + 1)
        certified = s[stats.beta.ppf(rule.alpha_each, s, n - s + 1) > rule.target]
        return 0.0 if certified.size == 0 else float(stats.binom.sf(certified[0] - 1, n, rule.p1))

    n = fixed_n(rule)
    need = next(s for s in range(n + 1) if fixed_n_certifies(s, n, rule))
    assert power(n) == pytest.approx(stats.binom.sf(need - 1, n, rule.p1)) and power(n) >= 0.9
    assert all(power(m) < 0.9 for m in range(1, n))


def test_clopper_pearson_lower_bound():
    assert clopper_pearson_lower(0, 10, 0.95) == 0.0
    assert clopper_pearson_lower(10, 10, 0.95) == pytest.approx(0.05 ** (1 / 10))
    lo = clopper_pearson_lower(37, 50, 0.95)
    assert stats.binom.sf(36, 50, lo) == pytest.approx(0.05)  # P(X >= 37 | p = lower) = alpha


@pytest.mark.parametrize("kwargs, message", [
    ({"target": 1.0, "delta": 0.05}, r"target must satisfy 0 < target < 1, got 1.0"),
    ({"target": 0.9, "delta": 0.1}, r"delta must satisfy 0 < delta < 1 - target = 0.1 \(p1 = p0 \+ delta must be below 1\)"),
    ({"target": 0.9, "delta": -0.01}, r"delta must satisfy"),
    ({"target": 0.9, "delta": 0.05, "confidence": 1.0}, r"confidence must satisfy 0 < confidence < 1, got 1.0"),
    ({"target": 0.9, "delta": 0.05, "beta": 0}, r"beta must satisfy 0 < beta < 1, got 0"),
    ({"target": 0.9, "delta": 0.05, "batch": 0}, r"batch must be an integer >= 1, got 0"),
    ({"target": 0.9, "delta": 0.05, "batch": 2.5}, r"batch must be an integer >= 1, got 2.5"),
    ({"target": 0.9, "delta": 0.05, "confirm_replicates": -1}, r"confirm_replicates must be an integer >= 0"),
    ({"target": "0.9", "delta": 0.05}, r"target must be a finite number, got '0.9'"),
    ({"target": True, "delta": 0.05}, r"target must be a finite number, got True"),
])
def test_bad_rules_name_the_setting(kwargs, message):
    with pytest.raises(InputError, match=message):
        SearchRule(**kwargs)


def test_the_state_machine_refuses_misuse():
    rule = SearchRule(target=0.9, delta=0.05, batch=4, candidates=2)
    with pytest.raises(InputError, match="order must hold each of the 2 candidates once"):
        Search(rule, order=[0, 0])
    with pytest.raises(InputError, match="max_runs must be an integer >= 1, got 0"):
        Search(rule, order=[0, 1], max_runs=0)
    search = Search(rule, order=[0, 1])
    with pytest.raises(RuntimeError, match="record"):
        search.record([True])
    search.request()
    with pytest.raises(ValueError, match="the request was for 4 flights, got 3 outcomes"):
        search.record([True] * 3)
    with pytest.raises(RuntimeError, match="has not decided yet"):
        search.decision()


def test_flights_spent_before_the_tests_count_once():
    # A ranking round flew the first 5 replicates of both candidates: 10 flights before any test.
    rule = SearchRule(target=0.7, delta=0.15, batch=5, candidates=2, confirm_replicates=0)
    search = Search(rule, order=[1, 0], max_runs=17, preflown={0: 5, 1: 5})
    assert search.spent == 10
    asked = _drive(search, {("search", 1): np.zeros(50, bool), ("search", 0): np.ones(50, bool)})
    d = search.decision()
    # Candidate 1 is rejected on its ranking batch (free); candidate 0's ranking batch is free too, then
    # the 7 flights left of the budget go to it as a full batch and a cut one.
    assert [(r.candidate, r.start, r.stop) for r in asked] == [(1, 0, 5), (0, 0, 5), (0, 5, 10), (0, 10, 12)]
    assert d.search_runs == 17 and d.status == "undecided"
    with pytest.raises(InputError, match="max_runs = 8 is below the 10 flights already spent"):
        Search(rule, order=[0, 1], max_runs=8, preflown={0: 5, 1: 5})
