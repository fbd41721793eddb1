"""Design search: the lightest candidate that meets a mission-success target, certified sequentially.

A search file is a sweep file's ``[base]`` with the candidates and the target instead of factors and
replicates::

    name = "lightest-suite"
    root_seed = 3
    objective = "sensor_mass_kg"   # minimised: sensor_mass_kg, sensor_power_w, total_mass_kg, energy_per_km_j
    target = { outcome = "completed", probability = 0.9, confidence = 0.95 }   # also delta, beta
    batch = 20                     # flights per look at the evidence
    max_runs = 2000                # the most flights of the search stage
    confirm_replicates = 100       # the winner's confirmation flights, on fresh forests and noise
    [base]                         # as in a sweep
    [base.forest]
    density_per_m2 = 0.001
    [candidates]                   # factor paths and their choices; the candidates are every combination
    sensors = [["mems-imu", "generic-2d"], ["mems-imu", "velodyne-vlp16"]]
    "aircraft.battery_wh" = [60.0, 100.0]

``target``: ``probability`` p0, the success rate (a flight's outcome ``completed``) a candidate must
beat; ``confidence`` (default 0.95): the probability that the winner really has p > p0; ``delta``
(default 0.05): p1 = p0 + delta is the rate a candidate must have to be certified with probability
>= 1 - ``beta`` (default 0.1). The candidates' paths are a sweep's factor paths, checked the same way
(each choice built into a FlyConfig).

``energy_per_km_j`` is not known before flight: the search first flies one batch of every candidate
(the ranking round), orders the candidates by their mean energy per km over those flights (flights
with no energy figure, errors, left out; a candidate without any goes last), and then tests them in
that order; each test counts its ranking batch as its first. The order is an estimate, not certified;
the success guarantee holds for any order, even one taken from the flights.

The decision procedure is :mod:`uasim.sweep.sequential`'s: candidates in objective order (ties broken
by the other known quantities, then file order), each tested by an SPRT on batches of the common
replicates, the first certified one the winner, then its confirmation. Replicate r of the search flies
the forest and noise of replicate r of a sweep with the same ``root_seed`` (child 1 of
``SeedSequence(root_seed)``), at every candidate (common random numbers); the confirmation flies
replicates of child 2, which the search never flies.

The folder ``DIR``: ``search-spec.json`` (what it holds: the search's id, its file's content, the
candidates), ``results/part-NNNNN.parquet`` (every flight's record, written as batches finish, as a
sweep writes them), ``results.parquet`` / ``results.csv`` (every flight with its stage, candidate,
replicate and seeds), ``search.md``, ``search.json`` and the plots (:mod:`uasim.sweep.search_report`).
Running the same search into the same folder resumes it: the decisions are replayed from the recorded
flights, and only flights not yet recorded are flown, so a resumed search decides exactly as an
uninterrupted one. ``max_runs`` is not part of the search's identity: a search that ran out of flights
can be resumed with a larger one.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uasim import __version__
from uasim.config import check_seed, load_toml
from uasim.errors import InputError
from uasim.sweep.design import KNOWN_BEFORE_FLIGHT, REPLICATE_STREAM, level_label
from uasim.sweep.sequential import Request, Search, SearchDecision, SearchRule
from uasim.sweep.spec import SweepSpec, check_keys, read_flights, read_int, read_name

__all__ = ["ESTIMATED_OBJECTIVES", "KNOWN_OBJECTIVES", "OBJECTIVES", "SEARCH_KEYS", "TARGET_KEYS", "SearchOutcome", "SearchPlan", "SearchSpec", "load_search", "plan_search",
           "run_search", "search_from_mapping"]

SEARCH_KEYS = ("name", "root_seed", "objective", "target", "batch", "max_runs", "confirm_replicates", "max_retries",
               "base", "candidates")
TARGET_KEYS = ("outcome", "probability", "confidence", "delta", "beta")
SUCCESS_OUTCOMES = ("completed",)  # what a target can count as success
KNOWN_OBJECTIVES = KNOWN_BEFORE_FLIGHT  # known before any flight, so the ranking costs none
ESTIMATED_OBJECTIVES = ("energy_per_km_j",)  # means over flights: a ranking round flies one batch of each first
OBJECTIVES = KNOWN_OBJECTIVES + ESTIMATED_OBJECTIVES
DEFAULT_MAX_RUNS = 2000
CONFIRM_STREAM = 2  # SeedSequence(root_seed)'s child that the confirmation flies
CONFIRM_RUN_ID0 = 1 << 40  # run ids of the confirmation start here (the search's are replicate * K + candidate)
MARKER = "search-spec.json"
_MAX_CANDIDATES = 10_000
_MAX_RUNS_CAP = 10_000_000
# The rule's settings as the search file names them.
_FILE_NAMES = {"target": "target.probability", "delta": "target.delta", "confidence": "target.confidence",
               "beta": "target.beta"}
_RULE_KEYS = ("target", "delta", "confidence", "beta", "batch", "confirm_replicates")


@dataclass(frozen=True)
class SearchSpec:
    """A validated search file: the candidates (a full-factorial :class:`SweepSpec` over ``[base]``),
    the ``objective`` to minimise, the decision ``rule`` and ``max_runs``."""

    candidates: SweepSpec
    objective: str
    rule: SearchRule
    max_runs: int

    @property
    def name(self) -> str:
        return self.candidates.name

    @property
    def source(self) -> str:
        return self.candidates.source

    def to_dict(self) -> dict[str, Any]:
        """Plain data in the search file's form (the file's meaning, not its formatting)."""
        sweep, rule = self.candidates.to_dict(), self.rule
        return {"name": sweep["name"], "root_seed": sweep["root_seed"], "objective": self.objective,
                "target": {"outcome": SUCCESS_OUTCOMES[0], "probability": rule.target, "confidence": rule.confidence,
                           "delta": rule.delta, "beta": rule.beta},
                "batch": rule.batch, "max_runs": self.max_runs, "confirm_replicates": rule.confirm_replicates,
                "max_retries": sweep["max_retries"], "base": sweep["base"],
                "candidates": {f["path"]: f["levels"] for f in sweep["factors"]}}


def load_search(path: str | os.PathLike) -> SearchSpec:
    """Read and check a search file; any problem raises InputError naming it (see the module doc)."""
    path = Path(path)
    return search_from_mapping(load_toml(path), source=str(path), base_dir=path.resolve().parent,
                               default_name=path.stem)


def search_from_mapping(data: Mapping[str, Any], *, source: str = "search", base_dir: Path | None = None,
                        default_name: str = "search") -> SearchSpec:
    """A :class:`SearchSpec` from the plain data of a search file (relative paths against ``base_dir``)."""
    check_keys(data, SEARCH_KEYS, source, "search")
    name = read_name(data, source, default_name)
    root_seed = check_seed("root_seed", data.get("root_seed", 0), source=source)
    max_retries = read_int(source, "max_retries", data.get("max_retries", 2), 0, 10)
    objective = data.get("objective", "sensor_mass_kg")
    if objective not in OBJECTIVES:
        raise InputError(f"unknown objective {objective!r} in {source}; choose one of: {', '.join(OBJECTIVES)}")
    target = data.get("target")
    if target is None:
        raise InputError(f"{source} needs target = {{ probability = <p0>, confidence = 0.95 }} (the success rate "
                         "to beat)")
    check_keys(target, TARGET_KEYS, f"target in {source}", "target")
    outcome = target.get("outcome", SUCCESS_OUTCOMES[0])
    if outcome not in SUCCESS_OUTCOMES:
        raise InputError(f"unknown target outcome {outcome!r} in {source}; choose one of: {', '.join(SUCCESS_OUTCOMES)}")
    if "probability" not in target:
        raise InputError(f"target in {source} needs probability = <p0> (the success rate to beat, 0 < p0 < 1)")
    max_runs = read_int(source, "max_runs", data.get("max_runs", DEFAULT_MAX_RUNS), 1, _MAX_RUNS_CAP)
    choices = data.get("candidates", {})
    if not isinstance(choices, Mapping):
        raise InputError(f"candidates in {source} must be a table ([candidates]) of factor paths and their choices, "
                         f"got {choices!r}")
    raw_factors = [{"path": path, "levels": levels} for path, levels in choices.items()]
    base, factors = read_flights({"base": data.get("base", {}), "factors": raw_factors}, source=source,
                                 base_dir=base_dir, design="full-factorial")
    candidates = SweepSpec(name=name, root_seed=root_seed, replicates=1, design="full-factorial", samples=None,
                           hold="none", base=base, factors=tuple(factors), max_retries=max_retries, source=source)
    n_candidates = math.prod(len(f.levels) for f in factors)
    if n_candidates > _MAX_CANDIDATES:
        raise InputError(f"{source} has {n_candidates} candidates; at most {_MAX_CANDIDATES} are allowed")
    try:
        rule = SearchRule(target=target["probability"], delta=target.get("delta", 0.05),
                          confidence=target.get("confidence", 0.95), beta=target.get("beta", 0.1),
                          batch=data.get("batch", 20), candidates=n_candidates,
                          confirm_replicates=data.get("confirm_replicates", 100), names=_FILE_NAMES)
    except InputError as exc:
        raise InputError(f"{exc} in {source}") from None
    spec = SearchSpec(candidates=candidates, objective=objective, rule=rule, max_runs=max_runs)
    _check_budget(spec, max_runs, f"max_runs in {source}")
    return spec


def _check_budget(spec: SearchSpec, max_runs: int, what: str) -> None:
    """An estimated objective's ranking round flies one batch of every candidate: the budget must hold it."""
    need = spec.rule.batch * spec.rule.candidates
    if spec.objective in ESTIMATED_OBJECTIVES and max_runs < need:
        raise InputError(f"{what} must be at least batch x candidates = {need} for objective {spec.objective!r} "
                         f"(its ranking round flies one batch of every candidate), got {max_runs}")


