"""Errors the command line turns into exit codes: bad input (2), no convergence (3), and a
fault of the machine rather than of the input or the solver (1)."""

__all__ = ["InputError", "ConvergenceError", "EnvironmentFault"]


class InputError(ValueError):
    """Input outside its allowed range; the message names the input and the range."""

    exit_status = 2


class ConvergenceError(RuntimeError):
    """A solver stopped without converging; the message says where."""

    exit_status = 3


class EnvironmentFault(RuntimeError):
    """The machine got in the way (a file, a cache, a compiler); the message says what to do."""

    exit_status = 1
