"""Design-search benchmark: the flights the sequential search spends against the fixed-sample design
with the same guarantees, and the error rates, on synthetic candidates (no simulator: each flight is a
Bernoulli draw, through the same decision procedure ``uasim sweep search`` runs).

The rule of the shipped example (examples/lightest-suite.toml): target 0.9, delta 0.05, confidence
0.95, beta 0.1, batches of 20, five candidates. The synthetic catalogue, in objective order, has the
success rates the sweeps measured or that bracket them: three 2-D scanners at 40-50 % and two 3-D
LIDARs, one exactly at p1 = 0.95 and one at 0.99.

- ``search_flights_mean``: the search stage's flights, mean over ``TRIALS`` searches;
- ``search_fixed_n_per_candidate``, ``search_fixed_design_flights``: the smallest n at which a one-sided
  Clopper-Pearson test at alpha / K certifies a candidate at p1 with probability 1 - beta, and K n;
- ``search_vs_fixed_design``: the ratio (the issue's target: at most 60 %), and
  ``search_with_confirmation_vs_fixed_design`` with the winner's 100 confirmation flights added;
- ``search_vs_ordered_fixed_n``: against flying n per candidate in objective order until one passes
  (the fixed test's best case for a lightest-first question);
- ``search_false_certification_rate``: every candidate exactly at the target (the worst case), the
  fraction of searches that certify any (at most 1 - confidence = 5 %), and the same for one candidate;
- ``naive_monitoring_false_certification_rate``: one candidate at the target, checked after every batch
  with the one-sided Clopper-Pearson 95 % bounds (certify when the lower bound passes the target, reject
  when the upper one falls below it) up to the fixed design's n: what the sequential test avoids;
- ``search_hard_set_vs_fixed_design``: the ratio on a catalogue close to the target (0.85 to 0.99).
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy import stats

TRIALS = 4000
RULE = {"target": 0.9, "delta": 0.05, "confidence": 0.95, "beta": 0.1, "batch": 20}
CATALOGUE = [0.40, 0.43, 0.50, 0.95, 0.99]
HARD = [0.85, 0.88, 0.92, 0.95, 0.99]
CONFIRM = 100


def _ordered_fixed_flights(p, n: int, rule) -> float:
    """Expected flights of flying n per candidate in order until one passes the one-shot test."""
    from uasim.sweep.sequential import fixed_n_certifies

    need = next(s for s in range(n + 1) if fixed_n_certifies(s, n, rule))
    passes = [float(stats.binom.sf(need - 1, n, q)) for q in p]
    expected, reach = 0.0, 1.0
    for q in passes:
        expected += reach * n
        reach *= 1.0 - q
    return expected


def _naive_monitor_rate(p: float, n_max: int, batch: int, confidence: float, rng, trials: int) -> float:
    """Fraction of runs that a per-batch Clopper-Pearson monitor certifies (lower bound > target)."""
    looks = np.arange(batch, n_max + 1, batch)
    s = np.cumsum(rng.random((trials, n_max)) < p, axis=1)[:, looks - 1]
    n = np.broadcast_to(looks, s.shape)
    alpha = 1.0 - confidence
    lower = np.where(s > 0, stats.beta.ppf(alpha, np.maximum(s, 1), n - s + 1), 0.0)
    upper = np.where(s < n, stats.beta.ppf(confidence, s + 1, np.maximum(n - s, 1)), 1.0)
    target = RULE["target"]
    certify = np.where((lower > target).any(axis=1), (lower > target).argmax(axis=1), looks.size)
    reject = np.where((upper < target).any(axis=1), (upper < target).argmax(axis=1), looks.size)
    return float(np.mean(certify < reject))


def run() -> list[dict]:
    from uasim.sweep.sequential import SearchRule, fixed_n, simulate_search

    t0 = time.perf_counter()
    k = len(CATALOGUE)
    rule = SearchRule(candidates=k, confirm_replicates=0, **RULE)
    n = fixed_n(rule)
    rng = np.random.default_rng(20240611)
    sim = simulate_search(rule, CATALOGUE, rng, TRIALS)
    flights = float(sim.flights.mean())
    fixed = k * n
    ordered = _ordered_fixed_flights(CATALOGUE, n, rule)
    winner = np.bincount(sim.winner_rank[sim.winner_rank >= 0], minlength=k) / TRIALS
    at_target = simulate_search(rule, [RULE["target"]] * k, rng, TRIALS)
    false_k = float(np.mean(at_target.winner_rank >= 0))
    one = SearchRule(candidates=1, confirm_replicates=0, **RULE)
    false_1 = float(np.mean(simulate_search(one, [RULE["target"]], rng, TRIALS).winner_rank >= 0))
    naive = _naive_monitor_rate(RULE["target"], fixed_n(one), RULE["batch"], RULE["confidence"], rng, TRIALS)
    hard = simulate_search(rule, HARD, rng, TRIALS)
    se = math.sqrt(false_k * (1 - false_k) / TRIALS)
    seconds = time.perf_counter() - t0
    note = f"target 0.9, delta 0.05, confidence 0.95, beta 0.1, batch 20; catalogue {CATALOGUE}; {TRIALS} searches"
    return [
        {"name": "search_flights_mean", "value": round(flights, 1), "unit": "flights", "note": note,
         "winner_rates_by_rank": [round(float(w), 4) for w in winner]},
        {"name": "search_fixed_n_per_candidate", "value": n, "unit": "flights",
         "note": "smallest n with P(one-sided Clopper-Pearson lower bound at alpha/K > 0.9 | p = 0.95) >= 0.9"},
        {"name": "search_fixed_design_flights", "value": fixed, "unit": "flights", "note": f"{k} candidates x {n}"},
        {"name": "search_vs_fixed_design", "value": round(100 * flights / fixed, 1), "unit": "%",
         "note": "search stage / fixed design (target: at most 60%)"},
        {"name": "search_with_confirmation_vs_fixed_design", "value": round(100 * (flights + CONFIRM) / fixed, 1),
         "unit": "%", "note": f"with the winner's {CONFIRM} confirmation flights"},
        {"name": "search_vs_ordered_fixed_n", "value": round(100 * flights / ordered, 1), "unit": "%",
         "note": f"against n per candidate in objective order until one passes ({ordered:.0f} flights expected)"},
        {"name": "search_false_certification_rate", "value": round(100 * false_k, 2), "unit": "%",
         "note": f"all {k} candidates at p = 0.9; Monte Carlo s.e. {100 * se:.2f} pp; one candidate: "
                 f"{100 * false_1:.2f}%; bound 5%"},
        {"name": "naive_monitoring_false_certification_rate", "value": round(100 * naive, 2), "unit": "%",
         "note": "one candidate at p = 0.9, one-sided Clopper-Pearson 95% bounds checked after every batch of 20"},
        {"name": "search_hard_set_vs_fixed_design", "value": round(100 * float(hard.flights.mean()) / fixed, 1),
         "unit": "%", "note": f"catalogue {HARD}: mean {hard.flights.mean():.0f} flights, "
                              f"winner rank rates "
                              f"{[round(float(np.mean(hard.winner_rank == r)), 3) for r in range(k)]}"},
        {"name": "search_benchmark_s", "value": round(seconds, 1), "unit": "s", "note": "this benchmark's own time"},
    ]


if __name__ == "__main__":
    import json

    for row in run():
        print(json.dumps(row))
