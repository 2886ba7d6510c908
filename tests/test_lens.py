"""The contract every lens model meets: round trips, gradients, out-of-FOV flags,
files. Tolerances: the exact path is a bracketed root polished by Newton, so
it is limited by float64 (1e-6 px is 1e3 x above that floor); the fast path is
held to the bound measured and stored when the model was made."""

import json
import math

import numpy as np
import pytest

from calibkit._jax import jax, jnp
from calibkit.errors import CalibkitError
from calibkit.lens import gauge, layout, load_model, make_model, ocam, ocam_np, save_model, save_ocamcalib
from calibkit.lens.files import from_ocamcalib_text, model_to_dict, to_ocamcalib_text


def lens_pixels(m, n=60, inset=0.0):
    """(n*n, 2) pixels over the image, `inset` (a fraction) in from its edges."""
    w, h = m.image_size
    x, y = np.meshgrid(np.linspace(-0.5 + inset * w, w - 0.5 - inset * w, n),
                       np.linspace(-0.5 + inset * h, h - 0.5 - inset * h, n))
    return np.stack([x.ravel(), y.ravel()], 1)


def test_round_trip_exact_and_fast(lens):
    q = lens_pixels(lens)
    rays, ok, _ = lens.cam2world_checked(q, trusted=False)
    assert ok.all(), "every pixel of the image lies in the valid region of these lenses"
    assert np.allclose(np.linalg.norm(rays, axis=1), 1.0)
    for depth in (0.05, 1.0, 40.0):  # projection must not depend on the distance
        qe, oke, _ = lens.world2cam_checked(rays * depth, exact=True, trusted=False)
        assert oke.all()
        assert np.max(np.linalg.norm(qe - q, axis=1)) < 1e-6
    qf = lens.world2cam(rays)
    err = np.max(np.linalg.norm(qf - q, axis=1))
    assert lens.fast_error_px < 0.01
    assert err <= lens.fast_error_px * 1.01 + 1e-9


def test_field_of_view_is_measured_and_flagged(lens):
    th = lens.theta_max
    az = np.linspace(0, 2 * np.pi, 7)
    inside = np.stack([np.sin(th - 1e-3) * np.cos(az), np.sin(th - 1e-3) * np.sin(az), np.full(7, np.cos(th - 1e-3))], 1)
    outside = np.stack([np.sin(th + 1e-3) * np.cos(az), np.sin(th + 1e-3) * np.sin(az), np.full(7, np.cos(th + 1e-3))], 1)
    for exact in (True, False):
        qi, oki, _ = lens.world2cam_checked(inside, exact=exact, trusted=False)
        qo, oko, _ = lens.world2cam_checked(outside, exact=exact, trusted=False)
        assert oki.all() and np.isfinite(qi).all()
        assert not oko.any() and np.isnan(qo).all()
    # the origin has no direction; straight behind a lens narrower than 360 degrees neither
    q0, ok0, _ = lens.world2cam_checked(np.array([[0.0, 0, 0], [0, 0, -1.0]]), trusted=False)
    assert not ok0.any() and np.isnan(q0).all()
    # a pixel beyond the valid radius gives no ray
    far = lens.center + 3 * lens.rho_max * np.array([1.0, 0.0])
    v, ok, _ = lens.cam2world_checked(far[None], trusted=False)
    assert not ok[0] and np.isnan(v).all()


def test_beyond_180_degrees():
    m = make_model("ocam4", np.array([250.0, -3e-3, 0, 0, 320.2, 240.7, 1, 0, 0]), (640, 480))
    assert m.fov_deg > 200
    behind = np.array([[1.0, 0.2, -0.3], [-0.4, -1.0, -0.2]])  # z < 0: behind the lens plane
    q, ok, _ = m.world2cam_checked(behind, exact=True, trusted=False)
    assert ok.all()
    back = m.cam2world(q)
    assert np.allclose(back, behind / np.linalg.norm(behind, axis=1, keepdims=True), atol=1e-9)


def _fd_jacobian(f, x, h):
    cols = []
    for k in range(x.size):
        d = np.zeros_like(x)
        d[k] = h[k]
        cols.append((np.asarray(f(x + d)) - np.asarray(f(x - d))) / (2 * h[k]))
    return np.stack(cols, -1)


