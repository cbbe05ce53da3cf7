"""Typed errors a user can cause.  The CLI is the only place that turns them into exit code 2."""

import signal


def one_line(text: str) -> str:
    """A message as one line: whatever a user typed into it (a path, a label) cannot break it,
    since any character that is not printable is shown escaped."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


class FluidbenchError(Exception):
    """Base class: the message is one line that names the key and the allowed range."""


class SceneError(FluidbenchError):
    """A scene file is invalid: unknown key, wrong type, value out of range."""


class InputError(FluidbenchError):
    """A command-line argument or input array is invalid."""


class PointError(InputError):
    """A sweep point whose scene cannot be run (a time step past the CFL bound at rest, more
    particles than a scene holds): the point gets rows without a time, the sweep goes on."""


class DeviceError(FluidbenchError):
    """The GL device cannot do what was asked (no context, a buffer larger than it allows)."""


class DivergedError(FluidbenchError):
    """A simulation blew up: a speed beyond what the time step can resolve, or a NaN."""


class OutputError(FluidbenchError):
    """A result cannot be written (a folder in the way, no permission, a full disk); what was
    already written is kept whole."""


class Interrupted(BaseException):
    """SIGTERM (what schedulers and CI send), handled like SIGINT's KeyboardInterrupt: a
    BaseException, so no ``except Exception`` on the way swallows it."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


#: The signals whose handler raised (:func:`interrupt`), kept: a raise that lands inside a
#: finaliser (a GL object's ``__del__`` run by the collector) is printed and dropped by
#: Python, and the command would go on; :func:`check_interrupted` raises it again between a
#: sweep's points.
_interrupts: list[int] = []


def interrupt(signum: int, frame: object = None) -> None:
    """The SIGINT and SIGTERM handler: remember the signal, then raise what Python raises for
    it (``KeyboardInterrupt`` for SIGINT) or :class:`Interrupted` (SIGTERM)."""
    _interrupts.append(signum)
    _raise(signum)


def _raise(signum: int) -> None:
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Interrupted(signum)


def forget_interrupts() -> None:
    """A new command: no SIGINT or SIGTERM has come for it yet."""
    _interrupts.clear()


def check_interrupted() -> None:
    """Raise the last SIGINT or SIGTERM again if one came and its raise was swallowed."""
    if _interrupts:
        _raise(_interrupts[-1])
