"""Typed errors raised by the library. The CLI and the service turn them into messages and status codes."""


class PoleImageError(Exception):
    """Base class of every error the library raises on purpose."""


class ScanFormatError(PoleImageError, ValueError):
    """A scan file or array is malformed: wrong size, dtype, non-finite values, unknown format."""


class DatasetError(PoleImageError):
    """A data-set folder is missing files or holds inconsistent ground truth."""


class SimulationError(PoleImageError):
    """The simulator was given an impossible configuration."""