@dataclass
class SearchPlan:
    """The candidates of a search, built and ranked: ``points`` (factor path -> level), ``configs``
    (their FlyConfigs, seed 0), ``order`` (candidate indices, best objective first), ``known``
    (per candidate: the quantities known before flight), and ``search_id`` (a hash of what determines
    the decisions: the candidates' flights, the seeds' root, the rule; not ``max_runs``). With an
    objective estimated from flights, ``order`` is the file's until :meth:`rank_by` sets it and
    ``estimates`` holds each candidate's mean and number of flights."""

    spec: SearchSpec
    points: list[dict[str, Any]]
    configs: list[Any]
    order: list[int]
    known: list[dict[str, float]]
    search_id: str
    estimates: dict[int, dict[str, float]] | None = None

    @property
    def estimated(self) -> bool:
        return self.spec.objective in ESTIMATED_OBJECTIVES

    def objective_value(self, candidate: int) -> float | None:
        """The candidate's objective: known, or the estimate that ranked it (None before the ranking)."""
        if not self.estimated:
            return self.known[candidate][self.spec.objective]
        return None if self.estimates is None else self.estimates[candidate]["mean"]

    def rank_by(self, estimates: Mapping[int, Mapping[str, float]]) -> None:
        """Order the candidates by the estimated objective (a candidate without one goes last)."""
        self.estimates = {int(c): dict(v) for c, v in estimates.items()}
        self.order = _ranked(self.known, {c: self.estimates[c]["mean"] for c in range(self.k)}, self.spec.objective)

    @property
    def k(self) -> int:
        return len(self.points)

    def label(self, candidate: int) -> str:
        point = self.points[candidate]
        if not point:
            return "base"
        return ", ".join(str(level_label(v)) if len(point) == 1 else f"{path}={level_label(v)}"
                         for path, v in point.items())

    def run_id(self, stage: str, candidate: int, replicate: int) -> int:
        return (CONFIRM_RUN_ID0 if stage == "confirm" else 0) + int(replicate) * self.k + int(candidate)

    def decode(self, run_ids) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(confirm: bool, candidate, replicate) arrays of the given run ids."""
        ids = np.asarray(run_ids, dtype=np.int64)
        confirm = ids >= CONFIRM_RUN_ID0
        local = ids - np.where(confirm, CONFIRM_RUN_ID0, 0)
        return confirm, local % self.k, local // self.k

    def table(self, run_ids):
        """The planned rows (pandas) of ``run_ids``: run_id, stage, candidate, replicate, seeds, case_id,
        the factors, the suite's mass and power."""
        import pandas as pd

        from uasim.sweep.design import run_table, seed_rows

        ids = np.sort(np.asarray(list(run_ids), dtype=np.int64))
        confirm, candidate, replicate = self.decode(ids)
        seeds = np.zeros((len(ids), 3), dtype=np.int64)
        for flag, stream in ((False, REPLICATE_STREAM), (True, CONFIRM_STREAM)):
            mask = confirm == flag
            seeds[mask] = seed_rows(self.spec.candidates.root_seed, replicate[mask], stream=stream)
        table = run_table(self.spec.candidates, self.points, self.configs, candidate, replicate, seeds)
        table["candidate"] = table.pop("point")
        rank = np.empty(self.k, dtype=np.int64)
        rank[self.order] = np.arange(self.k)
        head = {"run_id": ids, "stage": np.where(confirm, "confirm", "search").astype(object),
                "candidate": table.pop("candidate"), "rank": rank[candidate]}
        return pd.DataFrame({**head, **table})

    def flights(self, request: Request) -> list[tuple[int, Any]]:
        """(run_id, FlyConfig) of each flight ``request`` asks for, in replicate order."""
        from uasim.sweep.design import seed_rows, seeded

        stream = CONFIRM_STREAM if request.stage == "confirm" else REPLICATE_STREAM
        replicates = np.arange(request.start, request.stop)
        seeds = seed_rows(self.spec.candidates.root_seed, replicates, stream=stream)
        config = self.configs[request.candidate]
        if config.forest_config is None:
            seeds[:, 1] = -1
        return [(self.run_id(request.stage, request.candidate, r), seeded(config, *row))
                for r, row in zip(replicates.tolist(), seeds.tolist())]

    def meta(self) -> dict[str, Any]:
        """What ``search-spec.json`` records."""
        return {"search_id": self.search_id, "name": self.spec.name, "candidates_total": self.k,
                "spec": self.spec.to_dict(), "uasim_version": __version__,
                "candidates": [{"candidate": c, "rank": None if self.estimated else int(self.order.index(c)),
                                "label": self.label(c),
                                "factors": {p: level_label(v) for p, v in self.points[c].items()},
                                "case_id": self.configs[c].case_id(), **self.known[c]} for c in range(self.k)]}


