"""The one error type the CLI reports as a single line with exit code 2."""

from app.engine.limits import Range


class CliError(Exception):
    """Bad input: printed as one line `hmcl: error: ...`, exit code 2, nothing written."""


def require_in_range(name: str, value: float, allowed: Range, unit: str) -> float:
    """Return value, or raise CliError naming it and the allowed range."""
    if not allowed.contains(value):
        raise CliError(f"{name} {value:g} {unit} is outside the allowed range "
                       f"{allowed.low:g}-{allowed.high:g} {unit}")
    return value
