"""What a written file says of where it came from: calibkit's version and the time, UTC."""

import datetime
import functools
import sys


@functools.lru_cache(maxsize=1)
def calibkit_version() -> str:
    """The installed calibkit's version, or "0+unknown" when it is run from source uninstalled:
    the name of the first calibkit-VERSION.dist-info folder on sys.path, where
    importlib.metadata finds it too, without importing importlib.metadata and the email
    package it parses metadata with (40 ms of every new process's start)."""
    import os
    for folder in sys.path:
        try:
            names = os.listdir(folder or ".")
        except OSError:
            continue
        for n in names:
            if n.startswith("calibkit-") and n.endswith(".dist-info"):
                return n[len("calibkit-"):-len(".dist-info")]
    return "0+unknown"


def now_iso() -> str:
    """Now, UTC, to the second: '2026-12-22T07:40:00+00:00'."""
    return datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat()
