"""Errors the command line turns into exit codes: bad input (2), no convergence (3)."""

__all__ = ["InputError", "ConvergenceError"]


class InputError(ValueError):
    """Input outside its allowed range; the message names the input and the range."""

    exit_status = 2


class ConvergenceError(RuntimeError):
    """A solver stopped without converging; the message says where."""

    exit_status = 3
