"""The steady quasi-2D equations on a mesh, as an engine problem.

    div(F(zeta) grad zeta) = Phi(zeta; P)   in the domain, no-flux walls,
    mean(1/zeta) = f,                        P one unknown number (uniform pressure),

with F and Phi the closures of `forms.closures` (the same code as the 0D path, here applied to
UFL expressions). The unknowns are a Lagrange field and the scalar ln P.

The field. The default unknown is u = ln(zeta - 1): eps = zeta - 1 = exp(u) is then exact and
positive at every quadrature point down to eps = 1e-300 (a cluster 40 diameters wide reaches
1e-26 at its centre, where 1 + eps == 1), Newton steps in u are relative steps in eps, and every
closure takes eps directly. zeta itself (`unknown="zeta"`) is offered only as a second
formulation for checking that stability results do not depend on the unknown; it loses eps to
round-off near close packing.

Row scaling. Inside a cluster both F grad(zeta) and Phi scale like eps^(1/2), so unscaled
cluster rows are ~1e-13 beside O(1) gas rows. The equation is tested with w v,
w = sqrt((1 + eps)/eps) (Petrov-Galerkin: the weak form of w [div(F grad zeta) - Phi] = 0),
which makes every row O(1) and leaves the continuous problem and its steady states unchanged.

Stability. The time-dependent heat balance at uniform pressure reads
    m(zeta) d(zeta)/dt = div(F grad zeta) - Phi,   m = n dT/dzeta|_P > 0
(the horizontal temperature's inertia at fixed P), with the mass constraint holding at all
times. Linearised, with the residual R = int F grad zeta . grad(w v) + Phi w v:
    -R'(x) y = lambda M y  on  G'(x) y = 0,   M = int w m (dzeta/du) du v,
so lambda > 0 is growth (unstable). `mass="thermal"` is that M; `mass="l2"` is the plain L2
mass of the unknown, which changes the rates but not where or how many eigenvalues cross zero.
On a homogeneous state the thermal rates are the dispersion relation
    lambda(k) = -(F k^2 + dPhi/dzeta|_P) / m,
k running over the Neumann wavenumbers of the domain (`Domain.neumann_modes`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import ufl
from dolfinx import fem
from petsc4py import PETSc

from bifurcation import _compat
from bifurcation.errors import InputError
from bifurcation.problem import BifurcationProblem
from forms import closures as cl
from forms.homogeneous import homogeneous_state
from forms.parameters import ModelParameters

__all__ = ["Domain", "SpatialModel", "spatial_model", "default_quadrature_degree", "dispersion", "marginal_k2",
           "finite_size_spinodal", "mode_wavenumber", "UNKNOWNS", "MASSES", "COMPILE_OPTIONS"]

UNKNOWNS = ("log", "zeta")
MASSES = ("thermal", "l2")
SHAPES = {1: ("interval",), 2: ("rectangle", "disk", "half-disk", "quarter-disk")}
# No errno from libm: sqrt becomes one instruction and exp, log pure calls. 3-8% off the kernels
# (the larger share for F), with the same numbers to the bit; -O3 and -march=native add nothing
# measurable. Nothing that changes rounding (-ffast-math, or the fused multiply-adds that
# -march=native brings): eps spans 1e-300 to 1e4.
COMPILE_OPTIONS = {"jit_options": {"cffi_extra_compile_args": ["-O2", "-fno-math-errno", "-g0"]}}
DISK_FRACTIONS = {"disk": 1, "half-disk": 2, "quarter-disk": 4}  # the part of the disk each shape holds


@dataclass(frozen=True)
class Domain:
    """The domain and its discretisation.

    dim 1: the interval [0, length]; dim 2: the rectangle [0, length] x [0, width], the disk
    of diameter `length` centred at the origin, its half y >= 0 or its quarter x, y >= 0. `cells`
    cells along the length (the disks: cell size length/cells), Lagrange elements of `degree` 1 or 2.

    The half-disk, with no flux through its diameter too, holds exactly the disk's states that
    are symmetric about that diameter. On the whole disk a state that is not axisymmetric (a
    cluster at the wall) is one of a circle of rotated copies: its Jacobian has a zero
    eigenvalue all along its branch (the rotation), which leaves the corrector without a unique
    solution and the unstable count without a meaning. The mirror symmetry removes the rotation
    and keeps the modes cos(m theta), each now simple. The quarter-disk holds the states symmetric
    about two perpendicular diameters (m even): a round cluster in the centre, without the
    near-zero mode of its sliding along the half-disk's diameter (the walls hold it only through
    the gas's exponential tails).
    """

    dim: int = 1
    shape: str = "interval"
    length: float = 100.0
    width: float | None = None
    cells: int = 400
    degree: int = 1

    def __post_init__(self):
        if self.dim not in SHAPES:
            raise InputError(f"--dim {self.dim!r} is outside the allowed values: 1 or 2")
        if self.shape not in SHAPES[self.dim]:
            raise InputError(f"--domain {self.shape!r} is not allowed in {self.dim}D: {' or '.join(SHAPES[self.dim])}")
        for name, value in (("length", self.length), ("width", self.rect_width)):
            if not (math.isfinite(value) and 0 < value <= 1e7):
                raise InputError(f"--{name} {value!r} is outside the allowed range: 0 < {name} <= 1e7")
        if not 1 <= self.cells <= 10**7:
            raise InputError(f"--cells {self.cells!r} is outside the allowed range: 1 <= cells <= 1e7")
        if self.degree not in (1, 2):
            raise InputError(f"--degree {self.degree!r} is outside the allowed values: 1 or 2")

    @property
    def rect_width(self) -> float:
        """The rectangle's other side (default 0.6 length, so that its first modes are simple)."""
        return 0.6 * self.length if self.width is None else self.width

    @property
    def measure(self) -> float:
        if self.shape == "interval":
            return self.length
        if self.shape == "rectangle":
            return self.length * self.rect_width
        return math.pi * self.length**2 / (4 * DISK_FRACTIONS[self.shape])

    def estimated_unknowns(self) -> float:
        """The field's number of dofs, counted for the rectangle and the interval, estimated for the
        disks from their area (equilateral cells of side length/cells, as gmsh makes them)."""
        p = self.degree
        if self.shape == "interval":
            return float(self.cells * p + 1)
        if self.shape == "rectangle":
            nx, ny = self.cells, max(1, round(self.cells * self.rect_width / self.length))
            vertices = (nx + 1) * (ny + 1) + nx * ny  # crossed diagonals add a vertex per square
            edges = nx * (ny + 1) + (nx + 1) * ny + 4 * nx * ny
            return float(vertices + (edges if p == 2 else 0))
        h = self.length / self.cells
        triangles = self.measure / (math.sqrt(3) / 4 * h**2)
        return triangles / 2 * (4 if p == 2 else 1)  # a vertex per two triangles, three edges per vertex

    @property
    def nonzeros_per_row(self) -> float:
        """The average nonzeros of a Jacobian row (a dof's neighbours through the cells, itself included)."""
        return {(1, 1): 3.0, (1, 2): 4.0, (2, 1): 7.0, (2, 2): 19.0}[(self.dim, self.degree)]

    def build(self, comm):
        """The mesh, distributed over comm; a mesh whose run could not fit in memory is refused first."""
        from bifurcation.resources import check_memory

        size = {"interval": "length", "rectangle": "side"}.get(self.shape, "diameter")
        check_memory(f"--cells {self.cells} on a {self.shape} of {size} {self.length:g} (P{self.degree})",
                     self.estimated_unknowns(), self.nonzeros_per_row, comm,
                     "lower --cells, or run on more nodes")
        if self.shape == "interval":
            return _compat.interval_mesh(comm, self.cells, self.length)
        if self.shape == "rectangle":
            ny = max(1, round(self.cells * self.rect_width / self.length))
            return _compat.rectangle_mesh(comm, (self.length, self.rect_width), (self.cells, ny))
        return _disk(comm, self.length / 2, self.length / self.cells, self.degree, DISK_FRACTIONS[self.shape])

    def neumann_modes(self, count: int = 8) -> list[tuple[float, int, str]]:
        """The lowest nonzero Neumann wavenumbers (k, multiplicity, label), ascending in k."""
        modes = []
        if self.shape == "interval":
            modes = [(i * math.pi / self.length, 1, f"cos({i} pi x/L)") for i in range(1, count + 1)]
        elif self.shape == "rectangle":
            Lx, Ly = self.length, self.rect_width
            for i in range(count + 1):
                for j in range(count + 1):
                    if i or j:
                        modes.append((math.hypot(i * math.pi / Lx, j * math.pi / Ly), 1, f"({i}, {j})"))
        else:
            from scipy.special import jnp_zeros

            a = self.length / 2
            pair = 2 if self.shape == "disk" else 1  # the half- and quarter-disks keep cos(m theta) only
            step = 2 if self.shape == "quarter-disk" else 1  # and the quarter only even m
            for m in range(0, count + 1, step):
                for l, zero in enumerate(jnp_zeros(m, count) if m else jnp_zeros(0, count), start=1):
                    modes.append((zero / a, 1 if m == 0 else pair, f"m = {m}, l = {l}"))
        modes.sort()
        merged = []  # a square's (i, j) and (j, i) are one double eigenvalue
        for k, multiplicity, label in modes:
            if merged and abs(k - merged[-1][0]) <= 1e-12 * k:
                merged[-1] = (k, merged[-1][1] + multiplicity, merged[-1][2] + " & " + label)
            else:
                merged.append((k, multiplicity, label))
        return merged[:count]


