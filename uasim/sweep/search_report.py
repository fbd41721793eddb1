"""The design search's report: ``search.md``, ``search.json``, ``sequential.png`` and ``candidates.png``.

For every candidate, in objective order: its flights and successes, the outcome counts, a Wilson
interval and a one-sided Clopper-Pearson lower bound at the search's confidence (descriptive: after a
sequential test stopped, the decision comes from the test, not from these), the final log likelihood
ratio and why the candidate was certified, rejected, left undecided or not tested. Then the winner's
confirmation on fresh replicates, and the flights the search spent against the fixed-sample design
with the same guarantees (:func:`uasim.sweep.sequential.fixed_n`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from uasim.errors import InputError
from uasim.fileio import atomic_path
from uasim.sweep.report import OUTCOMES, _DPI, _json_ready, _pct, _pct_ci, _save, _table
from uasim.sweep.sequential import (SearchDecision, clopper_pearson_lower, clopper_pearson_upper, fixed_n,
                                    wilson_interval)

__all__ = ["search_summary", "write_search_report"]

IMAGES = ("sequential.png", "candidates.png")
_UNITS = {"sensor_mass_kg": "kg", "sensor_power_w": "W", "total_mass_kg": "kg", "energy_per_km_j": "J/km"}
_WORDS = {"sensor_mass_kg": "sensor mass", "sensor_power_w": "sensor power", "total_mass_kg": "take-off mass",
          "energy_per_km_j": "mean energy per km"}
_STATUS_COLOURS = {"certified": "C2", "rejected": "C3", "undecided": "C1", "untested": "0.6"}


def _interval_stats(successes: int, runs: int, confidence: float) -> dict[str, Any]:
    """Rate, Wilson interval and one-sided Clopper-Pearson bounds at ``confidence`` (None without runs)."""
    if runs <= 0:
        return {"rate": None, "wilson": None, "clopper_pearson_lower": None, "clopper_pearson_upper": None}
    return {"rate": successes / runs, "wilson": list(wilson_interval(successes, runs, confidence)),
            "clopper_pearson_lower": clopper_pearson_lower(successes, runs, confidence),
            "clopper_pearson_upper": clopper_pearson_upper(successes, runs, confidence)}


def _why(c, rule, decision: SearchDecision, winner_rank: int | None, max_runs: int) -> str:
    llr = c.history[-1][2] if c.history else 0.0
    if c.status == "certified":
        return (f"log LR {llr:.2f} >= {rule.upper:.2f} = log(1/alpha_each) after {c.runs} flights: "
                f"p > {rule.target:g} at confidence {rule.confidence:g} (shared by {rule.candidates} candidates)")
    if c.status == "rejected":
        return f"log LR {llr:.2f} <= {rule.lower:.2f} = log(beta) after {c.runs} flights"
    if c.status == "undecided":
        return (f"the flight budget (max_runs = {max_runs}) ran out with log LR {llr:.2f}, between "
                f"{rule.lower:.2f} and {rule.upper:.2f}")
    if winner_rank is not None and c.rank > winner_rank:
        return "not needed: a candidate earlier in the objective order was certified"
    return f"not reached: the flight budget (max_runs = {max_runs}) ran out first"


def search_summary(plan, decision: SearchDecision, results, *, max_runs: int) -> dict[str, Any]:
    """Everything ``search.json`` holds (plain JSON data); ``results`` is the search folder's table."""
    spec, rule = plan.spec, plan.spec.rule
    conf = rule.confidence
    winner_rank = None if decision.winner is None else plan.order.index(decision.winner)
    search_rows = results[results["stage"] == "search"]
    candidates = []
    for c in decision.candidates:
        used = search_rows[(search_rows["candidate"] == c.candidate) & (search_rows["replicate"] < c.runs)]
        counts = {o: int((used["outcome"] == o).sum()) for o in OUTCOMES if (used["outcome"] == o).any()}
        entry = {"rank": c.rank, "candidate": c.candidate, "label": plan.label(c.candidate),
                 "factors": _json_ready(plan.points[c.candidate]), **plan.known[c.candidate],
                 "objective": plan.objective_value(c.candidate),
                 "objective_flights": None if plan.estimates is None else plan.estimates[c.candidate]["n"],
                 "status": c.status,
                 "runs": c.runs, "successes": c.successes, "errors": counts.get("error", 0), "outcomes": counts,
                 **_interval_stats(c.successes, c.runs, conf),
                 "llr": c.history[-1][2] if c.history else None,
                 "why": _why(c, rule, decision, winner_rank, max_runs),
                 "history": [{"runs": n, "successes": s, "llr": llr, **_interval_stats(s, n, conf)}
                             for n, s, llr in c.history]}
        candidates.append(entry)
    try:
        n_fixed = fixed_n(rule)
    except InputError:
        n_fixed = None
    confirm_runs = decision.confirmation.runs if decision.confirmation is not None else 0
    fixed_total = None if n_fixed is None else n_fixed * rule.candidates
    flights = {"search": decision.search_runs, "confirmation": confirm_runs, "total": decision.search_runs + confirm_runs,
               "fixed_n_per_candidate": n_fixed, "fixed_n_design": fixed_total,
               "search_vs_fixed": None if not fixed_total else decision.search_runs / fixed_total,
               "total_vs_fixed": None if not fixed_total else (decision.search_runs + confirm_runs) / fixed_total}
    winner = None
    if decision.winner is not None:
        winner = {"candidate": decision.winner, "label": plan.label(decision.winner), **plan.known[decision.winner],
                  "objective": plan.objective_value(decision.winner)}
    return _json_ready({
        "name": spec.name, "search_id": plan.search_id, "source": spec.source, "objective": spec.objective,
        "objective_estimated": plan.estimated,
        "rule": rule.to_dict(), "max_runs": max_runs, "status": decision.status, "statement": _statement(plan, decision),
        "winner": winner, "confirmation": None if decision.confirmation is None else decision.confirmation.to_dict(),
        "candidates": candidates, "flights": flights,
        "seeds": {"root_seed": spec.candidates.root_seed, "search_stream": 1, "confirm_stream": 2},
    })


