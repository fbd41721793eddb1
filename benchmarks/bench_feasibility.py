"""The feasibility reference against OMPL on the same forests (:mod:`uasim.flightsim.ompl_reference`).

For each of the first ``FORESTS`` forests of the default ``uasim fly`` mission (forest seed from run
seed k, 0.001 trees/m^2), our hybrid A* (:func:`uasim.flightsim.feasibility.check_feasibility`, as a
flight with ``--feasibility`` asks it) and OMPL's Dubins RRT (a witness chain leg by leg, states checked
against the scene's exact clearance) answer on the same scene with the same turn radius, collision
radius and margin. Rows:

- ``feasibility_vs_ompl_contradictions``: forests where OMPL found a witness and ours said ``false``
  (must be 0: a witness proves a path exists);
- ``feasibility_vs_ompl_agreement``: the share of forests where ours said ``true`` and OMPL found a
  witness too, of those where ours said ``true`` (OMPL can miss a path within its budget; it cannot
  prove there is none);
- ``feasibility_vs_ompl_length_ratio``: our path length / OMPL's simplified witness length, median over
  the forests both solved (ours is a resolution-optimal search, RRT is not optimal: expect <= 1);
- ``feasibility_s`` and ``feasibility_ompl_s``: the median wall time per forest of each.

Run alone for more forests, or denser ones: ``python benchmarks/bench_feasibility.py --forests 100
[--density 0.004] [--json OUT]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

FORESTS = 10


def compare(forests: int, *, first_seed: int = 0, density_per_m2: float | None = None, progress=None) -> list[dict]:
    """One row per forest: seed, our answer, OMPL's, lengths and times (the default forest, or the
    default at ``density_per_m2``)."""
    from uasim.flightsim.ompl_reference import ompl_witness
    from uasim.forestgen.forest import generate_forest
    from uasim.forestgen.usd import write_usd
    from uasim.pipeline import FlyConfig, _prepare_scene, feasibility_inputs
    from uasim.flightsim.feasibility import check_feasibility
    from uasim.scenes.loading import load_scene

    rows = []
    with tempfile.TemporaryDirectory(prefix="uasim-bench-feas-") as tmp:
        for seed in range(first_seed, first_seed + forests):
            config = FlyConfig(seed=seed, forest=None if density_per_m2 is None else {"density_per_m2": density_per_m2})
            path = Path(tmp) / f"forest-{seed}.usdc"
            write_usd(generate_forest(config.forest_config), path)
            scene = load_scene(path)
            mission, kwargs = feasibility_inputs(config)
            _prepare_scene(scene, mission, config.aircraft_config, [])
            ours = check_feasibility(scene, mission, **kwargs)
            feas = kwargs.pop("config")
            other = ompl_witness(scene, mission, margin_m=feas.margin_m, pad_m=feas.pad_m, seed=seed, **kwargs)
            rows.append({"seed": seed, "density_per_m2": density_per_m2, "ours": ours.feasible, "ompl": other.found, "ours_length_m": ours.path_length_m,
                         "ompl_length_m": other.path_length_m, "ours_s": ours.wall_s, "ompl_s": other.wall_s,
                         "ompl_legs_solved": other.legs_solved, "legs": other.legs, "ompl_checks": other.checks})
            if progress is not None:
                progress(rows[-1])
    return rows


def summarise(rows: list[dict]) -> list[dict]:
    n = len(rows)
    contradictions = sum(r["ompl"] and r["ours"] == "false" for r in rows)
    ours_true = [r for r in rows if r["ours"] == "true"]
    both = [r for r in ours_true if r["ompl"]]
    ratios = [r["ours_length_m"] / r["ompl_length_m"] for r in both]
    counts = {f"{a}/{'witness' if b else 'none'}": sum(r["ours"] == a and r["ompl"] == b for r in rows)
              for a in ("true", "false", "unknown") for b in (True, False)}
    note = f"default mission, forests of run seeds {rows[0]['seed']}..{rows[-1]['seed']}" if rows else ""
    if rows and rows[0].get("density_per_m2") is not None:
        note += f" at {rows[0]['density_per_m2']:g} trees/m^2"
    return [
        {"name": "feasibility_vs_ompl_contradictions", "value": contradictions, "unit": "forests", "target": "0",
         "note": f"OMPL witness found where ours said false, of {n}; {note}", "counts": counts},
        {"name": "feasibility_vs_ompl_agreement", "value": round(len(both) / len(ours_true), 3) if ours_true else None,
         "unit": "fraction", "note": f"{len(both)} of the {len(ours_true)} forests ours called feasible also "
                                     f"have an OMPL witness; {note}"},
        {"name": "feasibility_vs_ompl_length_ratio", "value": round(statistics.median(ratios), 3) if ratios else None,
         "unit": "x", "note": f"our path length / OMPL's simplified RRT witness, median of {len(ratios)}; "
                              f"min {min(ratios):.3f}, max {max(ratios):.3f}" if ratios else note},
        {"name": "feasibility_s", "value": round(statistics.median(r["ours_s"] for r in rows), 2), "unit": "s",
         "target": "< 5", "note": f"our reference per forest, median of {n}"},
        {"name": "feasibility_ompl_s", "value": round(statistics.median(r["ompl_s"] for r in rows), 2), "unit": "s",
         "note": f"OMPL's witness search per forest (Python validity callback), median of {n}"},
    ]


def run() -> list[dict]:
    import importlib.util

    if importlib.util.find_spec("ompl") is None:
        return [{"name": "feasibility_vs_ompl_contradictions", "value": None, "unit": "forests",
                 "note": "skipped: OMPL is not installed (pip install 'uasim[reference]')"}]
    return summarise(compare(FORESTS))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--forests", type=int, default=FORESTS)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--density", type=float, help="trees per m^2 [default: the default forest's 0.001]")
    parser.add_argument("--json", type=Path, help="also write every forest's row here")
    args = parser.parse_args(argv)
    rows = compare(args.forests, first_seed=args.first_seed, density_per_m2=args.density,
                   progress=lambda r: print(json.dumps(r), file=sys.stderr, flush=True))
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    for row in summarise(rows):
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
