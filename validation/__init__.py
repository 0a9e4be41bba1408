"""Validation suite: what accuracy costs in time (and in counted work), measured against
converged references.

Modules: ``metrics`` (errors against a reference), ``images`` (EXR/PNG, grids), ``pareto``
(error-vs-cost fronts), ``timing`` (medians and their intervals), ``refcache`` (references
cached by scene hash, half-sample noise estimate), ``methods`` (adapters: a method = a session
whose ``frame(**knobs)`` gives (image, ms), and for realtime methods ``work(**knobs)`` the
frame's counted work), ``knobs`` (the knobs a suite may sweep, a setting with its defaults
filled in), ``cases`` (scenes and views of a suite, suite files checked), ``sweep`` (knob
sweeps, timing, scoring), ``store`` (each finished case in OUT/cases/CASE/, ``--resume``),
``progress`` (the run as it goes: report after every case, progress lines), ``hardcases``
(robustness suite), ``summary``, ``figures``, ``document``, ``report`` (report.md/html,
results.json), ``compare`` (``--compare``) and ``cli`` (``shellnoise validate``).
See docs/VALIDATION.md.
"""
