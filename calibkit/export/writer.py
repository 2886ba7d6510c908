"""export_model: a calibkit model written as another tool's file, atomically, only when the
file holds to the tolerance over its region; the fit it achieves is returned."""

import io
import json

from .. import atomic
from ..errors import CalibkitError
from ..lens import ocam_np
from ..lens.files import model_from_dict, model_text
from .fit import TOL_PX, ExportFit, check_coefficients, check_fit_region, check_region, errors, rad2fov, refusal, rms_max
from .mrcal_model import DEFAULT_CANDIDATES, fit_mrcal_model, mrcal_note
from .ocamcalib import ocamcalib_export
from .opencv_fisheye import fit_opencv_fisheye, opencv_fisheye_text
from .sampling import Region

TARGETS = ("calibkit", "ocamcalib", "mrcal", "opencv-fisheye")


def _calibkit_fit(model, text, region, tol) -> ExportFit:
    """The pixel difference between the model reloaded from `text` and `model` (fast inverse
    both), over the whole region."""
    back = model_from_dict(json.loads(text), "export")
    q, v = region.samples(region.theta_max, "eval")
    fast = [ocam_np.world2cam(m.params, m.order, v, m.rho_max, m.theta_max, m.inverse)[0] for m in (back, model)]
    e = errors(*fast)  # the fast path in numpy: jax's start-up would cost 50 times this check
    rms, mx = rms_max(e)
    return ExportFit("calibkit", model.lensmodel, rad2fov(region.theta_max), rms, mx, mx <= tol,
                     f"exact copy (reloaded projection identical); its fast inverse is within "
                     f"{model.fast_error_px:.2g} px of the exact one", tol, e.size)


def export_text(model, target, fov_deg=None, tol_px=TOL_PX, candidates=DEFAULT_CANDIDATES):
    """(file text, ExportFit) of `model` as `target`; CalibkitError when it does not hold."""
    region = Region(model)
    check_region(model, region, fov_deg)
    if target == "calibkit":
        text = model_text(model)
        return text, _calibkit_fit(model, text, region, tol_px)
    if target == "ocamcalib":
        text, fit = ocamcalib_export(model, region, tol_px)
        if not fit.ok:
            raise CalibkitError(f"ocamcalib export refused, nothing written: OCamCalib's inverse polynomial has a worst "
                                f"error of {fit.max_px:.3g} px over {fit.fov_deg:.1f} deg > {tol_px:g} px "
                                "(the file has no field-of-view limit to state)")
        return text, fit
    if target == "mrcal":
        cm, fit = fit_mrcal_model(model, candidates=candidates, fov_deg=fov_deg, tol_px=tol_px, region=region)
        if not fit.ok:
            raise refusal("mrcal", fit)
        x = cm.intrinsics()[1]
        check_coefficients("mrcal", model, x[:4], x[4:])
        f = io.StringIO()
        cm.write(f, note=mrcal_note(model, fit))
        return f.getvalue(), fit
    K, D, fit = fit_opencv_fisheye(model, fov_deg=fov_deg, tol_px=tol_px, region=region)
    if not fit.ok:
        raise refusal("opencv-fisheye", fit)
    check_coefficients("opencv-fisheye", model, [K[0][0], K[1][1], K[0][2], K[1][2]], D)
    return opencv_fisheye_text(model, K, D, fit), fit


def export_model(model, target, path, fov_deg=None, tol_px=TOL_PX, candidates=DEFAULT_CANDIDATES,
                 source=None) -> ExportFit:
    """Write `model` as `target` to `path` atomically and return what the file achieves.

    fov_deg : the region (full field of view, theta <= fov/2 inside the image) the export must
    hold over; None: the model's whole field of view (mrcal, calibkit, ocamcalib) or the largest
    region Kannala-Brandt holds over (opencv-fisheye). Refuses with CalibkitError, writing
    nothing, when the worst fit error over the region exceeds tol_px. source : how the files
    name the model they came from (default: from its provenance).
    """
    if target not in TARGETS:
        raise CalibkitError(f"unknown export target {target!r} (known: {', '.join(TARGETS)})")
    if target in ("calibkit", "ocamcalib") and fov_deg is not None:
        raise CalibkitError(f"{target} files hold the whole model: no field of view to choose")
    if source is not None and target not in ("calibkit", "ocamcalib"):
        model = model.with_provenance(model_path=str(source))  # named in the file's comments only
    text, fit = export_text(model, target, fov_deg=fov_deg, tol_px=tol_px, candidates=candidates)
    check_fit_region(target, fit)
    atomic.write_text(path, text)
    return fit
