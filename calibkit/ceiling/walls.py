"""Which great circles are the ceiling's walls.

Each circle is checked against the ceiling region along its support
(:func:`check_candidate`): the ceiling on its zenith side up to it, not beyond it,
and mostly a wall (not a saturated lamp or window) beyond it. Circles off the
right-angle grid of the strongest are dropped (:func:`assign_grid`).

The room (:func:`select_walls`): at most one circle per wall direction, the
combination with the most edge support among the consistent ones: no chosen edge
running on past a neighbour's line, and nowhere along a chosen edge (between its
neighbours) the ceiling continuing across it without an edge. A wall chosen over a
better supported parallel edge is a guess between two boundaries and is not used.
This keeps a cabinet's or a lamp's edge from standing in for a wall.

Lines on the unit-height ceiling are (a, s): a (2,) the outward unit normal, s the
distance from the camera's vertical axis over the height; directions k = 0..3 are the
grid's, k x 90 degrees from the strongest wall.
"""

import itertools
import math
from dataclasses import dataclass

import numpy as np

from .greatcircle import MIN_INLIERS, circle_residuals_px, circle_to_line, long_runs, outer_part, psi_along

MIN_EXTENT_DEG = 10.0       # arc a wall's support must span
MAX_WALL_RMS_PX = 0.4      # an edge's RMS about its circle: walls 0.11 median, 0.17 at 99%, 0.33 worst (bench)
MIN_S = 0.05               # walls closer to the camera axis than 5% of the height look vertical
MAX_SATURATED_BEYOND = 0.5  # a wall with more of its edge against saturation (a lamp?) is not trusted
GRID_TOL_DEG = 2.5         # walls off the right-angle grid by more are not walls of the box
BAND_PX = (2.0, 6.0)       # the band beyond a circle (px) that must not be ceiling
INNER_BAND_PX = (1.0, 4.0)  # the band on its zenith side that must be (the region ends within a pixel of an edge)
VIOLATION_BAND_PX = (1.5, 4.0)  # the ceiling here beyond an edge, where it has no support: not the boundary
BIN_DEG = 1.0              # bins along a circle for the side checks
BEYOND_PX, MAX_BEYOND = 3.0, 6   # an edge with this many points this far past another is not its neighbour


@dataclass(eq=False)
class WallCandidate:
    """A great circle found in the edges, as a line on the unit-height ceiling."""
    n: np.ndarray          # circle normal, n_z < 0
    a: np.ndarray          # (2,) outward unit normal on the ceiling
    s: float               # distance / H
    idx: np.ndarray        # indices of inliers into the edge points
    rms_px: float
    psi: np.ndarray        # the inliers' positions along the circle, rad
    prof: dict = None      # binned side statistics
    reason: str = ""
    k: int = -1            # wall direction 0..3 on the grid


TILE_PX = 16  # side_profile looks only at the tiles of this size that the circle's band can reach


