"""The design search's decision procedure: a sequential test per candidate, pure functions of Bernoulli
outcomes (no Dask, no pandas), used by :func:`uasim.sweep.search.run_search` and by its simulations.

The question: which is the first candidate, in objective order (lightest first), whose mission success
rate ``p`` exceeds the target ``p0``? Each candidate is tested in turn with Wald's sequential probability
ratio test (SPRT) of H0: p <= p0 against H1: p >= p1 = p0 + delta, on batches of flights:

- after ``n`` flights with ``s`` successes the log likelihood ratio is
  ``llr = s log(p1 / p0) + (n - s) log((1 - p1) / (1 - p0))``, looked at after each batch;
- ``llr >= log(1 / alpha_each)``: the candidate is **certified** (H0 rejected);
  ``llr <= log(beta)``: it is **rejected** (H1 rejected); otherwise another batch;
- ``alpha_each = (1 - confidence) / K`` for K candidates (Bonferroni): the search can end by
  certifying any one of them, so each test gets an equal share of the error budget;
- candidates are tested lightest first; the search stops at the first certified one, which can so only
  win once every lighter candidate has been rejected; ``max_runs`` caps the search's flights (then the
  candidate under test is ``undecided``, the heavier ones ``untested``, and there is no winner);
- the winner is then flown ``confirm_replicates`` times more, on fresh forests and noise, and reported
  with its Clopper-Pearson one-sided lower bound and a Wilson interval.

Guarantees (exact, not Wald's approximations). Under p = p0 the likelihood ratio ``exp(llr)`` is a
martingale with mean 1 (for p < p0 a supermartingale), so by Ville's inequality it ever reaches
``1 / alpha_each`` with probability at most ``alpha_each``, however often it is looked at: a candidate
with p <= p0 is certified with probability <= alpha_each, and the search's winner has p <= p0 with
probability <= K alpha_each = 1 - confidence, whatever the dependence between candidates (common random
numbers) and whatever order they are tested in. Under p = p1, P(reject) = E0[L_N; reject] <= beta (the
ratio is at most beta where the test rejects): a candidate with p >= p1 is rejected with probability
<= beta. Looking only after each batch, and stopping at ``max_runs``, only lower both error rates.

The fixed-sample design with the same guarantees (:func:`fixed_n`): every candidate flown n times, the
winner the lightest whose one-sided Clopper-Pearson lower bound at level ``alpha_each`` exceeds p0, with
n the smallest sample that certifies a candidate at p = p1 with probability >= 1 - beta.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats

from uasim.errors import InputError

__all__ = ["CandidateResult", "Confirmation", "Request", "Search", "SearchDecision", "SearchRule", "clopper_pearson_lower",
           "clopper_pearson_upper", "fixed_n", "simulate_search", "wilson_interval"]

STAGES = ("search", "confirm")
CANDIDATE_STATUSES = ("untested", "testing", "certified", "rejected", "undecided")
SEARCH_STATUSES = ("certified", "none-meets-target", "undecided")
_MAX_FIXED_N = 10_000_000


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not math.isfinite(value):
        raise InputError(f"{name} must be a finite number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class SearchRule:
    """The decision procedure's settings (see the module doc); checked when built.

    ``target``: p0, the success rate to beat, 0 < p0 < 1; ``delta``: p1 = p0 + delta < 1, the rate at
    which a candidate should be certified with probability >= 1 - beta; ``confidence``: 1 - alpha, the
    probability that the winner really has p > p0; ``beta``: the most probability of rejecting a
    candidate with p >= p1; ``batch``: flights per look (>= 1); ``candidates``: K, how many candidates
    share alpha; ``confirm_replicates``: the winner's confirmation flights (0: none).
    """

    target: float
    delta: float
    confidence: float = 0.95
    beta: float = 0.1
    batch: int = 20
    candidates: int = 1
    confirm_replicates: int = 100

    names: Mapping[str, str] = field(default_factory=dict, compare=False, repr=False)  # field -> name in messages

    def __post_init__(self) -> None:
        def name(f: str) -> str:
            return self.names.get(f, f)

        target = _number(name("target"), self.target)
        delta = _number(name("delta"), self.delta)
        if not 0.0 < target < 1.0:
            raise InputError(f"{name('target')} must satisfy 0 < {name('target')} < 1, got {self.target!r}")
        if not 0.0 < delta or not target + delta < 1.0:
            raise InputError(f"{name('delta')} must satisfy 0 < {name('delta')} < 1 - {name('target')} = "
                             f"{1.0 - target:g} (p1 = p0 + delta must be below 1), got {self.delta!r}")
        confidence = _number(name("confidence"), self.confidence)
        if not 0.0 < confidence < 1.0:
            raise InputError(f"{name('confidence')} must satisfy 0 < {name('confidence')} < 1, got {self.confidence!r}")
        beta = _number(name("beta"), self.beta)
        if not 0.0 < beta < 1.0:
            raise InputError(f"{name('beta')} must satisfy 0 < {name('beta')} < 1, got {self.beta!r}")
        for f, lo in (("batch", 1), ("candidates", 1), ("confirm_replicates", 0)):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise InputError(f"{name(f)} must be an integer >= {lo}, got {v!r}")
        for f, v in (("target", target), ("delta", delta), ("confidence", confidence), ("beta", beta),
                     ("batch", int(self.batch)), ("candidates", int(self.candidates)),
                     ("confirm_replicates", int(self.confirm_replicates))):
            object.__setattr__(self, f, v)

    @property
    def p1(self) -> float:
        return self.target + self.delta

    @property
    def alpha(self) -> float:
        """1 - confidence: the most probability that the search's winner has p <= target."""
        return 1.0 - self.confidence

    @property
    def alpha_each(self) -> float:
        """alpha / candidates: each candidate's test's share (Bonferroni)."""
        return self.alpha / self.candidates

    @property
    def upper(self) -> float:
        """The log likelihood ratio at or above which a candidate is certified: log(1 / alpha_each)."""
        return math.log(1.0 / self.alpha_each)

    @property
    def lower(self) -> float:
        """The log likelihood ratio at or below which a candidate is rejected: log(beta)."""
        return math.log(self.beta)

    @property
    def step_success(self) -> float:
        return math.log(self.p1 / self.target)

    @property
    def step_failure(self) -> float:
        return math.log((1.0 - self.p1) / (1.0 - self.target))

    def llr(self, successes, runs):
        """Log likelihood ratio of p1 against p0 after ``runs`` flights with ``successes`` (arrays broadcast)."""
        s = np.asarray(successes, dtype=float)
        return s * self.step_success + (np.asarray(runs, dtype=float) - s) * self.step_failure

    def verdict(self, successes: int, runs: int) -> str:
        """``"certified"``, ``"rejected"`` or ``"testing"`` (another batch) after ``runs`` flights."""
        value = float(self.llr(successes, runs))
        if value >= self.upper:
            return "certified"
        if value <= self.lower:
            return "rejected"
        return "testing"

    def boundaries(self, runs):
        """(certify, reject): after ``runs`` flights, the fewest successes that certify and the most that
        reject, as floats (a count must reach ``ceil(certify)``, or be at most ``floor(reject)``)."""
        n = np.asarray(runs, dtype=float)
        span = self.step_success - self.step_failure
        return (self.upper - n * self.step_failure) / span, (self.lower - n * self.step_failure) / span

    def to_dict(self) -> dict[str, Any]:
        return {"target": self.target, "delta": self.delta, "p1": self.p1, "confidence": self.confidence,
                "alpha": self.alpha, "alpha_each": self.alpha_each, "beta": self.beta, "batch": self.batch,
                "candidates": self.candidates, "confirm_replicates": self.confirm_replicates,
                "llr_certify": self.upper, "llr_reject": self.lower}


