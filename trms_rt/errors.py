"""The one exception hierarchy of trms-rt.

Every class also subclasses the matching built-in, so callers that only know
Python's exceptions still catch them (python-can's pattern).
"""


class TrmsError(Exception):
    """Base class of every error raised by trms-rt."""


class ConfigError(TrmsError, ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


class DesignError(TrmsError, ValueError):
    """A controller design condition does not hold (e.g. A not Hurwitz)."""


class TrialAborted(TrmsError, RuntimeError):
    """A trial was stopped early by a safeguard (soft limit, NaN, error bound)."""


class ControlSocketError(TrmsError, OSError):
    """The control socket of ``trms-rt serve`` could not be reached, bound or answered badly."""