def plan_search(spec: SearchSpec) -> SearchPlan:
    """Build every candidate of ``spec`` (so check it as a FlyConfig) and rank them by the objective."""
    from uasim.sweep.design import design_points, point_configs

    points = design_points(spec.candidates)
    configs = point_configs(spec.candidates, points)
    known = [{name: float(getattr(c, name)) for name in KNOWN_BEFORE_FLIGHT} for c in configs]
    order = _ranked(known, None, spec.objective)
    digest = hashlib.sha256()
    what = {"name": spec.name, "root_seed": spec.candidates.root_seed, "factors": [f.path for f in spec.candidates.factors],
            "cases": [c.case_id() for c in configs], "rule": {k: getattr(spec.rule, k) for k in _RULE_KEYS},
            "objective": spec.objective}
    digest.update(json.dumps(what, sort_keys=True).encode())
    return SearchPlan(spec=spec, points=points, configs=configs, order=order, known=known,
                      search_id=digest.hexdigest()[:16])


def _ranked(known: list[dict[str, float]], estimate: Mapping[int, float] | None, objective: str) -> list[int]:
    """Candidate indices by the objective (``estimate[c]`` for an estimated one; NaN last), then the known
    quantities, rounded so that sums of the same masses in another order tie, then the file's order."""
    tie_breaks = [n for n in KNOWN_BEFORE_FLIGHT if n != objective]
    if objective in KNOWN_BEFORE_FLIGHT:
        tie_breaks.insert(0, objective)

    def key(c: int):
        first = ()
        if estimate is not None:
            v = estimate[c]
            first = (math.inf if v is None or not math.isfinite(v) else round(v, 9),)
        return (*first, *(round(known[c][n], 9) for n in tie_breaks), c)

    return sorted(range(len(known)), key=key)