@dataclass(frozen=True)
class Request:
    """Flights the procedure asks for: replicates ``start`` to ``stop - 1`` of ``candidate`` in ``stage``
    (``"search"``: the common replicates every candidate flies; ``"confirm"``: fresh ones)."""

    stage: str
    candidate: int
    start: int
    stop: int

    @property
    def runs(self) -> int:
        return self.stop - self.start


@dataclass
class CandidateResult:
    """One candidate's test: ``status`` (one of :data:`CANDIDATE_STATUSES`), flights and successes so far,
    and ``history``: (runs, successes, llr) after each batch."""

    candidate: int
    rank: int
    status: str = "untested"
    runs: int = 0
    successes: int = 0
    history: list[tuple[int, int, float]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"candidate": self.candidate, "rank": self.rank, "status": self.status, "runs": self.runs,
                "successes": self.successes, "history": [list(h) for h in self.history]}


@dataclass(frozen=True)
class Confirmation:
    """The winner's confirmation on fresh replicates: successes of ``runs``, the one-sided Clopper-Pearson
    lower bound ``lower`` and the two-sided Wilson interval at the search's confidence, and ``meets_target``
    (``lower > target``, i.e. the exact one-sided binomial test rejects p <= target)."""

    runs: int
    successes: int
    rate: float
    lower: float
    wilson: tuple[float, float]
    meets_target: bool

    def to_dict(self) -> dict[str, Any]:
        return {"runs": self.runs, "successes": self.successes, "rate": self.rate, "clopper_pearson_lower": self.lower,
                "wilson": list(self.wilson), "meets_target": self.meets_target}


