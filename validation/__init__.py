"""Validation suite: what accuracy costs in time, measured against converged references.

Modules: ``metrics`` (errors against a reference), ``images`` (EXR/PNG, grids), ``pareto``
(error-vs-time fronts), ``refcache`` (references cached by scene hash, half-sample noise
estimate), ``methods`` (adapters: a method = callable(case, knobs) -> (image, ms)), ``cases``
(scenes and views of a suite), ``sweep`` (knob sweeps, timing), ``hardcases`` (robustness
suite), ``report`` (report.md/html, results.json, compare) and ``cli`` (``shellnoise validate``).
See docs/VALIDATION.md.
"""
