"""Fields along a branch, written as XDMF time series that ParaView opens directly.

One file per series. The "time" of each record is what the caller chooses and must increase
along the file: the continued parameter's value where it increases along the branch, so that
ParaView's time slider reads it; the arclength where the parameter turns (at a fold) or falls.
The file says which in an `<Information Name="time" Value="...">` element of its domain, and
named numbers (the parameter itself) can be written at every record as constant fields beside
the others. Fields are interpolated into Lagrange functions of the mesh's own geometric degree,
the only ones that XDMF stores nodally; the writes are collective and parallel (every rank writes
its part through HDF5).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Sequence

import ufl
from dolfinx import fem

from bifurcation import _compat

__all__ = ["FieldSeries"]


class FieldSeries:
    """expressions (name -> UFL expression of the problem's unknowns) written at every `write(t)`.

    time: what t is (written into the file); constants: names of numbers given at every write,
    each stored as a field of that constant value."""

    def __init__(self, path: Path | str, mesh, expressions: Mapping[str, ufl.core.expr.Expr] | None = None,
                 time: str = "index", constants: Sequence[str] = ()):
        self.path = Path(path)
        if mesh.comm.rank == 0:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        mesh.comm.barrier()
        self.space = _compat.function_space(mesh, ("Lagrange", _compat.geometry_degree(mesh)))
        self.outputs = {}
        for name, expression in (expressions or {}).items():
            self.outputs[name] = (fem.Function(self.space, name=name), _compat.expression(expression, self.space))
        self.constants = {name: fem.Function(self.space, name=name) for name in constants}
        self.time = time
        self.last = -math.inf
        self.file = _compat.xdmf_file(mesh.comm, self.path, "w")
        self.file.write_mesh(mesh)
        self.file.write_information("time", time)

    def write(self, t: float, values: Mapping[str, float] | None = None) -> None:
        """The expressions at time t, and each of `values` (one per name in `constants`) as a constant field."""
        if not t > self.last:
            raise ValueError(f"{self.path}: {self.time} {t!r} after {self.last!r}; XDMF times must increase")
        values = values or {}
        if set(values) != set(self.constants):
            raise ValueError(f"{self.path}: values for {sorted(self.constants)} expected, got {sorted(values)}")
        self.last = t
        for function, expression in self.outputs.values():
            function.interpolate(expression)
            self.file.write_function(function, t)
        for name, value in values.items():
            function = self.constants[name]
            function.x.array[:] = value
            self.file.write_function(function, t)

    def write_function(self, source: fem.Function, name: str, t: float) -> None:
        """Write a Function of any Lagrange space on the mesh (e.g. an eigenvector) under `name`,
        a series of its own (its t need not follow those of `write`)."""
        function = fem.Function(self.space, name=name)
        function.interpolate(source)
        self.file.write_function(function, t)

    def close(self) -> None:
        self.file.close()
