"""The granular model's subcommands for the `granular-bif` command line."""
from __future__ import annotations

import argparse

from bifurcation.cli import Command, Report, number
from bifurcation.errors import InputError
from forms.parameters import ALLOWED_RANGES, PRESETS, ModelParameters, ParameterError, preset

__all__ = ["COMMANDS", "add_model_options", "model_from_args"]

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


def add_model_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("model (defaults from the preset)")
    group.add_argument("--preset", choices=sorted(PRESETS), default="fig3", help="parameter set (default fig3)")
    for name, help in _MODEL_OPTIONS.items():
        allowed = ALLOWED_RANGES[name]
        group.add_argument(f"--{name}", type=number(allowed), metavar="X", help=f"{help}; {allowed}")
    group.add_argument("--gradient-flux", action="store_true", default=None, help="add the density-gradient heat flux")


def _option_error(error: ParameterError) -> InputError:
    return InputError(error.for_option(f"--{error.name.replace('_', '-')}"))


def model_from_args(args: argparse.Namespace) -> ModelParameters:
    """The preset with the command line's overrides, validated; bad values name their option."""
    overrides = {name: getattr(args, name) for name in _MODEL_OPTIONS}
    try:
        return preset(args.preset, gradient_flux=args.gradient_flux, **overrides)
    except ParameterError as error:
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
    slope = pressure_slope(params, args.f, state=state)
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
        f"homogeneous state at f = {args.f:g}, Gamma = {params.gamma:g} (preset {args.preset})",
        f"  pressure p         = {values['p']:.12g}",
        f"  T_h, E_v, T_v      = {values['T_h']:.12g}, {values['E_v']:.12g}, {values['T_v']:.12g}",
        f"  dp/df              = {slope:.6g} ({compressibility})",
        f"  residual Eqs.(4-5) = {values['residual']:.2e} (relative)",
    ])
    return Report(summary, data)


COMMANDS = [
    Command("homogeneous", "uniform steady state at one (f, Gamma)", _homogeneous_arguments, _homogeneous),
]
