"""Calibration reports: one self-contained HTML page plus PNG figures (matplotlib)
that opens from file:// in any browser, and the projection-uncertainty map.

    gx, gy, sigma = uncertainty_map(cal)              # 1-sigma px over a pixel grid, NaN outside
    index = write_report("reports/x", cal=cal, board=board, crosscheck=cc, command="...")

Modules: ``html`` (the page and its sections), ``folder`` (the report folder,
replaced atomically), ``figures`` (one matplotlib figure per function), ``page``
(the HTML building blocks other pages share), ``uncertainty`` (the uncertainty map). The region the corners cover
is calibkit.crosscheck.covered_region (the union of per-view convex hulls).
`calibkit report` is calibkit.commands.report.

Pixels in calibkit's conventions: (x = column, y = row), 0-based, integer =
pixel centre; grids are cell centres, grid_x (W',) along x, grid_y (H',) along y,
maps (H', W').
"""

from .html import DEFAULT_COMMAND, board_of, write_report
from .uncertainty import cell_centre_grid, uncertainty_map

__all__ = ["DEFAULT_COMMAND", "board_of", "cell_centre_grid", "uncertainty_map", "write_report"]