def _tiles(geo):
    """Per model: the valid pixels (flat indices) grouped by TILE_PX tiles, where each tile's
    group starts, each tile's box of unit-height points P (lo (T, 2), hi (T, 2)) and largest
    stretch (T,), float64, and the pixels' P_x, P_y and stretch (float32, contiguous) in that
    order (a run of neighbouring tiles is then one slice)."""
    got = geo.derived.get("tiles")
    if got is None:
        h, w = geo.valid.shape
        flat = np.flatnonzero(geo.valid)
        ys, xs = np.divmod(flat, w)
        tile = (ys // TILE_PX) * (-(-w // TILE_PX)) + xs // TILE_PX
        order = np.argsort(tile, kind="stable")
        flat, tile = flat[order], tile[order]
        ids, start = np.unique(tile, return_index=True)
        P32 = np.take(geo.P.reshape(-1, 2), flat, axis=0)
        P = P32.astype(np.float64)
        lo = np.minimum.reduceat(P, start, axis=0)
        hi = np.maximum.reduceat(P, start, axis=0)
        st = geo.stretch.ravel()[flat]
        smax = np.maximum.reduceat(st.astype(np.float64), start)
        JP = np.take(geo.J_P.reshape(-1, 4), flat, axis=0)  # d P / d (x, y), float32, row-major 2x2
        got = geo.derived["tiles"] = (flat, np.append(start, len(flat)), lo, hi, smax,
                                      np.ascontiguousarray(P32[:, 0]), np.ascontiguousarray(P32[:, 1]), st,
                                      tuple(np.ascontiguousarray(JP[:, i]) for i in range(4)),
                                      tuple(np.ascontiguousarray(b[:, i]) for b in (lo, hi) for i in range(2)))
    return got


def _near_pixels(geo, a, s, reach):
    """The valid pixels with |P . a - s| <= reach stretch (float32, as over the whole image),
    found among the tiles whose box of P can hold one: (flat indices (N,), their P_x, P_y (N,)
    float32, d = P . a - s (N,) float32, their d P / d (x, y) (J_xx, J_xy, J_yx, J_yy) (N,)
    float32 each), in the tiles' order. The selected tiles' pixels are copied as slices of the
    per-model arrays, one per run of consecutive tiles."""
    flat, start, lo, hi, smax, Px, Py, St, JP, (lo0, lo1, hi0, hi1) = _tiles(geo)
    # np.minimum(lo * a, hi * a).sum(axis=1) - s, by column (the sum of two: the same float)
    dlo = (np.minimum(lo0 * a[0], hi0 * a[0]) + np.minimum(lo1 * a[1], hi1 * a[1])) - s
    dhi = (np.maximum(lo0 * a[0], hi0 * a[0]) + np.maximum(lo1 * a[1], hi1 * a[1])) - s
    pad = reach * smax * (1 + 1e-3) + 1e-4
    sel = np.flatnonzero((dlo <= pad) & (dhi >= -pad))
    if not len(sel):
        z = np.zeros(0, np.float32)
        return np.zeros(0, np.intp), z, z, z, (z, z, z, z)
    cut = np.flatnonzero(np.diff(sel) != 1)
    runs = zip(start[sel[np.r_[0, cut + 1]]].tolist(), start[sel[np.r_[cut, len(sel) - 1]] + 1].tolist())
    spans = [slice(i, j) for i, j in runs]

    def gather(v):
        return np.concatenate([v[q] for q in spans])

    x, y = gather(Px), gather(Py)
    d = x * np.float32(a[0]) + y * np.float32(a[1]) - np.float32(s)
    with np.errstate(invalid="ignore"):
        k = np.flatnonzero(np.abs(d) <= np.float32(reach) * gather(St))
    # the kept pixels' places in the per-model arrays: the spans' positions, then k of them
    first = np.array([q.start for q in spans], np.intp)
    lens = np.array([q.stop - q.start for q in spans], np.intp)
    at = (np.arange(int(lens.sum()), dtype=np.intp) + np.repeat(first - (np.cumsum(lens) - lens), lens))[k]
    return flat[at], x[k], y[k], d[k], tuple(v[at] for v in JP)


_bins = {}


def _bin_edges(nb):
    """np.linspace(-pi / 2, pi / 2, nb + 1), made once (read-only: every profile shares it)."""
    got = _bins.get(nb)
    if got is None:
        got = _bins[nb] = np.linspace(-math.pi / 2, math.pi / 2, nb + 1)
        got.flags.writeable = False
    return got


def side_profile(c, geo, region, sat):
    """Binned side statistics of a candidate along its circle: pixel counts of the inner and
    outer bands (BAND_PX from the circle), of the ceiling region and of saturation in them,
    and of its edge points, per BIN_DEG of the circle."""
    a, s = c.a, c.s
    lo, hi = BAND_PX
    # only within reach * stretch of the line can a pixel be within reach px of the circle
    pix, Px, Py, d, (jxx, jxy, jyx, jyy) = _near_pixels(geo, a, s, max(hi, INNER_BAND_PX[1], VIOLATION_BAND_PX[1]))
    f64 = np.float64
    ga = np.hypot(jxx.astype(f64) * a[0] + jyx.astype(f64) * a[1], jxy.astype(f64) * a[0] + jyy.astype(f64) * a[1])
    dpx = d / np.maximum(ga, 1e-12)
    inner = (dpx <= -INNER_BAND_PX[0]) & (dpx >= -INNER_BAND_PX[1])
    outer = (dpx >= lo) & (dpx <= hi)
    close = (dpx >= VIOLATION_BAND_PX[0]) & (dpx <= VIOLATION_BAND_PX[1])
    some = np.flatnonzero(inner | outer | close)  # the pixels of some band: only they are counted
    pix, inner, outer, close = pix[some], inner[some], outer[some], close[some]
    nb = int(round(180.0 / BIN_DEG))
    edges_ = _bin_edges(nb)
    ps = psi_along(a, s, np.stack([Px[some], Py[some]], axis=1).astype(np.float64))
    b = np.clip(np.searchsorted(edges_, ps) - 1, 0, nb - 1)
    inR = region.ravel()[pix]
    isat = sat.ravel()[pix]

    def hist(mask):
        return np.bincount(b[mask], minlength=nb).astype(float)

    return {"edges": edges_, "in": hist(inner), "in_R": hist(inner & inR), "out": hist(outer),
            "out_R": hist(outer & inR), "out_sat": hist(outer & isat),
            "close": hist(close), "close_R": hist(close & inR),
            "sup": np.histogram(c.psi, bins=edges_)[0].astype(float)}


def shape_reason(c):
    """Why the candidate is no wall by its circle and support alone ('' if none of these)."""
    if c.s < MIN_S:
        return "vertical line (circle through the zenith)"
    arc = math.degrees(np.ptp(c.psi)) if len(c.psi) else 0.0
    if len(c.idx) < MIN_INLIERS or arc < MIN_EXTENT_DEG:
        return f"too little support ({len(c.idx)} points over {arc:.1f} deg)"
    if c.rms_px > MAX_WALL_RMS_PX:
        return (f"its points scatter {c.rms_px:.2f} px RMS about the circle (> {MAX_WALL_RMS_PX}): two edges "
                "mixed (a cabinet's top beside the wall's?), not one straight edge")
    return ""


def check_candidate(c):
    """The candidate's own tests: :func:`shape_reason`'s, then the side tests along its
    supported bins (c.prof); returns the reason ('' if it passes)."""
    why = shape_reason(c)
    if why:
        return why
    p = c.prof
    supp = p["sup"] > 0
    n_in, n_out = p["in"][supp].sum(), p["out"][supp].sum()
    if n_in < 20 or n_out < 20:
        return "too little of it inside the image"
    f_in = p["in_R"][supp].sum() / n_in
    f_out = p["out_R"][supp].sum() / n_out
    f_sat = p["out_sat"][supp].sum() / n_out
    if f_in < 0.6:
        return f"the ceiling is not on its zenith side ({100 * f_in:.0f}%)"
    if f_out > 0.25:
        return f"the ceiling is on both sides ({100 * f_out:.0f}% beyond it): not a boundary"
    if f_sat > MAX_SATURATED_BEYOND:
        return f"a saturated area (lamp or window) beyond {100 * f_sat:.0f}% of it: not taken as a wall"
    return ""


def _violations(c, t_lo, t_hi):
    """Bins between t_lo and t_hi (positions along the line, unit height) where the ceiling
    continues across the candidate without edge support (the ceiling on its zenith side and
    within VIOLATION_BAND_PX beyond it): the line is not the boundary there."""
    p = c.prof
    den = math.sqrt(1.0 + c.s * c.s)
    lo = -math.pi / 2 if t_lo == -math.inf else math.atan(t_lo / den)
    hi = math.pi / 2 if t_hi == math.inf else math.atan(t_hi / den)
    trim = math.radians(2.0)
    centres = 0.5 * (p["edges"][1:] + p["edges"][:-1])
    inside = (centres > lo + trim) & (centres < hi - trim)
    ok_out = p["close"] >= 4
    ok_in = p["in"] >= 6
    with np.errstate(invalid="ignore", divide="ignore"):
        bad = (inside & ok_out & ok_in & (p["close_R"] > 0.3 * p["close"]) & (p["in_R"] > 0.5 * p["in"])
               & (p["sup"] == 0))
    # two neighbouring bad bins make a violation (one can be noise at a lamp's halo)
    return int(np.sum(bad[1:] & bad[:-1]))


def _beyond(c_pts, Pq, JPq, other):
    """How many of one candidate's points lie beyond another's line by more than BEYOND_PX:
    the first edge goes on past where the second would end it, so they are not two walls
    meeting at a corner (a cabinet's front taken for a wall leaves the true wall's edge
    running past the false corner)."""
    a, s = other.a, other.s
    d = Pq[c_pts] @ a - s
    g = np.linalg.norm(np.einsum("k,nkj->nj", a, JPq[c_pts]), axis=1)
    return int(np.sum(d / np.maximum(g, 1e-12) > BEYOND_PX)) if len(c_pts) else 0


def choose_walls(cands, Pq, JPq):
    """At most one candidate per direction 0..3: the consistent combination with the most support."""
    per = [[c for c in cands if c.k == k] for k in range(4)]
    per = [sorted(lst, key=lambda c: -len(c.idx))[:3] for lst in per]
    options = [[None] + lst for lst in per]
    pair_ok = {}

    def consistent(ci, cj):
        key = (id(ci), id(cj))
        if key not in pair_ok:
            pair_ok[key] = (_beyond(ci.idx, Pq, JPq, cj) < MAX_BEYOND
                            and _beyond(cj.idx, Pq, JPq, ci) < MAX_BEYOND)
        return pair_ok[key]

    best, best_score = (None,) * 4, -1
    for combo in itertools.product(*options):
        chosen = [c for c in combo if c is not None]
        score = sum(len(c.idx) for c in chosen)
        if score <= best_score:
            continue
        if not all(consistent(ci, cj) for ci, cj in itertools.combinations(chosen, 2)):
            continue
        ok = True
        for k, c in enumerate(combo):
            if c is None:
                continue
            prev, nxt = combo[(k - 1) % 4], combo[(k + 1) % 4]
            t_lo = -prev.s if prev is not None else -math.inf
            t_hi = nxt.s if nxt is not None else math.inf
            if _violations(c, t_lo, t_hi):
                ok = False
                break
        if ok:
            best, best_score = combo, score
    return list(best)


def wrap_angle(a):
    """a (rad) wrapped to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def candidates(found, data, Pq, geo, region, sat):
    """The RANSAC circles as WallCandidates (the outer structure of a doubled edge, its
    long runs of support), each with its own checks' reason and, if its shape passes, its
    side profile (else prof is None)."""
    cands = []
    for n, idx in found:
        n, a, s = circle_to_line(n)
        if not math.isfinite(s):
            continue
        n, idx = outer_part(n, idx, data, Pq)
        n, a, s = circle_to_line(n)
        psi = psi_along(a, s, Pq[idx])
        keep = long_runs(psi, math.radians(4.0))
        idx, psi = idx[keep], psi[keep]
        res = circle_residuals_px(n, data[idx]) if len(idx) else np.zeros(0)
        c = WallCandidate(n, a, s, idx, float(np.sqrt(np.mean(res ** 2))) if len(res) else float("nan"), psi)
        c.reason = shape_reason(c)
        if not c.reason:  # the side profile only for a candidate that its shape does not rule out
            c.prof = side_profile(c, geo, region, sat)
            c.reason = check_candidate(c)
        cands.append(c)
    return cands


def assign_grid(ok):
    """The right-angle grid of the best supported candidate: sets each candidate's
    direction k (or its reason when off the grid by more than GRID_TOL_DEG); returns
    the grid's angle phi0 (rad)."""
    ref = max(ok, key=lambda c: len(c.idx))
    phi0 = math.atan2(ref.a[1], ref.a[0])
    for c in ok:
        d = wrap_angle(math.atan2(c.a[1], c.a[0]) - phi0)
        k = int(round(d / (math.pi / 2))) % 4
        off = wrap_angle(d - k * math.pi / 2)
        if abs(off) > math.radians(GRID_TOL_DEG):
            c.reason = f"not at a right angle to the strongest wall ({math.degrees(off):+.1f} deg off)"
        else:
            c.k = k
    return phi0


def select_walls(ok, Pq, JPq):
    """The walls [WallCandidate or None] * 4 by direction among the checked candidates ok;
    the others get their reason."""
    walls = choose_walls(ok, Pq, JPq) if ok else [None] * 4
    for c in ok:
        if c not in walls:
            c.reason = "not the ceiling's boundary (another edge in its direction is consistent with the room)"
    # a wall chosen over a better supported parallel edge is a guess between two boundaries (a
    # cabinet's front and the wall's edge past its end, or the wall and a lit cabinet face that
    # the region took for ceiling): neither is used
    for k, w in enumerate(walls):
        if w is not None and any(c.k == k and c is not w and len(c.idx) > len(w.idx) for c in ok):
            w.reason = "ambiguous: a parallel edge in its direction has more support"
            walls[k] = None
    return walls
