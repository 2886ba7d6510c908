"""What an export achieved (ExportFit), its error figures and the search for the largest
region that holds to the tolerance.

Errors are Euclidean pixel distances, px; angles theta are radians off the optical axis;
a region's field of view is the full angle 2 theta_lim, degrees.
"""

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import CalibkitError
from ..errorstats import error_stats

TOL_PX = 0.1
MIN_FOV_DEG = 10.0           # an opencv-fisheye export that holds over less is refused
MIN_REGION_DEG = 5.0         # any export over a region narrower than this is refused: it says nothing
MAX_COEFFICIENT = 1e6        # a distortion coefficient beyond this is a degenerate fit, not a lens
SEARCH_RESOLUTION_DEG = 0.25  # of the full field of view, when a region limit is searched
SEARCH_GUARD = 0.98           # a searched region's measured max stays below 98 % of the tolerance


@dataclass
class ExportFit:
    """What an export achieved: the target's fit to calibkit's projection over its region."""
    target: str        # "calibkit" | "ocamcalib" | "mrcal" | "opencv-fisheye"
    lensmodel: str     # e.g. "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=..." or "KANNALA_BRANDT4"
    fov_deg: float     # full field of view of the region (theta <= fov/2, inside the image)
    rms_px: float
    max_px: float
    ok: bool           # max_px <= tol_px
    note: str
    tol_px: float = TOL_PX
    samples: int = 0   # pixels the error was measured on
    holds_fov_deg: float | None = None  # when not ok: the largest region found to pass (None: none)

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        return (f"{self.target}: {self.lensmodel} over {self.fov_deg:.1f} deg (theta <= "
                f"{self.fov_deg / 2:.2f} deg, inside the image): fit error rms {self.rms_px:.4f} px,"
                f" max {self.max_px:.4f} px ({'within' if self.ok else 'beyond'} {self.tol_px:g} px)")


def errors(q_target, q_ref) -> np.ndarray:
    """(N,) distances, px, between the target's pixels and calibkit's; inf where the target
    gives no finite pixel (so that it fails the tolerance, never drops out)."""
    e = np.linalg.norm(np.asarray(q_target, float) - q_ref, axis=1)
    return np.where(np.isfinite(e), e, np.inf)


def rms_max(e) -> tuple:
    """(rms, max) of `errors` output, px: (0, 0) for no samples, (inf, inf) when any is inf."""
    e = np.asarray(e, float)
    if e.size == 0:
        return 0.0, 0.0
    if not np.isfinite(e).all():
        return math.inf, math.inf
    s = error_stats(e)
    return s["rms_px"], s["max_px"]


def largest_passing(fit_at, lo, hi, tol, resolution=math.radians(SEARCH_RESOLUTION_DEG / 2)):
    """Largest theta limit in [lo, hi] whose fit passes (max <= tol, less a guard band for
    what lies between the samples), by bisection; (limit, fit there), or (None, None) when
    even lo fails. fit_at(lim) -> (ExportFit, result)."""
    tol = tol * SEARCH_GUARD
    top = fit_at(hi)
    if top[0].max_px <= tol:
        return hi, top
    bottom = fit_at(lo)
    if bottom[0].max_px > tol:
        return None, None
    good = (lo, bottom)
    while hi - lo > resolution:
        mid = 0.5 * (lo + hi)
        r = fit_at(mid)
        if r[0].max_px <= tol:
            lo, good = mid, (mid, r)
        else:
            hi = mid
    return good


def holds_to(theta, err, tol) -> float:
    """Largest theta such that every sample at or inside it has error <= tol (0 if none)."""
    order = np.argsort(theta)
    run = np.maximum.accumulate(err[order])
    n = int(np.searchsorted(run, tol, side="right"))
    return 0.0 if n == 0 else float(theta[order][n - 1])


def rad2fov(theta) -> float:
    """Full field of view, degrees, of a half-angle theta, radians."""
    return 2 * math.degrees(theta)


def join(a, b) -> str:
    return f"{a}; {b}" if a else b


def source_name(model) -> str:
    """How export files name the model they came from."""
    p = model.provenance or {}
    return str(p.get("model_path") or p.get("source") or p.get("session") or "calibkit model")


