import os
from pathlib import Path

import numpy as np
import pytest

SHARED_SESSIONS = Path(__file__).resolve().parents[2] / "shared" / "sessions"


def real_session(name):
    """Path of a real session in ../shared/sessions, or skip with the reason."""
    p = SHARED_SESSIONS / name
    if not p.is_dir():
        pytest.skip(f"{p} not found: real-data tests need ../shared/sessions beside the checkout")
    return p


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory, monkeypatch):
    # corner caches of the read-only shared sessions go to a per-run folder
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path_factory.getbasetemp() / "xdg-cache"))
    monkeypatch.setenv("CALIBKIT_JAX_CACHE", os.environ.get("CALIBKIT_JAX_CACHE",
                                                            str(Path.home() / ".cache" / "calibkit" / "jax")))


# Lens models every contract test runs against: (name, lensmodel, params, image size)
LENSES = [
    # a 1032x778 fisheye close to OCamCalib's Fisheye1 sample (fitted by calibkit)
    ("fisheye1-like", "ocam4", [337.4, -1.1795e-3, 1.1619e-6, -2.7098e-9, 543.6, 377.7, 0.99902, -3.98e-4, -3.98e-4]),
    # beyond 180 degrees: g(rho) crosses zero inside the image
    ("wide-240", "ocam4", [250.0, -3e-3, 0.0, 0.0, 320.2, 240.7, 1.0, 0.0, 0.0]),
    # low order, narrower lens, non-symmetric affine as OCamCalib files may have
    ("narrow-ocam2", "ocam2", [600.0, -2.0e-4, 400.5, 300.5, 1.003, 0.002, -0.001]),
    ("ocam6", "ocam6", [300.0, -1.0e-3, 2.0e-7, -5.0e-10, 1.0e-13, -1.0e-16, 512.0, 384.0, 1.0, 1e-4, 1e-4]),
]
SIZES = {"fisheye1-like": (1032, 778), "wide-240": (640, 480), "narrow-ocam2": (800, 600), "ocam6": (1024, 768)}


@pytest.fixture(scope="session", params=[lens[0] for lens in LENSES])
def lens(request):
    from calibkit.lens import make_model
    name, lensmodel, params = next(le for le in LENSES if le[0] == request.param)
    return make_model(lensmodel, np.array(params), SIZES[name])
