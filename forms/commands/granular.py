"""The granular model's subcommands for the `granular-bif` command line."""
from __future__ import annotations

import argparse
import logging

import numpy as np

from bifurcation.cli import Command, Report, count, number
from bifurcation.errors import InputError
from forms.parameters import ALLOWED_RANGES, PRESETS, ModelParameters, ParameterError, preset

__all__ = ["COMMANDS", "add_model_options", "model_from_args"]

log = logging.getLogger(__name__)

_MODEL_OPTIONS = {
    "gamma": "plate acceleration Gamma",
    "gamma1": "detachment threshold Gamma_1",
    "bbar": "plate dissipation bbar",
    "delta0": "T_v exponent prefactor, delta = delta0/Gamma^2",
    "R": "inelastic collision loss R (0: elastic)",
    "c": "collision transfer constant c",
    "a1": "conductivity constant a1",
    "sigma": "conductivity prefactor sigma",
    "mu0": "density-gradient flux prefactor (with --gradient-flux)",
}


def _preset_values(name: str) -> str:
    """The presets' values of a model constant, for --help: '0.9 in every preset', 'fig1 0.4335, ...'."""
    values = {key: getattr(params, name) for key, params in sorted(PRESETS.items())}
    if len(set(values.values())) == 1:
        return f"{next(iter(values.values()))!r} in every preset"
    return ", ".join(f"{key} {value!r}" for key, value in values.items())


def add_model_options(parser: argparse.ArgumentParser, gamma: bool = True) -> None:
    """The model options; gamma=False for commands that span every Gamma themselves."""
    group = parser.add_argument_group("model (defaults from the preset)")
    group.add_argument("--preset", choices=sorted(PRESETS), default="fig3", help="parameter set (default fig3)")
    for name, help in _MODEL_OPTIONS.items():
        if name == "gamma" and not gamma:
            continue
        allowed = ALLOWED_RANGES[name]
        default = ("0.5 (1 - r^2), r = 1 - R/sqrt(pi/2)" if name == "mu0"
                   else f"the preset's: {_preset_values(name)}")
        group.add_argument(f"--{name}", type=number(allowed), metavar="X", help=f"{help}; {allowed} (default {default})")
    group.add_argument("--gradient-flux", action="store_true", default=None,
                       help="add the density-gradient heat flux (default off in every preset)")


def _option_error(error: ParameterError) -> InputError:
    return InputError(error.for_option(f"--{error.name.replace('_', '-')}"))


def model_from_args(args: argparse.Namespace) -> ModelParameters:
    """The preset with the command line's overrides, validated; bad values name their option,
    and a value the user did not type is said to be the preset's."""
    overrides = {name: getattr(args, name, None) for name in _MODEL_OPTIONS}
    if args.mu0 is not None and not args.gradient_flux:
        raise InputError("--mu0 has no effect without --gradient-flux")
    base = PRESETS[args.preset]
    if not hasattr(args, "gamma") and args.gamma1 is not None and not base.gamma > args.gamma1:
        # The command spans every Gamma > Gamma_1 and takes no --gamma: the model's own Gamma
        # only has to be valid; it does not enter the result.
        overrides["gamma"] = 2 * args.gamma1 + 1
    try:
        return preset(args.preset, gradient_flux=args.gradient_flux, **overrides)
    except ParameterError as error:
        if error.name == "gamma" and overrides["gamma"] is None:
            raise InputError(f"--gamma1 {args.gamma1!r} must be below gamma = {base.gamma!r} (the preset "
                             f"{args.preset}'s value; set --gamma too)") from None
        raise _option_error(error) from None


def _homogeneous_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--f", type=number(ALLOWED_RANGES["f"]), default=0.5, metavar="F",
                        help=f"filling fraction <n>/n_c, {ALLOWED_RANGES['f']} (default 0.5)")
    add_model_options(parser)


def _homogeneous(args: argparse.Namespace) -> Report:
    from forms.homogeneous import homogeneous_state, pressure_slope

    params = model_from_args(args)
    try:
        state = homogeneous_state(params, args.f)
    except ParameterError as error:
        raise _option_error(error) from None
    slope = pressure_slope(params, args.f)
    values = {key: float(getattr(state, key)) for key in ("f", "gamma", "p", "T_h", "E_v", "T_v", "residual")}
    data = {
        **values,
        "zeta": 1.0 / args.f,
        "dp_df": float(slope),
        "T_v_over_T_h": values["T_v"] / values["T_h"],
        "residual_eq4": float(state.residual_vertical),
        "residual_eq5": float(state.residual_horizontal),
        "preset": args.preset,
        "params": params.as_dict(),
    }
    compressibility = "negative compressibility: the uniform gas is unstable" if slope < 0 else "positive compressibility"
    summary = "\n".join([
        f"homogeneous state at f = {args.f!r}, Gamma = {params.gamma!r} (preset {args.preset})",
        f"  pressure p         = {values['p']:.12g}",
        f"  T_h, E_v, T_v      = {values['T_h']:.12g}, {values['E_v']:.12g}, {values['T_v']:.12g}",
        f"  dp/df              = {slope:.6g} ({compressibility})",
        f"  residual Eqs.(4-5) = {values['residual']:.2e} (relative)",
    ])
    return Report(summary, data)


def _float_or_none(value) -> float | None:
    value = float(value)
    return value if value == value else None