def _disk(comm, radius: float, size: float, degree: int, fraction: int = 1):
    """A gmsh disk (fraction 1), its half y >= 0 (2) or its quarter x, y >= 0 (4), built on rank 0
    and distributed; curved (degree-2) cells for P2 fields, so that the boundary does not cap P2's
    convergence rate."""
    with _compat.gmsh_session() as gmsh:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("disk")
        if comm.rank == 0:
            disk = gmsh.model.occ.addDisk(0.0, 0.0, 0.0, radius, radius)
            if fraction > 1:
                keep = gmsh.model.occ.addRectangle(-2 * radius if fraction == 2 else 0.0, 0.0, 0.0,
                                                   4 * radius if fraction == 2 else 2 * radius, 2 * radius)
                (_, disk), = gmsh.model.occ.intersect([(2, disk)], [(2, keep)])[0]
            gmsh.model.occ.synchronize()
            gmsh.model.addPhysicalGroup(2, [disk], 1)
            gmsh.option.setNumber("Mesh.CharacteristicLengthMin", size)
            gmsh.option.setNumber("Mesh.CharacteristicLengthMax", size)
            gmsh.model.mesh.generate(2)
            gmsh.model.mesh.setOrder(degree)
        mesh = _compat.gmsh_model_to_mesh(gmsh.model, comm, 0, gdim=2)[0]
        gmsh.model.remove()
    return mesh


