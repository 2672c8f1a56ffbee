"""Bad input a user can fix (a file, a parameter, an option): the command line reports it in one
line with exit status 1. Anything else is a bug and keeps its traceback (exit status 70)."""


class InputError(ValueError):
    """Bad input; the message names the file, the column or row, or the parameter, and the problem."""


USER_ERRORS: tuple[type[Exception], ...] = (InputError, FileNotFoundError)
EXIT_INPUT = 1
EXIT_NO_TRAJECTORY = 3  # `natproj project`: infeasible, a solver error, or nothing found in time
EXIT_INTERNAL = 70  # EX_SOFTWARE (sysexits.h): an internal error, with its traceback