def _spinodal(args: argparse.Namespace) -> Report:
    from forms.homogeneous import spinodal

    params = model_from_args(args)
    result = spinodal(params, params.gamma)
    f, p, eps = (_float_or_none(getattr(result, key)[0]) for key in ("f", "p", "eps"))
    data = {"gamma": params.gamma, "f": f, "p": p, "eps": eps, "preset": args.preset, "params": params.as_dict()}
    if f is None:
        summary = f"no spinodal at Gamma = {params.gamma!r}: p_hom(f) rises all the way to close packing"
    else:
        summary = "\n".join([
            f"bulk spinodal (dp/df = 0) at Gamma = {params.gamma!r} (preset {args.preset})",
            f"  f = {f:.15g}  (zeta - 1 = {eps:.6e})",
            f"  p = {p:.12g}; the homogeneous gas is unstable for f beyond it",
        ])
    return Report(summary, data)


def _binodal(args: argparse.Namespace) -> Report:
    from forms.area_rule import binodal

    params = model_from_args(args)
    result = binodal(params, params.gamma)
    values = {key: _float_or_none(getattr(result, key)[0])
              for key in ("P", "f_gas", "f_dense", "eps_gas", "area_residual", "error")}
    data = {"gamma": params.gamma, **values, "newton_iterations": result.iterations,
            "preset": args.preset, "params": params.as_dict()}
    if values["P"] is None:
        summary = f"no coexistence at Gamma = {params.gamma!r} (at or above the critical point)"
    else:
        summary = "\n".join([
            f"coexistence (area rule, Eq. 8) at Gamma = {params.gamma!r} (preset {args.preset})",
            f"  pressure P*  = {values['P']:.12g}",
            f"  gas f_gas    = {values['f_gas']:.15g}  (zeta_g - 1 = {values['eps_gas']:.6e}); dense f = 1",
            f"  |W| / int|F Phi| = {values['area_residual']:.1e}, estimated relative error {values['error']:.1e}",
        ])
    return Report(summary, data)


def _phase_diagram_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--gamma-max", type=number("gamma-max > gamma1"), metavar="G",
                        help="top of the Gamma range (default: the critical point)")
    parser.add_argument("--points", type=count(3), default=100, metavar="N", help="Gamma values per curve (default 100)")
    add_model_options(parser, gamma=False)


def _phase_diagram(args: argparse.Namespace) -> Report:
    from forms.phase_diagram import VARIANTS, phase_diagram
    from forms.plots.phase_diagram import figure

    params = model_from_args(args)
    if args.gamma_max is not None and args.gamma_max <= params.gamma1:
        raise InputError(f"--gamma-max {args.gamma_max!r} is outside the allowed range: gamma-max > gamma1 = {params.gamma1!r}")
    log.info("phase diagram: spinodal, binodal and %d variants at %d values of Gamma", len(VARIANTS), args.points)
    diagram = phase_diagram(params, gamma_max=args.gamma_max, points=args.points)
    data = {**diagram.as_dict(), "preset": args.preset}
    crit = diagram.critical
    if diagram.f_c is None:
        summary = "\n".join([
            f"phase diagram (preset {args.preset}): no coexistence at any Gamma > Gamma_1 = {params.gamma1!r}",
            f"  p_hom(f) rises up to close packing wherever delta0/Gamma^2 <= 1 (sqrt(delta0) = {crit.gamma_formula:.6g})"
            if not np.isfinite(crit.gamma) else f"  critical point Gamma_c = {crit.gamma:.12g} lies within the sampled range's margin",
        ])
    else:
        errors = [diagram.binodal.error.max(), *(curve.error.max() for _, curve in diagram.variants.values())]
        summary = "\n".join([
            f"phase diagram (preset {args.preset}, {args.points} values of Gamma per curve)",
            f"  Gamma_1 = {params.gamma1!r}: below it the particles do not leave the plate",
            f"  critical point: Gamma_c = {crit.gamma:.12g}, f = 1, p_c = {crit.p:.10g}"
            f"  (formulas: {crit.gamma_formula:.12g}, {crit.p_formula:.10g})",
            f"  lowest coexisting f: f_c = {diagram.f_c:.10g} (at Gamma = {diagram.binodal.gamma[0]:.7g})",
            f"  largest estimated binodal error: {float(np.nanmax(errors)):.1e}",
        ])

    def writer(kind):
        return lambda path: figure(data).savefig(path, format=kind, dpi=150)

    return Report(summary, data, figures={"phase-diagram.png": writer("png"), "phase-diagram.pdf": writer("pdf")})


# The 0D commands solve with numpy alone: no PETSc options apply to them.
NUMPY_ONLY = "it solves a 0D problem with numpy"
COMMANDS = [
    Command("homogeneous", "uniform steady state at one (f, Gamma)", _homogeneous_arguments, _homogeneous,
            no_petsc=NUMPY_ONLY),
    Command("spinodal", "bulk spinodal dp_hom/df = 0 at one Gamma", add_model_options, _spinodal, no_petsc=NUMPY_ONLY),
    Command("binodal", "coexistence of cluster and gas by the area rule at one Gamma", add_model_options, _binodal,
            no_petsc=NUMPY_ONLY),
    Command("phase-diagram", "binodals, spinodal and critical point in the (f, Gamma) plane (paper Fig. 3)",
            _phase_diagram_arguments, _phase_diagram, files=("phase-diagram.png", "phase-diagram.pdf"),
            no_petsc=NUMPY_ONLY),
]
