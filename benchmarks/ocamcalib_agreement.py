"""calibkit against ports of OCamCalib's C cam2world / world2cam (tests/test_ocamcalib.py),
on every pixel, with no shift anywhere: the figures behind the OCamCalib centre convention.

Run from the repository root: .venv/bin/python benchmarks/ocamcalib_agreement.py
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests import test_ocamcalib as T  # noqa: E402  (the ports live with their tests)

from calibkit.lens.files import _ocam_invpol, from_ocamcalib_text, to_ocamcalib_text  # noqa: E402


def main():
    m = from_ocamcalib_text(T.V3_FILE)
    o = T._parse(T.V3_FILE)
    q = T._every_pixel(*m.image_size)
    ours, ok, _ = m.cam2world_checked(q, trusted=False)
    ref = T._to_ocam_frame(T._c_cam2world(o, q[:, 1], q[:, 0]))
    print(f"a v3.0 calib_results.txt, {m.image_size[0]}x{m.image_size[1]}: cam2world over {ok.sum()} of {len(q)} "
          f"pixels, worst angle to OCamCalib's C cam2world {np.degrees(np.max(T._angle(ours[ok], ref[ok]))) * 3600:.2e} arcsec")
    for order in (4, 2):
        lens = T._lens(order)
        text = to_ocamcalib_text(lens)
        oo = T._parse(text)
        coef, bound = _ocam_invpol(lens)
        q = T._every_pixel(*lens.image_size)
        rays, ok, _ = lens.cam2world_checked(q, trusted=False)
        qc = T._c_world2cam(oo, T._to_ocam_frame(rays[ok]))[:, ::-1]
        err = np.linalg.norm(qc - q[ok], axis=1)
        back = from_ocamcalib_text(text)
        print(f"ocam{order} exported: OCamCalib's C world2cam (inverse polynomial of degree {len(coef) - 1}) against "
              f"calibkit's pixels over {ok.sum()} pixels: worst {err.max():.2e} px (the writer's bound {bound:.2e} px); "
              f"re-import equal to the bit: {np.array_equal(back.params, lens.params)}")


if __name__ == "__main__":
    main()
