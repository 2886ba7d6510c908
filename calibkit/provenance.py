"""What a written file says of where it came from: calibkit's version and the time, UTC."""

import datetime


def calibkit_version() -> str:
    """The installed calibkit's version, or "0+unknown" when it is run from source uninstalled."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("calibkit")
    except PackageNotFoundError:
        return "0+unknown"


def now_iso() -> str:
    """Now, UTC, to the second: '2026-12-22T07:40:00+00:00'."""
    return datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat()
