"""Pure perception algorithms on numpy arrays (no pydrake).

Feature tracking helpers, the six rigid-body segmentation predictors, J-Linkage,
the normalized 8-point algorithm, min-cut clustering, structure from motion,
point-cloud registration, joint fitting and the evidence types that flow on the
diagram's abstract ports.
"""
