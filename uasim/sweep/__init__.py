"""Monte Carlo trade studies: sweep files, designs, a dask.distributed engine, and the report.

- :mod:`uasim.sweep.spec`: the sweep file (TOML), checked in full before any flight.
- :mod:`uasim.sweep.design`: design points (full factorial, Latin hypercube, Sobol) and per-run seeds
  (common random numbers: replicate r flies the same forest and noise at every design point).
- :mod:`uasim.sweep.engine`: runs the plan on a local or existing Dask cluster, resumable, fault
  tolerant; results as Parquet and CSV.
- :mod:`uasim.sweep.report`: success rates with Wilson intervals, paired tests, Pareto fronts, plots.
- :mod:`uasim.sweep.search`: the design search, the lightest candidate certified to meet a success
  target (:mod:`uasim.sweep.sequential`: its decision procedure; :mod:`uasim.sweep.search_report`).

Names are imported from their modules on first use, so importing the package loads neither Dask nor
pandas.
"""

from uasim._lazy import lazy_exports

_EXPORTS = {
    "SweepSpec": "uasim.sweep.spec",
    "Factor": "uasim.sweep.spec",
    "load_sweep": "uasim.sweep.spec",
    "sweep_from_mapping": "uasim.sweep.spec",
    "Plan": "uasim.sweep.design",
    "build_plan": "uasim.sweep.design",
    "run_sweep": "uasim.sweep.engine",
    "gather_results": "uasim.sweep.engine",
    "SweepOutcome": "uasim.sweep.engine",
    "summarise": "uasim.sweep.report",
    "write_report": "uasim.sweep.report",
    "SearchSpec": "uasim.sweep.search",
    "load_search": "uasim.sweep.search",
    "run_search": "uasim.sweep.search",
    "SearchRule": "uasim.sweep.sequential",
    "simulate_search": "uasim.sweep.sequential",
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
