"""OCamCalib exports: calib_results.txt, whose direct polynomial is calibkit's (exact to 15
digits); the fit error stated is that of the inverse polynomial (invpol) OCamCalib's
world2cam uses, evaluated on the numbers exactly as the file holds them.
"""

import numpy as np

from ..lens import ocam_np
from ..lens.files import to_ocamcalib_text
from .fit import ExportFit, errors, rad2fov, rms_max


def ocamcalib_fit(model, text, region, tol) -> ExportFit:
    """The error of OCamCalib's world2cam with the invpol exactly as written in `text`, over
    the whole region (the file has no field-of-view limit to state)."""
    rows = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    inv = np.array([float(t) for t in rows[1].split()[1:]])
    q, v = region.samples(region.theta_max, "eval")
    th, az, _ = ocam_np.off_axis(np.asarray(v, np.float64))
    rho = np.polynomial.polynomial.polyval(th - np.pi / 2, inv)   # OCamCalib: theta' = atan(z_ocam / |xy|)
    e = errors(ocam_np.sensor_to_pixel(model.params, model.order, rho[:, None] * az), q)
    rms, mx = rms_max(e)
    return ExportFit("ocamcalib", model.lensmodel, rad2fov(region.theta_max), rms, mx, mx <= tol,
                     f"direct polynomial exact (15 digits); error is OCamCalib's world2cam with invpol "
                     f"of degree {len(inv) - 1}", tol, e.size)


def ocamcalib_export(model, region, tol):
    """(calib_results.txt text, ExportFit)."""
    text = to_ocamcalib_text(model)
    return text, ocamcalib_fit(model, text, region, tol)
