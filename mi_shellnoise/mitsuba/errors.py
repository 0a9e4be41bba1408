"""Errors of the Mitsuba plugins that callers catch by type."""


class FlatKernelError(ValueError):
    """A flat (sheet) kernel given to something that needs point densities (the medium)."""
