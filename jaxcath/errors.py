"""User-facing errors.

Every problem the user can fix (a bad file, a typo in a key, a value out of range) is raised as
a :class:`JaxcathError`; the CLI prints its message on one line and exits with status 2, with
no traceback and no run folder left behind. :func:`one_line` and :func:`parse_error` build
such messages for the file readers (:mod:`jaxcath.meshes.io` and the VTK modules).
"""

from __future__ import annotations

__all__ = ["JaxcathError", "WriteError", "one_line", "parse_error"]


class JaxcathError(Exception):
    """An error caused by the user's input, with a one-line message saying what to do."""


class WriteError(JaxcathError):
    """A run folder that cannot be written (a full disk, a quota, a lost permission): its line
    also says what was kept for resuming (:func:`jaxcath.output.staging.write_error`)."""


def one_line(text: object, limit: int = 160) -> str:
    """``text`` squeezed onto one line of at most ``limit`` characters (for wrapped messages)."""
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[: limit - 3] + "..."


def parse_error(name: str, what: str, exc: Exception, action: str) -> JaxcathError:
    """A one-line error for a parser exception ``exc`` raised while reading file ``name``.

    Parameters
    ----------
    name : str
        File name.
    what : str
        What the file was read as, e.g. ``"PLY"`` or ``"legacy VTK"``.
    exc : Exception
        The parser's exception; its message is squeezed onto the line.
    action : str
        What the user should do.
    """
    detail = one_line(exc) or type(exc).__name__
    return JaxcathError(f"{name}: could not be read as {what} ({detail}); {action}")
