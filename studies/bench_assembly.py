"""Benchmark: the cost of assembling the granular model's Jacobian J and residual F.

On a rectangle 150 x 90 (crossed diagonals, fig3, homogeneous state at f = 0.6) each assembly is
timed against the cheapest form of the same shape on the same mesh and quadrature rule: J
against a Poisson matrix, F against a load vector. Each figure is the median of several repeats,
with the spread (min and max) beside it. Times are CPU times of this process (serial): on a
machine shared with other work, wall time would measure the neighbours.

Where the time goes: every form is timed again compiled with empty kernels
(`tabulate_tensor_void`), which leaves the assembler's own work (dof maps, coefficient packing,
insertion); the difference is the kernel, given per quadrature point. The kernel's work per
point is counted in its generated C: calls of exp, pow (other than integer powers, which the
compiler multiplies out), sqrt, log and the divisions. The last
table prices one call of each per quadrature point, from load vectors whose integrand is
sixteen of them (divisions independent of each other, so their throughput, not their latency); with it, the calls alone of a kernel give a floor under F / load that no
arrangement of the arithmetic around them can pass.

The last lines time the rank-1 and rank-0 forms of a Newton iteration (F, the border columns
and rows, G and D) form by form against the one fused pass the engine makes of them
(`bifurcation.fused`), whose kernel evaluates the closures they share once.
"""
from __future__ import annotations

import argparse
import re
import statistics
import time

import ufl
from dolfinx import fem, jit

from bifurcation import _compat, io
from bifurcation.fused import FusedForms
from forms.parameters import preset
from forms.spatial import Domain, spatial_model

_CALLS = ("exp", "pow", "sqrt", "log")
_CALLS_PER_POINT = 16


def _timed(run, repeats: int) -> dict:
    run()  # warm: first touches of the matrix and vectors
    seconds = []
    for _ in range(repeats):
        started = time.process_time()
        run()
        seconds.append(time.process_time() - started)
    return {"median_ms": 1e3 * statistics.median(seconds), "min_ms": 1e3 * min(seconds), "max_ms": 1e3 * max(seconds)}


def _assembler(form, rank: int):
    if rank == 2:
        A = _compat.create_matrix(form)

        def run():
            A.zeroEntries()
            _compat.assemble.assemble_matrix(A, form, bcs=[])
            A.assemble()
        return run
    b = _compat.assemble.create_vector(form)

    def run():
        with b.localForm() as local:
            local.set(0.0)
        _compat.assemble.assemble_vector(b, form)
    return run


def kernel_counts(ufl_form, comm, options: dict) -> dict:
    """Operations per quadrature point in the generated kernel of `ufl_form`: calls by name, divisions."""
    _, module, _ = jit.ffcx_jit(comm, ufl_form, form_compiler_params=dict(options.get("form_compiler_options", {})),
                               jit_params=dict(options.get("jit_options", {})))
    source = open(module.__file__.split(".cpython")[0] + ".c").read()
    body = source[source.index("void tabulate_tensor_integral"):]
    body = body[body.index("for (int iq"):body.index("\n}\n")]
    counts = {name: len(re.findall(rf"\b{name}\(", body)) for name in _CALLS}
    # pow(x, 2) is a multiplication to the compiler: only the other pows are calls
    counts["pow"] -= sum(1 for start in (m.end() for m in re.finditer(r"\bpow\(", body))
                         if re.fullmatch(r"\s*\d+", _last_argument(body, start)))
    counts["div"] = len(re.findall(r"[^/]/[^/]", body))
    counts["values"] = len(re.findall(r"\bsv_\w+\[\d+\] =", body))
    return counts


def _last_argument(text: str, start: int) -> str:
    """The last argument of the call whose argument list opens just before `start`."""
    depth, comma = 0, start
    for i in range(start, len(text)):
        if text[i] == "(":
            depth += 1
        elif text[i] == ")":
            if depth == 0:
                return text[comma:i]
            depth -= 1
        elif text[i] == "," and depth == 0:
            comma = i + 1
    raise ValueError("unbalanced call")


