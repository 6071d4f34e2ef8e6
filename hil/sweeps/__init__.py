"""Sweeps and tuning: `hil sweep SPEC.toml` (Monte Carlo campaigns over scenario and vehicle values) and
`hil tune SPEC.toml` (Optuna over a controller's gains), on a local process pool or a Ray cluster.

The pure core: ``spec`` (the spec file and its refusals), ``paths`` (dotted paths over the scenario and
vehicle tables), ``sampling`` (run k's values from (sweep seed, k) only), ``rows`` (metrics flattened, the
status of a run), ``stats`` (the report's numbers). The edges: ``variant`` (a run's files), ``runner`` (one
whole run -> one row, in a worker), ``ledger`` (SQLite, one commit per run), ``export`` (Parquet, CSV),
``backends`` (pool, Ray), ``report`` (report.md + PNGs), ``progress``, ``campaign`` (a sweep end to end),
``tune`` (Optuna), ``bench`` (the figures of `hil bench --only sweep,sweep-hil`). The example specs live
beside them (hil/sweeps/*.toml, their own scenarios in hil/sweeps/scenarios/); docs/sweeps.md has the
format and the example reports.
"""
