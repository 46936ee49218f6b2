"""The granular monolayer model: parameters, closures, homogeneous states."""