def _statement(plan, decision: SearchDecision) -> str:
    rule = plan.spec.rule
    words = _WORDS[plan.spec.objective]
    if decision.status == "certified":
        least = (f"of least {words} (estimated from {rule.batch} flights of every candidate)" if plan.estimated
                 else f"of least {words}")
        text = (f"{plan.label(decision.winner)} is the candidate {least} certified to complete the mission "
                f"with probability above {rule.target:g} (confidence {rule.confidence:g}); every candidate before "
                "it in the objective order was rejected.")
        c = decision.confirmation
        if c is not None:
            text += (f" Confirmation on {c.runs} fresh forests: {c.successes}/{c.runs} completed, one-sided "
                     f"Clopper-Pearson lower bound {100 * c.lower:.1f}% "
                     f"({'above' if c.meets_target else 'not above'} the target).")
        return text
    if decision.status == "none-meets-target":
        return (f"No candidate meets the target: every one was rejected (a candidate with p >= {rule.p1:g} is "
                f"rejected with probability <= {rule.beta:g}).")
    return ("Undecided: the flight budget ran out before the search could certify a candidate or reject every "
            "one before it; resume with a larger --max-runs to go on.")


def _objective_text(value: float | None, unit: str) -> str:
    if value is None:
        return "n/a"
    return f"{value:.0f} {unit}" if unit == "J/km" else f"{value:.3g} {unit}"