@dataclass
class SearchOutcome:
    """What :func:`run_search` did: the ``decision``, the flights recorded in the folder (``recorded``)
    and flown by this call (``flown_now``), the workers, the results table (pandas) and the report's
    summary (None without ``report``). Times in seconds."""

    out_dir: Path
    plan: SearchPlan
    decision: SearchDecision
    recorded: int
    flown_now: int
    workers: int
    wall_s: float
    results: Any
    summary: dict | None = None
    phases_s: dict = field(default_factory=dict)


def run_search(
    search,
    out_dir: str | os.PathLike,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    max_runs: int | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
    run_fn: Callable | None = None,
    report: bool = True,
    warm_up: bool = True,
) -> SearchOutcome:
    """Run (or resume) the search ``search`` (a SearchSpec or a search file path) into ``out_dir``.

    ``workers`` / ``scheduler`` as for :func:`uasim.sweep.engine.run_sweep`; ``max_runs`` replaces the
    file's cap on the search stage's flights. ``progress(event)`` is called after each batch with a dict:
    ``stage``, ``candidate``, ``rank``, ``label``, ``runs``, ``successes`` (the candidate's so far),
    ``status`` (its status after the batch), ``search_runs`` (the search stage's flights so far) and
    ``flown_now``; with an estimated objective, first one event per candidate with ``stage`` ``"rank"``,
    its ``estimate`` and ``runs``, in the order found. ``run_fn`` replaces the flight (config -> record; tests). Writes the results and, with
    ``report``, search.md, search.json and the plots.
    """
    from uasim.sweep.engine import (ClusterSession, _clear_temporaries, _PartWriter, _read_parts, check_run_options,
                                    join_results, prepare_folder, run_tasks, warm_config, write_results)

    t_start = time.perf_counter()
    phases: dict[str, float] = {}
    check_run_options(workers, scheduler)
    if max_runs is not None and (isinstance(max_runs, bool) or not isinstance(max_runs, int)
                                 or not 1 <= max_runs <= _MAX_RUNS_CAP):
        raise InputError(f"max_runs must be an integer with 1 <= max_runs <= {_MAX_RUNS_CAP}, got {max_runs!r}")
    spec = search if isinstance(search, SearchSpec) else load_search(search)
    cap = max_runs if max_runs is not None else spec.max_runs
    _check_budget(spec, cap, "--max-runs")
    plan = plan_search(spec)
    out_dir = Path(out_dir)
    meta = plan.meta()
    prepare_folder(out_dir, marker=MARKER, meta=meta, id_key="search_id", kind="search",
                   describe=lambda m: f"{m.get('name')!r}, {m.get('candidates_total')} candidates, id {m.get('search_id')}",
                   first_files=lambda folder: None)
    _clear_temporaries(out_dir)
    done = _read_parts(out_dir)
    outcome_of = dict(zip(done["run_id"].astype("int64").tolist(), done["outcome"].tolist()))
    energy_of = dict(zip(done["run_id"].astype("int64").tolist(), done["energy_per_km_j"].astype(float).tolist()))
    phases["plan"] = time.perf_counter() - t_start

    first = plan.order[0]
    session = ClusterSession(workers, scheduler, spec.candidates.max_retries, phases=phases,
                             warm=warm_config(spec.candidates.base, plan.points[first], plan.configs)
                             if warm_up and run_fn is None else None)
    writer = None
    flown = 0

    def fly(wanted: list[tuple[int, Any]]) -> None:
        """Fly those of ``wanted`` not recorded yet, as one window of tasks."""
        nonlocal writer, flown
        missing = [(run_id, config) for run_id, config in wanted if run_id not in outcome_of]
        if missing:
            writer = writer or _PartWriter(out_dir)
            client = session.client()
            records = run_tasks(client, missing, key_prefix=f"uasim-search-{plan.search_id}", writer=writer,
                                run_fn=run_fn, window=2 * session.n_workers)
            outcome_of.update((int(r["run_id"]), r["outcome"]) for r in records)
            energy_of.update((int(r["run_id"]), float(r["energy_per_km_j"])) for r in records)
            flown += len(records)

    t_runs = time.perf_counter()
    try:
        preflown = None
        if plan.estimated:
            # The ranking round: the first batch of every candidate (the tests count these flights too).
            first_batches = [plan.flights(Request("search", c, 0, spec.rule.batch)) for c in range(plan.k)]
            fly([f for batch in first_batches for f in batch])
            plan.rank_by({c: _mean_of([energy_of[run_id] for run_id, _ in batch])
                          for c, batch in enumerate(first_batches)})
            preflown = {c: spec.rule.batch for c in range(plan.k)}
            if progress is not None:
                for c in plan.order:
                    progress({"stage": "rank", "candidate": c, "rank": plan.order.index(c), "label": plan.label(c),
                              "runs": plan.estimates[c]["n"], "estimate": plan.estimates[c]["mean"],
                              "objective": spec.objective, "flown_now": flown})
        procedure = Search(spec.rule, plan.order, cap, preflown)
        while (request := procedure.request()) is not None:
            wanted = plan.flights(request)
            fly(wanted)
            procedure.record([outcome_of[run_id] == "completed" for run_id, _ in wanted])
            if progress is not None:
                progress(_event(plan, procedure, request, flown))
    except BaseException:
        session.close()
        raise
    phases["runs"] = time.perf_counter() - t_runs
    session.close(wait=False)
    try:
        t0 = time.perf_counter()
        decision = procedure.decision()
        if writer is not None:
            writer.compact()
        results = join_results(plan.table(outcome_of), _read_parts(out_dir))
        write_results(out_dir, results)
        phases["gather"] = time.perf_counter() - t0
        summary = None
        if report:
            from uasim.sweep.search_report import write_search_report

            t0 = time.perf_counter()
            summary = write_search_report(plan, decision, results, out_dir, max_runs=cap)
            phases["report"] = time.perf_counter() - t0
    finally:
        session.join()
    return SearchOutcome(out_dir=out_dir, plan=plan, decision=decision, recorded=len(outcome_of), flown_now=flown,
                         workers=session.n_workers, wall_s=time.perf_counter() - t_start, results=results,
                         summary=summary, phases_s=phases)


def _mean_of(values: list[float]) -> dict[str, float]:
    """Mean and count of the finite ``values`` (mean NaN without any)."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    return {"mean": float(x.mean()) if x.size else math.nan, "n": int(x.size)}


def _event(plan: SearchPlan, procedure: Search, request: Request, flown: int) -> dict[str, Any]:
    if request.stage == "confirm":
        c = procedure.confirmation
        runs, successes, status = c.runs, c.successes, "confirmed" if c.meets_target else "not confirmed"
    else:
        state = procedure.candidates[procedure.rank_of(request.candidate)]
        runs, successes, status = state.runs, state.successes, state.status
    return {"stage": request.stage, "candidate": request.candidate, "rank": procedure.rank_of(request.candidate),
            "label": plan.label(request.candidate), "runs": runs, "successes": successes, "status": status,
            "search_runs": procedure.spent, "flown_now": flown}