@dataclass(frozen=True)
class SearchDecision:
    """What the search decided: ``status`` (one of :data:`SEARCH_STATUSES`), the ``winner`` (candidate
    index, or None), each candidate's test in objective order, the search stage's flights
    (``search_runs``) and the confirmation (None without a winner or with ``confirm_replicates = 0``)."""

    status: str
    winner: int | None
    candidates: tuple[CandidateResult, ...]
    search_runs: int
    confirmation: Confirmation | None

    def to_dict(self) -> dict[str, Any]:
        return {"status": self.status, "winner": self.winner, "search_runs": self.search_runs,
                "confirmation": None if self.confirmation is None else self.confirmation.to_dict(),
                "candidates": [c.to_dict() for c in self.candidates]}


def clopper_pearson_lower(successes: int, runs: int, confidence: float) -> float:
    """One-sided Clopper-Pearson lower bound on p at ``confidence`` (``scipy.stats.beta``); 0 without successes."""
    if successes <= 0:
        return 0.0
    return float(stats.beta.ppf(1.0 - confidence, successes, runs - successes + 1))


def clopper_pearson_upper(successes: int, runs: int, confidence: float) -> float:
    """One-sided Clopper-Pearson upper bound on p at ``confidence`` (``scipy.stats.beta``); 1 without failures."""
    if successes >= runs:
        return 1.0
    return float(stats.beta.ppf(confidence, successes + 1, runs - successes))


def wilson_interval(successes: int, runs: int, confidence: float) -> tuple[float, float]:
    """Two-sided Wilson score interval for p at ``confidence``."""
    ci = stats.binomtest(int(successes), int(runs)).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


class Search:
    """The decision procedure as a state machine: ask :meth:`request` which flights to fly next, give
    their outcomes (True for success) to :meth:`record`, until :meth:`request` returns None; then
    :meth:`decision`. ``order``: the candidate indices in objective order; ``max_runs``: the most
    flights of the search stage (None: no cap; the confirmation's come on top); ``preflown``: flights
    already spent before the tests, per candidate (its first replicates, flown to rank the candidates by
    an objective estimated from flights): counted in the budget from the start, and not again when a
    test reaches them."""

    def __init__(self, rule: SearchRule, order: Sequence[int], max_runs: int | None = None,
                 preflown: Mapping[int, int] | None = None) -> None:
        if len(order) != rule.candidates or sorted(order) != list(range(rule.candidates)):
            raise InputError(f"order must hold each of the {rule.candidates} candidates once, got {list(order)!r}")
        if max_runs is not None and (isinstance(max_runs, bool) or not isinstance(max_runs, (int, np.integer))
                                     or max_runs < 1):
            raise InputError(f"max_runs must be an integer >= 1, got {max_runs!r}")
        self.rule, self.max_runs = rule, max_runs
        self.candidates = tuple(CandidateResult(candidate=int(c), rank=i) for i, c in enumerate(order))
        self._ranks = {int(c): i for i, c in enumerate(order)}
        self._preflown = {int(c): int(n) for c, n in (preflown or {}).items()}
        self.spent = sum(self._preflown.values())
        if max_runs is not None and self.spent > max_runs:
            raise InputError(f"max_runs = {max_runs} is below the {self.spent} flights already spent")
        self._at = 0  # rank under test
        self._pending: Request | None = None
        self._status: str | None = None  # the search's status once decided
        self._confirmation: Confirmation | None = None

    @property
    def confirmation(self) -> Confirmation | None:
        return self._confirmation

    def rank_of(self, candidate: int) -> int:
        """The place of ``candidate`` in the objective order."""
        return self._ranks[int(candidate)]

    @property
    def winner(self) -> int | None:
        return self.candidates[self._at].candidate if self._status == "certified" else None

    def request(self) -> Request | None:
        """The next flights to fly, or None once the search has decided (and the winner is confirmed)."""
        if self._pending is not None:
            return self._pending
        if self._status is not None:
            if self._status == "certified" and self._confirmation is None and self.rule.confirm_replicates > 0:
                self._pending = Request("confirm", self.winner, 0, self.rule.confirm_replicates)
            return self._pending
        if self._at >= len(self.candidates):
            self._status = "none-meets-target"
            return None
        current = self.candidates[self._at]
        left = None if self.max_runs is None else self.max_runs - self.spent
        if left is not None and left <= 0 and self._preflown.get(current.candidate, 0) <= current.runs:
            self._status = "undecided"
            if current.runs:
                current.status = "undecided"
            return None
        # Replicates flown before the tests cost nothing more.
        free = max(0, self._preflown.get(current.candidate, 0) - current.runs)
        n = self.rule.batch if left is None else min(self.rule.batch, left + free)
        current.status = "testing"
        self._pending = Request("search", current.candidate, current.runs, current.runs + n)
        return self._pending

    def record(self, successes) -> None:
        """The outcomes (bool, one per flight, in replicate order) of the pending :meth:`request`."""
        req = self._pending
        if req is None:
            raise RuntimeError("record() without a pending request()")
        ok = np.asarray(successes, dtype=bool).ravel()
        if len(ok) != req.runs:
            raise ValueError(f"the request was for {req.runs} flights, got {len(ok)} outcomes")
        self._pending = None
        if req.stage == "confirm":
            s, n, conf = int(ok.sum()), req.runs, self.rule.confidence
            lower = clopper_pearson_lower(s, n, conf)
            self._confirmation = Confirmation(runs=n, successes=s, rate=s / n, lower=lower,
                                              wilson=wilson_interval(s, n, conf), meets_target=lower > self.rule.target)
            return
        current = self.candidates[self._at]
        free = min(req.runs, max(0, self._preflown.get(current.candidate, 0) - current.runs))
        current.runs += req.runs
        current.successes += int(ok.sum())
        self.spent += req.runs - free
        current.history.append((current.runs, current.successes, float(self.rule.llr(current.successes, current.runs))))
        verdict = self.rule.verdict(current.successes, current.runs)
        if verdict == "certified":
            current.status = "certified"
            self._status = "certified"
        elif verdict == "rejected":
            current.status = "rejected"
            self._at += 1

    def decision(self) -> SearchDecision:
        if self.request() is not None:
            raise RuntimeError("the search has not decided yet: fly what request() asks for first")
        return SearchDecision(status=self._status, winner=self.winner, candidates=self.candidates,
                              search_runs=self.spent, confirmation=self._confirmation)


