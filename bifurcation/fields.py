"""Fields along a branch, written as XDMF time series that ParaView opens directly.

One file per series; the "time" of each record is its index along the branch (the JSON says
which parameter values they are). Fields are interpolated into Lagrange functions of the mesh's
own geometric degree, the only ones that XDMF stores nodally; the writes are collective and
parallel (every rank writes its part through HDF5).
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import ufl
from dolfinx import fem

from bifurcation import _compat

__all__ = ["FieldSeries"]


class FieldSeries:
    """expressions (name -> UFL expression of the problem's unknowns) written at every `write(t)`."""

    def __init__(self, path: Path | str, mesh, expressions: Mapping[str, ufl.core.expr.Expr] | None = None):
        self.path = Path(path)
        if mesh.comm.rank == 0:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        mesh.comm.barrier()
        self.space = _compat.function_space(mesh, ("Lagrange", _compat.geometry_degree(mesh)))
        self.outputs = {}
        for name, expression in (expressions or {}).items():
            self.outputs[name] = (fem.Function(self.space, name=name), _compat.expression(expression, self.space))
        self.file = _compat.xdmf_file(mesh.comm, self.path, "w")
        self.file.write_mesh(mesh)

    def write(self, t: float) -> None:
        for function, expression in self.outputs.values():
            function.interpolate(expression)
            self.file.write_function(function, t)

    def write_function(self, source: fem.Function, name: str, t: float) -> None:
        """Write a Function of any Lagrange space on the mesh (e.g. an eigenvector) under `name`."""
        function = fem.Function(self.space, name=name)
        function.interpolate(source)
        self.file.write_function(function, t)

    def close(self) -> None:
        self.file.close()