@dataclass
class SpatialModel:
    """The engine problem and what the granular layer needs beside it."""

    problem: BifurcationProblem
    domain: Domain
    params: ModelParameters
    unknown: str
    mass_kind: str

    @property
    def mesh(self):
        return self.problem.u.function_space.mesh

    def eps_values(self) -> np.ndarray:
        """zeta - 1 at this rank's owned dofs."""
        n = _compat.owned_size(self.problem.u.function_space)
        values = self.problem.u.x.array[:n]
        return np.exp(values) if self.unknown == "log" else values - 1.0

    def zeta_expression(self):
        """zeta as a UFL expression of the unknown (for output)."""
        u = self.problem.u
        return 1 + ufl.exp(u) if self.unknown == "log" else u

    def gather_field(self, vec) -> tuple[np.ndarray, np.ndarray, None]:
        """(dof coordinates (n, gdim), values) of a field Vec, gathered on rank 0 (empty elsewhere)."""
        V = self.problem.u.function_space
        n = _compat.owned_size(V)
        gdim = self.mesh.geometry.dim
        coordinates = V.tabulate_dof_coordinates()[:n, :gdim]
        values = vec.getArray(readonly=True)[:n].copy()
        comm = self.mesh.comm
        parts = comm.gather((coordinates, values), root=0)
        if comm.rank != 0:
            return np.zeros((0, gdim)), np.zeros(0), None
        return np.vstack([c for c, _ in parts]), np.concatenate([v for _, v in parts]), None

    def set_homogeneous(self, f: float, gamma: float | None = None) -> None:
        """Load the homogeneous state at (f, gamma) (P from the 0D solver)."""
        gamma = self.params.gamma if gamma is None else gamma
        state = homogeneous_state(self.params, f, gamma)
        eps = (1.0 - f) / f
        self.problem.u.x.array[:] = math.log(eps) if self.unknown == "log" else 1.0 + eps
        self.problem.set_scalars([math.log(float(state.p))])
        self.problem.set_parameter("f", f)
        self.problem.set_parameter("gamma", gamma)


def _coefficients(params: ModelParameters, mesh, gamma_c) -> cl.Coefficients:
    """The closures' constants as fem.Constants, so that one compiled form serves every value.

    Terms that are off (R = 0, no gradient flux) are left out of the form altogether."""
    constant = lambda value: fem.Constant(mesh, PETSc.ScalarType(value))
    gamma1, alpha, delta0 = constant(params.gamma1), constant(params.alpha), constant(params.delta0)
    energy = cl.bouncing_energy(gamma_c, gamma1, alpha)
    mu0 = params.gradient_flux_coefficient
    return cl.Coefficients(
        bbar=constant(params.bbar), c=constant(params.c), R=constant(params.R) if params.R else 0.0,
        sigma=constant(params.sigma), a1=constant(params.a1), mu0=constant(mu0) if mu0 else 0.0,
        delta=delta0 / gamma_c**2, sqrt_Eg=ufl.sqrt(energy))


