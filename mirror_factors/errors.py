"""Exceptions that the command line turns into a one-line ``error: ...`` and exit status 2."""


import re

_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f]")


class InputError(ValueError):
    """Bad user input: malformed file, NaN, unknown id, unsupported model, bad argument.

    The message is always one line: control characters from the user's data (a newline in
    a point id, terminal escapes in an image name) are shown as ``\\xNN``."""

    def __init__(self, message: str = "") -> None:
        super().__init__(_CONTROL.sub(lambda m: f"\\x{ord(m.group()):02x}", str(message)))


class DegenerateGeometryError(InputError):
    """The data cannot determine the calibration (too few points or images, one mirror axis)."""


class OutputExistsError(InputError):
    """An output file exists and the caller did not allow replacing it."""
