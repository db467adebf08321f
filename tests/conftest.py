import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared")
FIXTURES = os.path.join(SHARED, "fixtures")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import mi_msdi  # noqa: E402,F401  (selects the variant and registers plugins)


@pytest.fixture(scope="session")
def fixture_dir():
    if not os.path.isdir(FIXTURES):
        pytest.skip(f"shared fixtures not found at {FIXTURES} (they live in ../shared/fixtures)")
    return FIXTURES


@pytest.fixture(scope="session")
def train_ply(fixture_dir):
    path = os.path.join(fixture_dir, "gaussians", "train-1000.ply")
    if not os.path.isfile(path):
        pytest.skip(f"{path} missing")
    return path


@pytest.fixture(scope="session")
def mannequin():
    from mi_msdi.body.models import MannequinBody

    return MannequinBody()


@pytest.fixture(scope="session")
def smplx_file(tmp_path_factory):
    from synthetic_smplx import make_smplx_npz

    d = tmp_path_factory.mktemp("smplx")
    return make_smplx_npz(d / "SMPLX_NEUTRAL.npz")


@pytest.fixture(params=["llvm_ad_rgb"])
def variant(request):
    """Variant fixture in Mitsuba's style (CPU here; cuda_ad_rgb is added when available)."""
    import mitsuba as mi

    mi_msdi.set_variant(request.param)
    return mi.variant()