def default_quadrature_degree(degree: int, geometry_degree: int = 1) -> int:
    """The rule of the spatial forms for Lagrange `degree` p on cells of `geometry_degree` g:
    2p + 2(g - 1), exact for a homogeneous state's mass (a curved triangle's Jacobian determinant
    adds degree 2(g - 1)) and, on straight cells, its Jacobian. Phase-separated states have no
    polynomial integrands; there the rule's share of the error in P is below 1% of the element's
    h^2p (tests/test_quadrature.py), with half the points of 2p + 2 on triangles."""
    return 2 * degree + 2 * (geometry_degree - 1)


def spatial_model(params: ModelParameters, domain: Domain, f: float, gamma: float | None = None, *,
                  unknown: str = "log", mass: str = "thermal", scaled_rows: bool = True,
                  quadrature_degree: int | None = None, comm=None) -> SpatialModel:
    """The spatial problem at (f, gamma), loaded with the homogeneous state there.

    Parameters `f` and `gamma`; scalar unknown `lnP` with the mass constraint
    mean(eps/(1 + eps))/(1 - f) - 1 = 0 (that is mean(1/zeta) = f, written relative to 1 - f so
    that it keeps its digits as f -> 1). Functionals: `p` (the pressure) and `filling`
    (mean(1/zeta)). Observables: eps_min, eps_max (over the dofs).

    `quadrature_degree` (default `default_quadrature_degree`) is the rule of every form.
    """
    if unknown not in UNKNOWNS:
        raise InputError(f"unknown must be one of {UNKNOWNS}, got {unknown!r}")
    if mass not in MASSES:
        raise InputError(f"mass must be one of {MASSES}, got {mass!r}")
    if quadrature_degree is not None and not (isinstance(quadrature_degree, int) and 1 <= quadrature_degree <= 30):
        raise InputError(f"quadrature_degree {quadrature_degree!r} is outside the allowed range: an integer, 1 to 30")
    if comm is None:
        from mpi4py import MPI

        comm = MPI.COMM_WORLD
    gamma = params.gamma if gamma is None else gamma
    mesh = domain.build(comm)
    V = _compat.function_space(mesh, ("Lagrange", domain.degree))
    field = fem.Function(V, name="u" if unknown == "log" else "zeta")
    v, trial = ufl.TestFunction(V), ufl.TrialFunction(V)
    constant = lambda value: fem.Constant(mesh, PETSc.ScalarType(value))
    f_c, gamma_c, lnP = constant(f), constant(gamma), constant(0.0)
    k = _coefficients(params, mesh, gamma_c)
    if quadrature_degree is None:
        quadrature_degree = default_quadrature_degree(domain.degree, _compat.geometry_degree(mesh))
    dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": quadrature_degree})
    area = constant(domain.measure)
    if unknown == "log":
        eps = ufl.exp(field)
        d_zeta = eps  # dzeta/du
        d_log_weight = -1 / (2 * (1 + eps))  # d ln(w)/du
    else:
        eps = field - 1
        d_zeta = 1.0
        d_log_weight = -1 / (2 * eps * (1 + eps))
    P = ufl.exp(lnP)
    grad_zeta = d_zeta * ufl.grad(field)
    if scaled_rows:
        # w = sqrt(1 + eps)/sqrt(eps) from the square roots the closures take anyway, and
        # grad(w v) = w (grad v + v dln(w)/du grad u) written out: UFL would expand grad(w) into
        # the derivative of every factor of w, and the Jacobian would differentiate that again.
        weight = ufl.sqrt(1 + eps) / ufl.sqrt(eps)
        grad_test = ufl.grad(v) + d_log_weight * v * ufl.grad(field)
    else:
        weight, grad_test = 1.0, ufl.grad(v)
    flux = cl.flux_coefficient(eps, P, k)
    residual = (flux * weight * ufl.inner(grad_zeta, grad_test) + cl.source(eps, P, k) * weight * v) * dx
    if mass == "thermal":
        inertia = cl.number_density(eps) * cl.temperature_slope(eps, P)
        mass_form = weight * inertia * d_zeta * trial * v * dx
    else:
        mass_form = trial * v * dx
    constraint = (eps / (1 + eps) / (1 - f_c) - 1) / area * dx
    functionals = {"p": P / area * dx, "filling": 1 / (1 + eps) / area * dx}
    problem = BifurcationProblem(residual, field, {"f": f_c, "gamma": gamma_c}, scalars={"lnP": lnP},
                                 constraints=[constraint], functionals=functionals, mass=mass_form,
                                 inner_product=trial * v / area * dx, compile_options=COMPILE_OPTIONS)
    model = SpatialModel(problem, domain, params, unknown, mass)
    problem.observables = lambda: _extremes(model)
    model.set_homogeneous(f, gamma)
    return model


