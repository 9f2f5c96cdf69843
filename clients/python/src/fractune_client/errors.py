"""Typed errors: each daemon reply code is a class; the code travels with it."""

from __future__ import annotations


class FractuneError(Exception):
    """A request the daemon refused, or could not be reached for.

    ``code`` is the daemon's reply code (its wire value; -1 when no reply
    came), ``code_name`` its name as ``fractune ctl`` prints it, ``message``
    the daemon's words and ``axis`` the axis asked about (``""``: none).
    """

    code_name = "error"

    def __init__(self, code: int, message: str, axis: str = "") -> None:
        self.code = code
        self.message = message
        self.axis = axis
        where = f", axis {axis}" if axis else ""
        super().__init__(f"{message} ({self.code_name}{where})")


class UnknownAxis(FractuneError):
    code_name = "unknown-axis"


class Invalid(FractuneError):
    code_name = "invalid"


class Busy(FractuneError):
    code_name = "busy"


class Nothing(FractuneError):
    code_name = "nothing"


class Refused(FractuneError):
    code_name = "refused"


class Failed(FractuneError):
    code_name = "failed"


class NotSettled(FractuneError):
    code_name = "not-settled"


class NothingStaged(FractuneError):
    code_name = "nothing-staged"


class NoDaemon(FractuneError):
    """Nothing answered (no daemon under that prefix, or it is starting)."""

    code_name = "no-daemon"


class WireMismatch(FractuneError):
    """The daemon speaks another wire version than this client."""

    code_name = "wire-mismatch"


class AccessDenied(FractuneError):
    """The system service's socket refuses this user (not in its group)."""

    code_name = "access-denied"


BY_CODE: dict[int, type[FractuneError]] = {
    1: UnknownAxis, 2: Invalid, 3: Busy, 4: Nothing, 5: Refused,
    6: Failed, 7: NotSettled, 8: NothingStaged,
}
BY_NAME: dict[str, type[FractuneError]] = {c.code_name: c for c in BY_CODE.values()}


def from_code(code: int, message: str, axis: str = "") -> FractuneError:
    """The typed error of a reply code (``FractuneError`` for one this client does not know)."""
    return BY_CODE.get(code, FractuneError)(code, message, axis)
