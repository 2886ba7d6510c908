"""The command layer: the only code that parses flags, prints, reads sys.argv or
chooses an exit code. Each module registers one command family's parsers and
runs it through one library call; the library returns values and raises
CalibkitError.

A module here imports only the standard library at its top, so that building
the parser (and ``--help``) never loads jax, OpenCV or matplotlib.
"""

# the order of `calibkit --help`
FAMILIES = ("calibrate", "crosscheck", "report", "capture_plan", "export", "undistort", "pattern", "laser", "ceiling",
            "info", "synth", "slam", "demo")