def _md(s: Mapping[str, Any]) -> str:
    rule, fl = s["rule"], s["flights"]
    unit = _UNITS[s["objective"]]
    lines = [f"# Design search: {s['name']}", "", f"**{s['statement']}**", ""]
    lines += ["## Decision procedure", "",
              f"- Candidates ({rule['candidates']}) in order of {_WORDS[s['objective']]} (`{s['objective']}`"
              + (f", the mean over the first {rule['batch']} flights of every candidate: a ranking round whose flights "
                 "the tests count too; the order is an estimate, not certified" if s["objective_estimated"] else "")
              + "), ties broken by the other known quantities, then file order.",
              f"- Each candidate in turn: Wald's sequential probability ratio test of H0: p <= p0 = {rule['target']:g} "
              f"against H1: p >= p1 = {rule['p1']:g}, on batches of {rule['batch']} flights of the common "
              "replicates (replicate r flies the same forest and noise at every candidate).",
              f"- After n flights with s completed: log LR = s log(p1/p0) + (n - s) log((1-p1)/(1-p0)). "
              f"Certified when log LR >= log(1/alpha_each) = {rule['llr_certify']:.3f}, rejected when "
              f"log LR <= log(beta) = {rule['llr_reject']:.3f}, with alpha_each = (1 - confidence)/K = "
              f"{rule['alpha']:.3g}/{rule['candidates']} = {rule['alpha_each']:.3g} (Bonferroni) and beta = {rule['beta']:g}.",
              "- The search stops at the first certified candidate, so a candidate wins only if every one before it "
              f"was rejected; at most {s['max_runs']} flights (`max_runs`), then undecided.",
              f"- Guarantees: the winner has p <= {rule['target']:g} with probability <= {rule['alpha']:.3g} "
              f"(Ville's inequality per test, Bonferroni over the candidates); a candidate with p >= {rule['p1']:g} "
              f"is rejected with probability <= {rule['beta']:g}.",
              f"- Confirmation: the winner flown {rule['confirm_replicates']} times on fresh forests and noise "
              "(seeds the search never uses), reported with the one-sided Clopper-Pearson lower bound and the "
              f"Wilson interval at {100 * rule['confidence']:g}%.", ""]
    lines += ["## Candidates", ""]
    rows = []
    for c in s["candidates"]:
        rate = _pct_ci(c["rate"], c["wilson"])
        rows.append([c["rank"] + 1, c["label"], _objective_text(c["objective"], unit), c["status"], c["runs"],
                     c["successes"], c["errors"], rate,
                     "n/a" if c["clopper_pearson_lower"] is None else _pct(c["clopper_pearson_lower"]),
                     "n/a" if c["llr"] is None else f"{c['llr']:.2f}", c["why"]])
    lines += _table(["#", "candidate", _WORDS[s["objective"]], "decision", "flights", "completed", "errors",
                     f"success [Wilson {100 * rule['confidence']:g}%]",
                     f"Clopper-Pearson {100 * rule['confidence']:g}% lower", "log LR", "why"], rows,
                    "rllrrrrrrrl")
    lines += ["", "(The intervals describe the flights each test used; after a test that stopped on its evidence "
              "they are not exact. The decision is the test's.)", ""]
    other = [c for c in s["candidates"] if c["outcomes"]]
    if other:
        lines += ["Outcomes of the flights each test used:", ""]
        lines += [f"- {c['label']}: " + ", ".join(f"{k} {v}" for k, v in c["outcomes"].items()) for c in other]
        lines.append("")
    if any(c["errors"] for c in s["candidates"]):
        lines += ["Flights that ended in an error (the simulator raised, or a worker died more than `max_retries` "
                  "times) count as failures, which can only make certification harder; see `error` in results.csv.",
                  ""]
    lines += ["## Confirmation", ""]
    cf = s["confirmation"]
    if cf is None:
        lines += ["No candidate was certified, so none was confirmed." if s["winner"] is None
                  else "confirm_replicates = 0: no confirmation flown.", ""]
    else:
        lines += [f"{s['winner']['label']} on {cf['runs']} fresh replicates: {cf['successes']}/{cf['runs']} completed, "
                  f"{_pct_ci(cf['rate'], cf['wilson'])} (Wilson {100 * rule['confidence']:g}%), one-sided "
                  f"Clopper-Pearson {100 * rule['confidence']:g}% lower bound {_pct(cf['clopper_pearson_lower'])}: "
                  f"{'above' if cf['meets_target'] else 'not above'} the target {_pct(rule['target'])}.", ""]
    lines += ["## Flights", ""]
    if fl["fixed_n_design"]:
        lines += [f"- Search: {fl['search']} flights; confirmation: {fl['confirmation']}; total {fl['total']}.",
                  f"- The fixed-sample design with the same guarantees flies every candidate {fl['fixed_n_per_candidate']} "
                  f"times ({fl['fixed_n_design']} flights): the smallest n at which a one-sided Clopper-Pearson test at "
                  f"level alpha_each certifies a candidate with p = p1 with probability >= 1 - beta.",
                  f"- Search / fixed design: {100 * fl['search_vs_fixed']:.1f}% "
                  f"(with the confirmation: {100 * fl['total_vs_fixed']:.1f}%).", ""]
    else:
        lines += [f"- Search: {fl['search']} flights; confirmation: {fl['confirmation']}; total {fl['total']}.", ""]
    lines += ["## Plots", "", "![each candidate's test](sequential.png)", "",
              "![success against the objective](candidates.png)", "",
              "`sequential.png`: each tested candidate's success rate after each batch with its one-sided "
              f"Clopper-Pearson {100 * rule['confidence']:g}% lower and upper bounds (pointwise: a rule that stopped when "
              "one of them crossed the target would certify too often, which is why the decision is the SPRT's), and the test's boundaries as success rates (at or above the upper line it is certified, at or below the lower "
              "one rejected; no line where that cannot happen yet). `candidates.png`: success rate (Wilson) against the objective, coloured by decision, with "
              "the winner's confirmation.", "",
              f"Seeds: root_seed {s['seeds']['root_seed']}; the search flies replicates of child 1 of "
              "SeedSequence(root_seed) (as a sweep with the same root_seed does), the confirmation those of child 2. "
              f"Search id {s['search_id']}.", ""]
    return "\n".join(lines)


