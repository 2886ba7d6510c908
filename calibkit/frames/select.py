"""Choosing calibration frames: reject the blurred, then greedily take the frame that adds
the most image coverage, and, once coverage is complete, the most novel board pose.

Pose novelty is measured on the corners' image footprint, not on a model (there is none
yet): the distance between two frames is the median displacement, px, of the corners
both see. Moving, turning or tilting the board moves its corners; the same pose does
not. Coverage counts the cells of a COVERAGE_GRID over the image that hold a corner.
"""

from dataclasses import asdict, dataclass

import numpy as np

COVERAGE_GRID = (8, 6)  # cells across x, y: a board typically spans several
# A frame is blurred when its board's edges are wider than this many times the sharp
# frames' width (the video's 25th percentile): a sharp rendered or photographed edge is
# 1.5-2.5 px wide, a board moving a few px during the exposure doubles it.
BLUR_FACTOR = 1.6
SHARP_QUANTILE = 25
# Two frames whose common corners moved less than this fraction of the image diagonal
# (median) show the board in the same pose: their views add the same constraints.
DUPLICATE_FRACTION = 0.03
MIN_COMMON_CORNERS = 4
MAX_FRAMES = 30


@dataclass
class FrameDecision:
    """One frame's fate. status: "chosen" | "blurred" | "duplicate" | "no_board" | "not_needed"."""
    frame: str
    index: int
    time_s: float | None
    status: str
    reason: str
    edge_width_px: float | None = None
    corners: int = 0
    new_cells: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


def cell_index(x, y, image_size, grid):
    """(row, column) int arrays of the cells of a grid = (nx, ny) over the image that finite
    pixels (x, y) fall in (the image's edges included in the edge cells)."""
    w, h = image_size
    cx = np.clip((np.asarray(x, float) + 0.5) * grid[0] // w, 0, grid[0] - 1).astype(int)
    cy = np.clip((np.asarray(y, float) + 0.5) * grid[1] // h, 0, grid[1] - 1).astype(int)
    return cy, cx


def coverage_cells(corners, image_size, grid=COVERAGE_GRID) -> set:
    """The set of flat cell indices (row-major over grid = (nx, ny)) holding a seen corner."""
    q = np.asarray(corners, float)
    q = q[np.isfinite(q[:, 0])]
    cy, cx = cell_index(q[:, 0], q[:, 1], image_size, grid)
    return set((cy * grid[0] + cx).tolist())


def pose_distance_px(a, b) -> float:
    """Median displacement, px, of the corners both (N, 2) arrays see; inf with fewer than
    MIN_COMMON_CORNERS in common (the board moved so far the views hardly overlap)."""
    both = np.isfinite(a[:, 0]) & np.isfinite(b[:, 0])
    if both.sum() < MIN_COMMON_CORNERS:
        return float("inf")
    return float(np.median(np.linalg.norm(a[both] - b[both], axis=1)))


def select_frames(frames, image_size, *, max_frames=MAX_FRAMES, blur_factor=BLUR_FACTOR,
                  duplicate_fraction=DUPLICATE_FRACTION, grid=COVERAGE_GRID) -> list:
    """[FrameDecision] in input order for frames = [{frame, index, time_s, corners (N, 2) px or
    None (no board), edge_width_px, no_board_reason}].

    1. no corners: "no_board". 2. edge width > blur_factor x the SHARP_QUANTILE-th percentile
    of the boards' widths: "blurred". 3. greedy over the rest: the frame adding the most new
    coverage cells; with none to add, the one farthest (pose_distance_px to its nearest
    chosen frame) when that exceeds duplicate_fraction x the image diagonal; ties go to the
    sharper. Stops at max_frames; what is left is "duplicate" (within the threshold of a
    chosen frame, named) or "not_needed" (novel, but max_frames reached).
    """
    w, h = image_size
    dup_px = duplicate_fraction * float(np.hypot(w, h))
    out = []
    for f in frames:
        out.append(FrameDecision(f["frame"], int(f["index"]), f.get("time_s"), "no_board",
                                 "no board: " + (f.get("no_board_reason") or "not found"),
                                 None if f.get("edge_width_px") is None else float(f["edge_width_px"])))
        if f.get("corners") is not None:
            out[-1].corners = int(np.isfinite(f["corners"][:, 0]).sum())
    board = [i for i, f in enumerate(frames) if f.get("corners") is not None]
    widths = np.array([frames[i]["edge_width_px"] for i in board], float)
    ref = float(np.nanpercentile(widths, SHARP_QUANTILE)) if np.isfinite(widths).any() else float("nan")
    sharp = []
    for i, wd in zip(board, widths):
        if not np.isfinite(wd):
            out[i].status, out[i].reason = "blurred", "blurred: no edge could be measured"
        elif wd > blur_factor * ref:
            out[i].status = "blurred"
            out[i].reason = (f"blurred: edges {wd:.1f} px wide, {wd / ref:.1f}x the sharp frames' {ref:.1f} px "
                             f"(limit {blur_factor:g}x)")
        else:
            sharp.append(i)
    width = dict(zip(board, widths))
    q = {i: np.asarray(frames[i]["corners"], float) for i in sharp}
    cells = {i: coverage_cells(q[i], image_size, grid) for i in sharp}
    covered, chosen = set(), []
    dmin = {i: (float("inf"), None) for i in sharp}
    left = set(sharp)
    while left and len(chosen) < max_frames:
        def key(i):
            new = len(cells[i] - covered)
            return (new, dmin[i][0] if new == 0 else 0.0, -width[i])
        best = max(sorted(left), key=key)
        new = len(cells[best] - covered)
        d, near = dmin[best]
        if new == 0 and d <= dup_px:
            break
        out[best].status = "chosen"
        out[best].new_cells = new
        total = len(covered | cells[best])
        if new:
            out[best].reason = f"new coverage: +{new} image cells ({total}/{grid[0] * grid[1]} covered)"
        elif np.isinf(d):
            out[best].reason = f"new pose: shares under {MIN_COMMON_CORNERS} corners with any chosen frame"
        else:
            out[best].reason = f"new pose: corners {d:.0f} px from {frames[near]['frame']}'s (median)"
        covered |= cells[best]
        chosen.append(best)
        left.discard(best)
        for i in left:
            di = pose_distance_px(q[i], q[best])
            if di < dmin[i][0]:
                dmin[i] = (di, best)
    for i in left:
        d, near = dmin[i]
        if d <= dup_px:
            out[i].status = "duplicate"
            out[i].reason = (f"duplicate pose: corners within {d:.1f} px of {frames[near]['frame']}'s "
                             f"(limit {dup_px:.0f} px, {100 * duplicate_fraction:g}% of the diagonal), no new coverage")
        else:
            out[i].status, out[i].reason = "not_needed", f"novel, but {max_frames} frames were already chosen"
    return out
