"""Exceptions that the command line turns into a one-line ``error: ...`` and exit status 2."""


class InputError(ValueError):
    """Bad user input: malformed file, NaN, unknown id, unsupported model, bad argument."""


class DegenerateGeometryError(InputError):
    """The data cannot determine the calibration (too few points or images, one mirror axis)."""


class OutputExistsError(InputError):
    """An output file exists and the caller did not allow replacing it."""
