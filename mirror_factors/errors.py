"""Exceptions that the command line turns into a one-line ``error: ...`` and exit status 2."""


import re

_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f]")
_CONTROL_BUT_LINES = re.compile(r"[\x00-\x08\x0b-\x1f\x7f-\x9f]")


def escape_control(text: str, lines: bool = False) -> str:
    """``text`` with control characters (terminal escapes, newlines) shown as ``\\xNN``;
    with ``lines``, newlines and tabs are kept."""
    pattern = _CONTROL_BUT_LINES if lines else _CONTROL
    return pattern.sub(lambda m: f"\\x{ord(m.group()):02x}", text)


def first_line(error: BaseException) -> str:
    """The first non-empty line of an exception's message (GTSAM's run to a dozen)."""
    return next((ln.strip() for ln in str(error).splitlines() if ln.strip()), "")


class InputError(ValueError):
    """Bad user input: malformed file, NaN, unknown id, unsupported model, bad argument.

    The message is always one line: control characters from the user's data (a newline in
    a point id, terminal escapes in an image name) are shown as ``\\xNN``."""

    def __init__(self, message: str = "") -> None:
        super().__init__(escape_control(str(message)))


class DegenerateGeometryError(InputError):
    """The data cannot determine the calibration (too few points or images, one mirror axis)."""


class NotTextError(InputError):
    """A file that should hold text holds binary data (an image given for a camera file)."""


class OutputExistsError(InputError):
    """An output file exists and the caller did not allow replacing it."""