def test_gradients_match_finite_differences(lens):
    o = lens.order
    prm = np.asarray(lens.params)
    rng = np.random.default_rng(7)
    q = lens_pixels(lens, 5, inset=0.02)  # inside: finite differences must not cross the FOV edge
    p = lens.cam2world(q) * rng.uniform(0.5, 2.0, (len(q), 1))
    w2c = jax.jit(lambda pr, pts: ocam.world2cam(pr, o, pts.reshape(-1, 3), lens.rho_max, lens.theta_max)[0].ravel())
    c2w = jax.jit(lambda pr: ocam.cam2world(pr, o, jnp.asarray(q))[0].ravel())
    cases = [(lambda pr: w2c(pr, jnp.asarray(p)), prm), (c2w, prm),
             (lambda pts: w2c(jnp.asarray(prm), pts), p.ravel())]
    for f, x in cases:
        J = np.asarray(jax.jit(jax.jacfwd(f))(jnp.asarray(x)))
        # steps that move the output by ~1e-4 (px or ray units): linear regime,
        # far above rounding, so central differences are good to ~1e-7 relative
        h = 1e-4 / np.maximum(np.max(np.abs(J), axis=0), 1e-12)
        Jfd = _fd_jacobian(lambda v: f(jnp.asarray(v)), x, h)
        scale = np.max(np.abs(Jfd), axis=0) + 1e-12
        assert np.max(np.abs(J - Jfd) / scale) < 1e-5


@pytest.mark.parametrize("order", layout.ORDERS)
def test_layout_positions_are_the_named_parameters(order):
    names, xi_names = layout.params_info(order), layout.intrinsics_info(order)
    p = np.arange(layout.n_params(order), dtype=float) + 10.0  # each number tells where it came from
    i, j = layout.params_index(order), layout.intrinsics_index(order)
    assert len(names) == i.size and len(xi_names) == j.size == i.size - 1 and j.d is None
    for ix, info in ((i, names), (j, xi_names)):
        assert info[ix.poly] == ["a0"] + [f"a{k}" for k in range(2, order + 1)]
        assert [info[ix.cx], info[ix.cy], info[ix.c], info[ix.e]] == ["cx", "cy", "c", "e"]
        assert info[ix.centre] == ["cx", "cy"]
    assert names[i.d] == "d"
    assert layout.a0(p) == p[names.index("a0")]
    assert list(layout.centre(p, order)) == [p[names.index(n)] for n in ("cx", "cy")]
    assert list(layout.cde(p, order)) == [p[names.index(n)] for n in ("c", "d", "e")]
    coef = layout.poly_coefficients(p, order)
    assert len(coef) == order + 1 and coef[1] == 0.0 and list(layout.poly_of_coefficients(coef)) == list(layout.poly(p, order))
    r = 1.7  # each coefficient multiplies its power of rho
    g = sum(a * r ** k for a, k in zip(layout.poly(p, order), layout.poly_exponents(order)))
    assert g == pytest.approx(np.polynomial.polynomial.polyval(r, coef), rel=1e-15)
    assert np.array_equal(layout.pack(layout.poly(p, order), layout.centre(p, order), layout.cde(p, order)), p)
    # the gauge by name: d is e, every other intrinsic is its parameter
    xi = gauge.reduced_params(p, order)
    assert [xi[xi_names.index(n)] for n in xi_names] == [p[names.index(n)] for n in xi_names]
    full = gauge.full_params(xi, order)
    assert full[i.d] == full[i.e] == p[i.e] and np.array_equal(np.delete(full, i.d), np.delete(p, i.d))


def test_jax_and_numpy_models_agree(lens):
    # lens.ocam (what the calibration differentiates) and lens.ocam_np (what a CameraModel
    # projects with) read the parameters through the one layout: any disagreement is a bug
    q = lens_pixels(lens, 20)
    prm = np.asarray(lens.params)
    v_np, ok_np = ocam_np.cam2world(prm, lens.order, q, lens.rho_max)
    v_jx, ok_jx = ocam.cam2world(jnp.asarray(prm), lens.order, jnp.asarray(q), lens.rho_max)
    assert np.array_equal(ok_np, np.asarray(ok_jx)) and np.max(np.abs(v_np - np.asarray(v_jx))) < 1e-14
    q_np, _ = ocam_np.world2cam(prm, lens.order, v_np, lens.rho_max, lens.theta_max)
    q_jx, _ = ocam.world2cam(jnp.asarray(prm), lens.order, jnp.asarray(v_np), lens.rho_max, lens.theta_max)
    assert np.max(np.abs(q_np - np.asarray(q_jx))) < 1e-9


