"""The one exception hierarchy of trms-rt.

Every class also subclasses the matching built-in, so callers that only know
Python's exceptions still catch them (python-can's pattern).
"""


class TrmsError(Exception):
    """Base class of every error raised by trms-rt."""


class ConfigError(TrmsError, ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range.

    ``problems`` lists each finding when there are several (``check-config`` prints one per line).
    """

    def __init__(self, message: str, problems: list[str] | None = None) -> None:
        super().__init__(message)
        self.problems = problems or [message]


class DbcError(ConfigError):
    """The DBC does not describe the protocol the config needs; ``problems`` lists each finding."""


class DesignError(TrmsError, ValueError):
    """A controller design condition does not hold (e.g. A not Hurwitz)."""


class PlantDiverged(TrmsError, ArithmeticError):
    """The simulated rig's integration left the finite numbers: its plant parameters are not a rig's."""


class ControlSocketError(TrmsError, OSError):
    """The control socket of ``trms-rt serve`` could not be reached, bound or answered badly."""


class MissingExtra(TrmsError, ImportError):
    """An optional dependency is not installed; the message names the ``pip install`` that adds it."""


def require_extra(module: str, extra: str, what: str) -> None:
    """Raise :class:`MissingExtra` unless ``module`` can be imported."""
    import importlib.util

    if importlib.util.find_spec(module) is None:
        raise MissingExtra(
            f"{what} needs the Python package {module!r}, which is not installed: pip install 'trms-rt[{extra}]'"
        )


# import name -> (distribution on PyPI, the extra that brings it, or "" for a core dependency)
_DISTRIBUTIONS = {
    "numpy": ("numpy", ""),
    "scipy": ("scipy", ""),
    "yaml": ("pyyaml", ""),
    "can": ("python-can", ""),
    "cantools": ("cantools", ""),
    "e2e": ("autosar-e2e", ""),
    "mcap": ("mcap", ""),
    "zstandard": ("zstandard", ""),
    "can_remote": ("python-can-remote", "hub"),
    "matplotlib": ("matplotlib", "report"),
    "optuna": ("optuna", "tune"),
    "distributed": ("distributed", "tune"),
    "dask": ("distributed", "tune"),
    "foxglove": ("foxglove-sdk", "live"),
    "pyarrow": ("pyarrow", "export"),
    "fmpy": ("fmpy", "fmu"),
    "pandas": ("pandas", "export"),
}


def missing_dependency_message(module: str) -> str | None:
    """What to install for a dependency that failed to import, or None when ``module`` is none of ours.

    Parameters
    ----------
    module : str
        The dotted name from :attr:`ModuleNotFoundError.name` (only its first part is looked up).
    """
    top = module.split(".")[0]
    if top not in _DISTRIBUTIONS:
        return None
    dist, extra = _DISTRIBUTIONS[top]
    if extra:
        how = f"pip install 'trms-rt[{extra}]' (or pip install {dist})"
    else:
        how = f"pip install {dist}, or reinstall trms-rt with its dependencies (pip install trms-rt)"
    return f"the Python package {dist!r} (import name {top!r}) is not installed in {_interpreter()}: {how}"


def _interpreter() -> str:
    import sys

    return sys.executable or "this Python"


class DuplicateKeyError(TrmsError, ValueError):
    """A JSON object (a control request, a service call) names a key twice: which one wins is not left open."""


def reject_duplicate_keys(pairs: list[tuple[str, object]]) -> dict[str, object]:
    """``json.loads(..., object_pairs_hook=...)``: the object, or :class:`DuplicateKeyError` naming the key."""
    out: dict[str, object] = {}
    for key, value in pairs:
        if key in out:
            raise DuplicateKeyError(f"the request names {key[:40]!r} twice; name each key once")
        out[key] = value
    return out


class LogError(TrmsError, ValueError):
    """An MCAP log cannot be read, or an output cannot be written (the message names the file and the fix)."""


class IdentifyError(TrmsError, ValueError):
    """Logs that cannot give a fit (too little excitation); the message says what moved too little."""