def _timings(pairs, repeats: int, options: dict) -> dict:
    """Each ufl form timed as compiled and with empty kernels."""
    void = {**options, "form_compiler_options": {**options.get("form_compiler_options", {}), "tabulate_tensor_void": True}}
    out = {}
    for name, (form, rank) in pairs.items():
        full = _timed(_assembler(_compat.compile_form(form, options.get("form_compiler_options"),
                                                      options.get("jit_options")), rank), repeats)
        empty = _timed(_assembler(_compat.compile_form(form, void["form_compiler_options"],
                                                       options.get("jit_options")), rank), repeats)
        out[name] = {**full, "void_ms": empty["median_ms"]}
    return out


def assembly(degree: int, cells: int, repeats: int) -> dict:
    model = spatial_model(preset("fig3"), Domain(2, "rectangle", 150.0, 90.0, cells, degree), 0.6)
    problem = model.problem
    V = problem.u.function_space
    mesh = V.mesh
    dx = ufl.dx(domain=mesh, metadata=problem.residual.integrals()[0].metadata())
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    J = ufl.derivative(problem.residual, problem.u, u)
    pairs = {"J": (J, 2), "poisson": (ufl.inner(ufl.grad(u), ufl.grad(v)) * dx, 2),
             "F": (problem.residual, 1), "load": (v * dx, 1)}
    options = problem.compile_options
    times = _timings(pairs, repeats, options)
    cells_local = mesh.topology.index_map(mesh.topology.dim).size_local
    points = cells_local * len(_rule_weights(problem.residual, mesh))
    for row in times.values():
        row["kernel_ns_per_point"] = 1e6 * (row["median_ms"] - row["void_ms"]) / points
    counts = {name: kernel_counts(pairs[name][0], mesh.comm, options) for name in ("J", "F")}
    return {"degree": degree, "cells": cells, "dofs": problem.size(), "quadrature_points": points,
            "quadrature_degree": problem.residual.integrals()[0].metadata()["quadrature_degree"],
            "times": times, "counts": counts,
            "J_ratio": times["J"]["median_ms"] / times["poisson"]["median_ms"],
            "F_ratio": times["F"]["median_ms"] / times["load"]["median_ms"]}


def _rule_weights(form, mesh):
    import basix

    cell = basix.CellType.triangle if mesh.topology.dim == 2 else basix.CellType.interval
    return basix.make_quadrature(cell, form.integrals()[0].metadata()["quadrature_degree"])[1]


def call_prices(cells: int, repeats: int) -> dict:
    """ns per quadrature point of one exp, pow, sqrt, log or division, on the P1 rectangle's rule."""
    model = spatial_model(preset("fig3"), Domain(2, "rectangle", 150.0, 90.0, cells, 1), 0.6)
    problem = model.problem
    V = problem.u.function_space
    mesh = V.mesh
    dx = ufl.dx(domain=mesh, metadata=problem.residual.integrals()[0].metadata())
    w, v = problem.u, ufl.TestFunction(V)
    a = fem.Constant(mesh, 0.3)
    # CALLS_PER_POINT calls with distinct arguments, so that no two are one subexpression
    terms = {"exp": lambda i: ufl.exp(w + i), "pow": lambda i: (2 + w * w + i) ** a,
             "sqrt": lambda i: ufl.sqrt(2 + w * w + i), "log": lambda i: ufl.ln(2 + w * w + i),
             "div": lambda i: 1 / (2 + w * w + i), "none": lambda i: (2 + w * w + i)}
    forms = {name: (sum(term(i) for i in range(_CALLS_PER_POINT)) * v * dx, 1) for name, term in terms.items()}
    times = _timings(forms, repeats, problem.compile_options)
    points = mesh.topology.index_map(mesh.topology.dim).size_local * len(_rule_weights(problem.residual, mesh))
    # the fastest repeats: a difference of medians on a busy machine can come out negative
    base = times["none"]["min_ms"]
    return {name: 1e6 * (times[name]["min_ms"] - base) / (_CALLS_PER_POINT * points) for name in terms if name != "none"}