def _plot_sequential(path: Path, s: Mapping[str, Any], rule) -> None:
    from matplotlib.ticker import PercentFormatter

    from uasim.plots import _pyplot

    plt = _pyplot()
    tested = [c for c in s["candidates"] if c["runs"] > 0]
    rows = max(1, len(tested))
    fig, axes = plt.subplots(rows, 1, figsize=(7.0, 1.2 + 2.2 * rows), dpi=_DPI, squeeze=False)
    for ax, c in zip(axes[:, 0], tested):
        h = c["history"]
        n = np.array([e["runs"] for e in h], dtype=float)
        rate = np.array([e["rate"] for e in h])
        lo = np.array([e["clopper_pearson_lower"] for e in h])
        hi = np.array([e["clopper_pearson_upper"] for e in h])
        grid = np.arange(1, int(max(n.max(), rule.batch)) + 1, dtype=float)
        certify, reject = rule.boundaries(grid)
        # As success rates, where the count is reachable (no line: that decision cannot happen yet).
        need = np.ceil(certify - 1e-9) / grid
        most = np.floor(reject + 1e-9) / grid
        ax.plot(grid, np.where(need <= 1.0, need, np.nan), color="C2", lw=1, label="certified at or above")
        ax.plot(grid, np.where(most >= 0.0, most, np.nan), color="C3", lw=1, label="rejected at or below")
        ax.errorbar(n, rate, yerr=np.vstack([rate - lo, hi - rate]), fmt="o-", color=_STATUS_COLOURS[c["status"]],
                    ms=4, capsize=2, lw=1,
                    label=f"success rate, one-sided Clopper-Pearson {100 * rule.confidence:g}% bounds (pointwise)")
        ax.axhline(rule.target, color="k", ls="--", lw=0.8, label=f"target {rule.target:g}")
        ax.axhline(rule.p1, color="k", ls=":", lw=0.8, label=f"p1 {rule.p1:g}")
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlim(0, grid[-1] * 1.02)
        ax.yaxis.set_major_formatter(PercentFormatter(1.0))
        ax.set_title(f"#{c['rank'] + 1} {c['label']}: {c['status']} after {c['runs']} flights "
                     f"({c['successes']} completed)", fontsize=9)
        ax.set_ylabel("success", fontsize=8)
        ax.grid(alpha=0.3)
    if not tested:
        axes[0, 0].text(0.5, 0.5, "no candidate flown", ha="center", va="center", transform=axes[0, 0].transAxes)
    else:
        axes[0, 0].legend(fontsize=7, loc="lower right", ncol=3)
    axes[-1, 0].set_xlabel("flights of the candidate")
    fig.suptitle(f"{s['name']}: the sequential test of each candidate", fontsize=10)
    _save(fig, path)