def test_inputs_are_not_mutated(lens):
    q = lens_pixels(lens, 4)
    q0 = q.copy()
    rays = lens.cam2world(q)
    r0 = rays.copy()
    lens.world2cam(rays)
    assert np.array_equal(q, q0) and np.array_equal(rays, r0, equal_nan=True)


def test_invalid_lenses_are_refused():
    with pytest.raises(ValueError, match="a0"):
        make_model("ocam4", np.array([-300.0, 0, 0, 0, 500, 400, 1, 0, 0]), (1000, 800))
    with pytest.raises(ValueError, match="increasing"):
        # g grows so fast that theta turns back almost at once
        make_model("ocam2", np.array([300.0, 5.0, 500, 400, 1, 0, 0]), (1000, 800))
    with pytest.raises(ValueError, match="unknown lens model"):
        make_model("ocam9", np.zeros(14), (10, 10))


def test_json_round_trip(lens, tmp_path):
    path = save_model(lens, tmp_path / "m.json")
    m = load_model(path)
    assert m.lensmodel == lens.lensmodel and m.image_size == lens.image_size
    assert np.array_equal(m.params, lens.params) and np.array_equal(m.inverse, lens.inverse)
    q = lens_pixels(lens, 9)
    assert np.allclose(m.world2cam(lens.cam2world(q)), q, atol=0.01)


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(version=99), "version 99 unknown"),
    (lambda d: d.pop("params"), "missing field 'params'"),
    (lambda d: d["params"].__setitem__(1, float("nan")), "NaN"),
    # a2 > 0 so large that theta turns back well inside the image
    (lambda d: d["params"].__setitem__(1, 50 * abs(d["params"][0]) / d["field_of_view"]["rho_max_px"] ** 2),
     "does not describe one lens"),
    (lambda d: d.update(lensmodel="kb4"), "unknown lens model"),
    # derived data must be what the params give: a0 edited by hand leaves a stale inverse
    (lambda d: d["params"].__setitem__(0, d["params"][0] * 1.1), "inverse|field_of_view"),
    (lambda d: d["field_of_view"].update(theta_max_rad=3.0), "field_of_view.theta_max_rad"),
    (lambda d: d["field_of_view"].update(fov_deg=343.8), "field_of_view.fov_deg"),
    (lambda d: d["inverse"].update(max_error_px=1e-9), "inverse.max_error_px"),
    (lambda d: d["inverse"]["coefficients"].__setitem__(0, d["inverse"]["coefficients"][0] + 0.5),
     "inverse.max_error_px"),
    (lambda d: d["params"].__setitem__(-3, 0.0) or d["params"].__setitem__(-2, 0.0)
     or d["params"].__setitem__(-1, 0.0), "singular"),
    (lambda d: d.update(provenance="yesterday"), "'provenance' must be an object"),
    (lambda d: d.update(params_stdev=[-1.0] * len(d["params"])), "standard deviation is >= 0"),
    (lambda d: d.update(image_size=[640.5, 480]), "two positive integers"),
    (lambda d: d.update(image_size=[0, 480]), "two positive integers"),
    (lambda d: d.update(image_size=[True, 480]), "two positive integers"),
    (lambda d: d.update(order=d["order"] + 1), "field 'order'"),
])
def test_json_validation(lens, tmp_path, edit, message):
    d = model_to_dict(lens)
    edit(d)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(CalibkitError, match=message) as e:
        load_model(p)
    assert "\n" not in str(e.value)


def test_load_model_tells_formats_apart(lens, tmp_path):
    a = save_model(lens, tmp_path / "a.whatever")
    b = save_ocamcalib(lens, tmp_path / "calib_results.txt")
    ma, mb = load_model(a), load_model(b)
    q = lens_pixels(lens, 7)
    assert np.allclose(ma.cam2world(q), mb.cam2world(q), atol=1e-12)
    (tmp_path / "junk.txt").write_text("hello\n")
    with pytest.raises(CalibkitError, match="neither"):
        load_model(tmp_path / "junk.txt")
    with pytest.raises(CalibkitError, match="no such model file"):
        load_model(tmp_path / "missing.json")
