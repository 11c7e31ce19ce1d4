"""Error types. Anything derived from :class:`AffordGraspError` is a user-facing
problem: the CLI prints its message on one line and exits with code 2, the
HTTP service answers 4xx. Each carries the failure word an episode records for it
(:class:`affordgrasp.failures.Failure`)."""

from .failures import Failure


class AffordGraspError(Exception):
    """Base class of errors caused by input, configuration or an external service."""

    failure: Failure = Failure.ERROR


class InputError(AffordGraspError, ValueError):
    """Bad input: wrong shapes, NaN or zero depth, missing intrinsics, empty masks, ..."""


class ConfigError(AffordGraspError, ValueError):
    """An unknown backend name or an invalid configuration field."""


class MissingExtraError(AffordGraspError, ImportError):
    """An optional dependency is not installed."""

    def __init__(self, extra: str, package: str, hint: str | None = None):
        msg = hint or f"this feature needs the '{extra}' extra: pip install 'affordgrasp[{extra}]' (missing {package})"
        super().__init__(msg)
        self.extra = extra
        self.package = package


class ReasonerError(AffordGraspError, RuntimeError):
    """The reasoner could not produce a valid answer (refusal, timeout, malformed reply, HTTP error)."""


class GroundingError(AffordGraspError, RuntimeError):
    """The object could not be found in the image."""

    failure = Failure.NO_OBJECT


class PartGroundingError(GroundingError):
    """The object was found but has no such part (the reasoner named a part it lacks)."""

    failure = Failure.NO_PART


class GraspError(AffordGraspError, RuntimeError):
    """No grasp could be generated or selected."""

    failure = Failure.NO_GRASP


def require(module: str, extra: str, package: str | None = None):
    """Import an optional module or raise :class:`MissingExtraError` naming the extra."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingExtraError(extra, package or module) from None
