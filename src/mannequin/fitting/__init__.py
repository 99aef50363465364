"""A customer's body scan to the body model: registration of the scan, the parametric fit and
its refinement, and the trust judged on the imitated region (:mod:`.scan`); a whole-body mesh
as a scanner exports it, for tests and benchmarks (:mod:`.fullbody`). An application of
geometry, physics and registration, below the CLI.
"""