def _extremes(model: SpatialModel) -> dict:
    eps = model.eps_values()
    comm = model.mesh.comm
    from mpi4py import MPI

    low = comm.allreduce(float(eps.min()) if eps.size else math.inf, op=MPI.MIN)
    high = comm.allreduce(float(eps.max()) if eps.size else -math.inf, op=MPI.MAX)
    return {"eps_min": low, "eps_max": high}


# -- the dispersion relation of homogeneous states (0D closures, no mesh) ----------------------
def _homogeneous_derivatives(params: ModelParameters, f, gamma):
    """(F, dPhi/dzeta at fixed P, m = n dT/dzeta) at the homogeneous states (complex step)."""
    gamma = params.gamma if gamma is None else gamma
    state = homogeneous_state(params, f, gamma)
    f = np.asarray(state.f, dtype=float)
    eps, P = (1.0 - f) / f, np.asarray(state.p, dtype=float)
    k = cl.Coefficients.from_parameters(params, np.asarray(state.gamma, dtype=float))
    h = cl.COMPLEX_STEP * eps
    phi_zeta = cl.source(eps + 1j * h, P, k).imag / h
    F = cl.flux_coefficient(eps, P, k)
    m = cl.number_density(eps) * cl.temperature_slope(eps, P)
    return F, phi_zeta, m


def marginal_k2(params: ModelParameters, f, gamma=None) -> np.ndarray:
    """k^2 at which the homogeneous state at (f, gamma) is marginal: -dPhi/dzeta / F (< 0 where stable to all k)."""
    F, phi_zeta, _ = _homogeneous_derivatives(params, f, gamma)
    return -phi_zeta / F


def dispersion(params: ModelParameters, f, k, gamma=None) -> np.ndarray:
    """Growth rate lambda(k) = -(F k^2 + dPhi/dzeta|_P)/m of the mode of wavenumber k (thermal mass)."""
    F, phi_zeta, m = _homogeneous_derivatives(params, f, gamma)
    return -(F * np.asarray(k) ** 2 + phi_zeta) / m


def finite_size_spinodal(params: ModelParameters, k: float, gamma=None, xtol: float = 1e-14) -> float:
    """The filling fraction beyond the bulk spinodal where the mode of wavenumber k turns unstable:
    F k^2 + dPhi/dzeta|_P = 0 on the homogeneous branch (the analytic first branch point of a
    domain whose lowest Neumann wavenumber is k). Raises InputError where there is none below f = 1."""
    from scipy.optimize import brentq

    from forms.homogeneous import spinodal

    gamma = params.gamma if gamma is None else gamma
    bulk = float(spinodal(params, gamma).f[0])
    if not np.isfinite(bulk):
        raise InputError(f"no spinodal at gamma = {gamma:g}: the homogeneous state is stable at every f")
    excess = lambda f: float(marginal_k2(params, f, gamma)) - k**2
    high = 1.0 - 1e-9
    if excess(high) < 0:
        raise InputError(f"the mode k = {k:g} stays stable up to f = {high}")
    return brentq(excess, bulk, high, xtol=xtol, rtol=4 * np.finfo(float).eps)


def mode_wavenumber(model: SpatialModel, mode_u) -> float:
    """k of a mode from its Rayleigh quotient, k^2 = int |grad v|^2 / int v^2 (v the field part, a Vec)."""
    problem = model.problem
    cache = problem._cache
    if "rayleigh" not in cache:
        V = problem.u.function_space
        v = fem.Function(V)
        dx = ufl.dx(domain=V.mesh, metadata={"quadrature_degree": 2 * model.domain.degree})
        cache["rayleigh"] = (v, _compat.compile_form(ufl.inner(ufl.grad(v), ufl.grad(v)) * dx),
                             _compat.compile_form(v * v * dx))
    v, stiffness, mass = cache["rayleigh"]
    mode_u.copy(_compat.petsc_vector(v))
    _compat.scatter_forward(v)
    comm = model.mesh.comm
    top, bottom = (comm.allreduce(_compat.assemble_scalar(form)) for form in (stiffness, mass))
    return math.sqrt(max(top, 0.0) / bottom)