@dataclass(frozen=True)
class Simulation:
    """:func:`simulate_search` over ``trials``: per trial the winner's rank (-1: none meets the target,
    -2: undecided) and the search stage's flights."""

    winner_rank: np.ndarray
    flights: np.ndarray

    def rate(self, rank: int) -> float:
        return float(np.mean(self.winner_rank == rank))


def simulate_search(rule: SearchRule, p_true: Sequence[float], rng: np.random.Generator, trials: int,
                    *, max_runs: int | None = None) -> Simulation:
    """Run the whole search ``trials`` times on synthetic candidates whose success probabilities are
    ``p_true`` (in objective order), each flight an independent Bernoulli draw from ``rng``. The
    confirmation is not simulated (it does not change the decision)."""
    p = np.asarray(p_true, dtype=float)
    if p.shape != (rule.candidates,):
        raise ValueError(f"p_true must have one probability per candidate ({rule.candidates}), got shape {p.shape}")
    order = list(range(rule.candidates))
    no_confirm = dataclasses.replace(rule, confirm_replicates=0)
    winner = np.empty(trials, dtype=np.int64)
    flights = np.empty(trials, dtype=np.int64)
    code = {"none-meets-target": -1, "undecided": -2}
    for t in range(trials):
        search = Search(no_confirm, order, max_runs)
        while (req := search.request()) is not None:
            search.record(rng.random(req.runs) < p[req.candidate])
        d = search.decision()
        winner[t] = d.winner if d.winner is not None else code[d.status]
        flights[t] = d.search_runs
    return Simulation(winner_rank=winner, flights=flights)


def fixed_n(rule: SearchRule) -> int:
    """The fixed sample per candidate with the search's guarantees: the smallest n at which a one-shot
    test (one-sided Clopper-Pearson lower bound at level ``alpha_each`` above the target) certifies a
    candidate with p = p1 with probability >= 1 - beta."""
    alpha, p0, p1 = rule.alpha_each, rule.target, rule.p1
    hi = 64
    while hi <= _MAX_FIXED_N:
        n = np.arange(1, hi + 1)
        # The fewest successes whose lower bound exceeds p0: P(X >= s | p0) < alpha (the bound is the p at
        # which that tail equals alpha, and the tail grows with p).
        need = stats.binom.ppf(1.0 - alpha, n, p0).astype(np.int64) + 1
        need = np.where(stats.binom.sf(need - 1, n, p0) >= alpha, need + 1, need)
        power = np.where(need <= n, stats.binom.sf(need - 1, n, p1), 0.0)
        hit = np.flatnonzero(power >= 1.0 - rule.beta)
        if hit.size:
            return int(n[hit[0]])
        hi *= 4
    raise InputError(f"no fixed sample up to {_MAX_FIXED_N} flights per candidate reaches power 1 - beta = "
                     f"{1.0 - rule.beta:g} at p1 = {p1:g}; give a larger delta")


def fixed_n_certifies(successes: int, runs: int, rule: SearchRule) -> bool:
    """Whether the fixed-sample design certifies ``successes`` of ``runs``: the one-sided Clopper-Pearson
    lower bound at level ``alpha_each`` exceeds the target."""
    return clopper_pearson_lower(successes, runs, 1.0 - rule.alpha_each) > rule.target