def fused_pass(degree: int, cells: int, repeats: int) -> dict:
    """A Newton iteration's rank-1 and rank-0 forms (F, the border columns and constraint rows,
    G and D), form by form against one fused pass (`bifurcation.fused`), in ms."""
    model = spatial_model(preset("fig3"), Domain(2, "rectangle", 150.0, 90.0, cells, degree), 0.6)
    problem = model.problem
    F_p, G_p = problem.parameter_forms("f")
    vectors = [form for form in (problem.F, *problem.F_s, F_p, *problem.G_u) if form is not None]
    scalars = [form for form in (*problem.G, *problem.G_s.ravel(), *G_p) if form is not None]
    runs = [_assembler(form, 1) for form in vectors]

    def one_by_one():
        for run in runs:
            run()
        for form in scalars:
            _compat.assemble_scalar(form)
    fused = FusedForms(problem, "f")
    return {"degree": degree, "dofs": problem.size(), "forms": len(vectors) + len(scalars),
            "one_by_one": _timed(one_by_one, repeats), "fused": _timed(fused.assemble, repeats)}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python3 -m studies.bench_assembly", description=__doc__.split("\n\n")[0])
    parser.add_argument("--cells", type=int, default=300, help="cells along the length (default 300: 108,481 P1 unknowns)")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    rows = [assembly(degree, cells, args.repeats) for degree, cells in ((1, args.cells), (2, args.cells // 2))]
    prices = call_prices(args.cells, args.repeats)
    passes = [fused_pass(degree, cells, args.repeats) for degree, cells in ((1, args.cells), (2, args.cells // 2))]
    if not io.is_root():
        return
    for row in rows:
        print(f"P{row['degree']}, {row['cells']} cells along the length, {row['dofs']} unknowns, quadrature degree "
              f"{row['quadrature_degree']} ({row['quadrature_points']} points)")
        for name, t in row["times"].items():
            print(f"  {name:8s} {t['median_ms']:8.1f} ms [{t['min_ms']:.1f}, {t['max_ms']:.1f}]  "
                  f"empty kernel {t['void_ms']:6.1f} ms  kernel {t['kernel_ns_per_point']:6.1f} ns/point")
        print(f"  J / poisson {row['J_ratio']:.2f}   F / load {row['F_ratio']:.2f}")
        for name, c in row["counts"].items():
            print(f"  {name} kernel per point: " + ", ".join(f"{k} {c[k]}" for k in (*_CALLS, "div", "values")))
    print("one call per quadrature point: " + ", ".join(f"{k} {ns:.1f} ns" for k, ns in prices.items()))
    for row in rows:
        for name, base in (("J", "poisson"), ("F", "load")):
            calls = sum(row["counts"][name][k] * prices[k] for k in (*_CALLS, "div"))
            floor = row["times"][base]["median_ms"] + 1e-6 * calls * row["quadrature_points"]
            print(f"P{row['degree']} {name}: its calls alone {calls:.0f} ns/point of its "
                  f"{row['times'][name]['kernel_ns_per_point']:.0f}; {name} >= {floor:.1f} ms, "
                  f"{name} / {base} >= {floor / row['times'][base]['median_ms']:.2f}")

    for row in passes:
        one, fused = row["one_by_one"]["median_ms"], row["fused"]["median_ms"]
        print(f"P{row['degree']} ({row['dofs']} unknowns): F, its borders and scalars ({row['forms']} forms) one by one "
              f"{one:.1f} ms, in one pass {fused:.1f} ms [{row['fused']['min_ms']:.1f}, {row['fused']['max_ms']:.1f}] "
              f"({one / fused:.2f}x)")


if __name__ == "__main__":
    main()