def check_region(model, region, fov_deg) -> None:
    """Refuse, before any fit, a region narrower than MIN_REGION_DEG: a requested --fov, or the
    model's whole valid region inside the image (e.g. a centre far outside the image)."""
    if fov_deg is not None and not (math.isfinite(float(fov_deg)) and float(fov_deg) >= MIN_REGION_DEG):
        raise CalibkitError(f"export refused, nothing written: --fov {float(fov_deg):g} deg is narrower than "
                            f"{MIN_REGION_DEG:g} deg, too little of the lens for a fit to mean anything")
    from .sampling import in_image
    q, _, th = region.fit
    inside = in_image(model, q)
    nearest = float(th[inside].min()) if inside.any() else math.inf  # the image's pixel nearest the axis
    fov = rad2fov(region.theta_max) if math.isfinite(region.theta_max) else 0.0
    if fov < MIN_REGION_DEG or rad2fov(nearest) > MIN_REGION_DEG / 2:
        cx, cy = (float(v) for v in model.center)
        w, h = model.image_size
        why = (f"spans {fov:.1f} deg" if fov < MIN_REGION_DEG else
               f"holds no pixel within {MIN_REGION_DEG / 2:g} deg of the optical axis (the nearest is "
               f"{math.degrees(nearest):.1f} deg off it), so no region about the axis lies in the image")
        raise CalibkitError(f"export refused, nothing written: the model's valid region inside its {w}x{h} image "
                            f"{why} (centre ({cx:g}, {cy:g}) px)")


def check_fit_region(target, fit) -> None:
    """Refuse an export whose region came out narrower than MIN_REGION_DEG."""
    if not fit.fov_deg >= MIN_REGION_DEG:
        raise CalibkitError(f"{target} export refused, nothing written: its region spans {fit.fov_deg:.1f} deg "
                            f"< {MIN_REGION_DEG:g} deg, too little of the lens for the fit to mean anything")


def check_coefficients(target, model, focal_centre, coefficients) -> None:
    """Refuse an export whose numbers are not finite or absurd: a focal length or centre (px)
    beyond 1000 image sizes, a distortion coefficient beyond MAX_COEFFICIENT."""
    size = float(max(model.image_size))
    fc = np.asarray(focal_centre, float).ravel()
    co = np.asarray(coefficients, float).ravel()
    if not (np.isfinite(fc).all() and np.isfinite(co).all()):
        raise CalibkitError(f"{target} export refused, nothing written: the fit gave coefficients that are not finite")
    if fc.size and np.abs(fc).max() > 1000 * size:
        raise CalibkitError(f"{target} export refused, nothing written: the fit gave a focal length or centre of "
                            f"{np.abs(fc).max():.3g} px for a {size:g} px image")
    if co.size and np.abs(co).max() > MAX_COEFFICIENT:
        raise CalibkitError(f"{target} export refused, nothing written: the fit gave a distortion coefficient of "
                            f"{co[np.argmax(np.abs(co))]:.3g} (|c| > {MAX_COEFFICIENT:g}: a degenerate fit)")


def refusal(target, fit) -> CalibkitError:
    """The one-line error of an export that does not hold over its region."""
    largest = None if fit.holds_fov_deg is None else math.floor(fit.holds_fov_deg * 10) / 10
    where = (f"it holds to {fit.tol_px:g} px over {largest:.1f} deg (export that region: --fov {largest:g})" if largest
             else f"no region of {MIN_FOV_DEG:g} deg or more holds to {fit.tol_px:g} px")
    return CalibkitError(f"{target} export refused, nothing written: {fit.lensmodel} over {fit.fov_deg:.1f} deg "
                         f"has a worst error of {fit.max_px:.3g} px (rms {fit.rms_px:.3g}) > {fit.tol_px:g} px; {where}")


def trusted_statement(model) -> str:
    """What an export says about the region it holds."""
    r = model.trusted
    if r is None:
        return ("trusted region unknown (the source model file has none): the whole fit region is given, and "
                "beyond the calibration's corners it is extrapolated")
    return (f"calibkit's trusted region (where the calibration's corners support the model): field of view "
            f"{r.fov_deg:.1f} deg, {r.cone_deg:.1f} deg trusted in every direction, of the {model.fov_deg:.1f} deg "
            "the polynomial is extrapolated to")
