"""The one error hierarchy of the app: core code raises these, only the edges (CLI, UI) catch."""

from __future__ import annotations


class UvAppError(ValueError):
    """Base class: a problem with the user's input or the world, stated so a person can fix it.

    Messages name the bad value and what is allowed, e.g.
    "k = -0.1 m²/J is not allowed: k must be a number > 0".
    """


class InputError(UvAppError):
    """A parameter from the user (number, corner list, transform string, pathogen name) is invalid."""


class RegionError(UvAppError):
    """The marked region is unusable: too few, duplicate or collinear corners, self-intersecting."""


class LampFileError(UvAppError):
    """A lamp file (CSV profile or IES) does not parse or holds impossible values."""


class CloudError(UvAppError):
    """A point cloud is empty, all NaN, of an unknown format, or has no points under the region."""


class UnreachableError(UvAppError):
    """The robot cannot reach (part of) the surface from any base pose tried."""


class SensorStreamError(UvAppError):
    """A UV sensor stream cannot be read (bad port, wrong sensor count, nothing but garbage)."""


class RobotFaultError(UvAppError):
    """The robot ended a run early on its own: a fault, a rejected or aborted goal, a lost connection, run-stop."""
