"""The one exception type calibkit raises for bad input; the CLI prints it as one line."""


class CalibkitError(Exception):
    """Bad input or an impossible request, said in one line a user can act on."""
