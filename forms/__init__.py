"""The granular monolayer model.

The modules here are the model and its analyses: parameters and presets (`parameters`), closures
in numpy and UFL (`closures`), homogeneous states and the spinodal (`homogeneous`), the area rule
(`area_rule`), the phase diagram (`phase_diagram`), the homogeneous state as an engine problem
(`homogeneous_branch`), the equations on a mesh (`spatial`), the phase-separated branches
(`phase_separated`), round clusters (`round_cluster`) and the spatial bifurcation analysis as a
library call (`branches`). The subpackages `commands` (the `granular-bif` subcommands) and
`plots` (figures) only call them.
"""