def _x(c: Mapping[str, Any]) -> float:
    """A candidate's objective as a plot coordinate (NaN where it has none)."""
    return np.nan if c["objective"] is None else float(c["objective"])


def _plot_candidates(path: Path, s: Mapping[str, Any], rule) -> None:
    from matplotlib.ticker import PercentFormatter

    from uasim.plots import _pyplot

    plt = _pyplot()
    objective = s["objective"]
    fig, ax = plt.subplots(figsize=(7.0, 4.5), dpi=_DPI)
    for status, colour in _STATUS_COLOURS.items():
        group = [c for c in s["candidates"] if c["status"] == status]
        flown = [c for c in group if c["runs"] > 0]
        if flown:
            r = np.array([c["rate"] for c in flown])
            err = np.array([[c["rate"] - c["wilson"][0] for c in flown], [c["wilson"][1] - c["rate"] for c in flown]])
            ax.errorbar([_x(c) for c in flown], r, yerr=err, fmt="o", color=colour, capsize=3, label=status)
        if len(flown) < len(group):
            ax.plot([_x(c) for c in group if c["runs"] == 0], np.zeros(len(group) - len(flown)), "x", color=colour,
                    label=f"{status} (not flown)")
    # Labels of candidates at the same place are stacked, so ties stay readable.
    seen: dict[tuple, int] = {}
    for c in s["candidates"]:
        where = (c["objective"], round(c["rate"] or 0.0, 3))
        k = seen[where] = seen.get(where, -1) + 1
        ax.annotate(c["label"], (_x(c), c["rate"] or 0.0), textcoords="offset points", xytext=(6, 4 - 9 * k), fontsize=7)
    cf = s["confirmation"]
    if cf is not None:
        values = [x for x in map(_x, s["candidates"]) if np.isfinite(x)]
        span = max(values) - min(values)
        x = _x(s["winner"]) + 0.015 * (span or abs(_x(s["winner"])) or 1.0)  # beside the search's point
        ax.errorbar([x], [cf["rate"]], yerr=[[cf["rate"] - cf["wilson"][0]], [cf["wilson"][1] - cf["rate"]]], fmt="D",
                    color="k", mfc="none", capsize=3, label=f"confirmation ({cf['runs']} fresh)")
    ax.axhline(rule.target, color="k", ls="--", lw=0.8, label=f"target {rule.target:g}")
    ax.set_ylim(-0.04, 1.04)
    ax.yaxis.set_major_formatter(PercentFormatter(1.0))
    ax.set_xlabel(f"{_WORDS[objective]} ({_UNITS[objective]})")
    ax.set_ylabel(f"success rate (Wilson {100 * rule.confidence:g}%)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    ax.set_title(f"{s['name']}: success against {_WORDS[objective]}", fontsize=10)
    _save(fig, path)


def write_search_report(plan, decision: SearchDecision, results, out_dir: str | Path, *, max_runs: int) -> dict[str, Any]:
    """Write search.md, search.json and the plots into ``out_dir``, each atomically; return the summary."""
    out = Path(out_dir)
    summary = search_summary(plan, decision, results, max_runs=max_runs)
    rule = plan.spec.rule
    _plot_sequential(out / IMAGES[0], summary, rule)
    _plot_candidates(out / IMAGES[1], summary, rule)
    with atomic_path(out / "search.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    with atomic_path(out / "search.md") as tmp:
        tmp.write_text(_md(summary), encoding="utf-8")
    return summary
