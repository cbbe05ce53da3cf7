"""Typed errors a user can cause.  The CLI is the only place that turns them into exit code 2."""


class FluidbenchError(Exception):
    """Base class: the message is one line that names the key and the allowed range."""


class SceneError(FluidbenchError):
    """A scene file is invalid: unknown key, wrong type, value out of range."""


class InputError(FluidbenchError):
    """A command-line argument or input array is invalid."""


class DeviceError(FluidbenchError):
    """The GL device cannot do what was asked (no context, a buffer larger than it allows)."""


class DivergedError(FluidbenchError):
    """A simulation blew up: a speed beyond what the time step can resolve, or a NaN."""
