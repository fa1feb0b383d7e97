"""Exception types of inspect-env.

Every error a user, a file, a camera or the robot can trigger is raised as one of these
(never an ``assert``), with a message that names the problem and, where it helps, the fix.
"""

from __future__ import annotations


class InspectEnvError(Exception):
    """Base class of every error raised on purpose by inspect-env."""


class ConfigError(InspectEnvError, ValueError):
    """A configuration key or value is unknown or out of range."""


class ActionError(InspectEnvError, ValueError):
    """An action or twist command has the wrong shape, dtype, or is not finite."""


class ModelError(InspectEnvError):
    """An MJCF model, a saved policy or a data file is missing, corrupt or does not match."""


class PerceptionError(InspectEnvError, ValueError):
    """A depth frame or camera intrinsics are malformed (a programmer error, not a bad frame)."""


class BridgeError(InspectEnvError):
    """The real-arm bridge refused to start or had to stop (connection, mode, safety)."""


class SafetyStop(BridgeError):
    """The safety supervisor stopped the arm; the message says which check tripped."""


class EnvVersionWarning(UserWarning):
    """A saved policy runs on another version of its env id than the one it was trained on."""
