import numpy as np
import pytest

from mi_msdi.render.images import (
    contact_sheet,
    linear_to_srgb,
    read_exr,
    srgb_to_linear,
    write_exr,
    write_png,
    write_video,
)


def test_srgb_against_reference_values():
    # IEC 61966-2-1 reference points
    lin = np.array([0.0, 0.0031308, 0.214041, 0.5, 1.0])
    np.testing.assert_allclose(linear_to_srgb(lin), [0.0, 0.04045, 0.5, 0.735357, 1.0], atol=1e-5)
    np.testing.assert_allclose(srgb_to_linear(linear_to_srgb(lin)), lin, atol=1e-6)


@pytest.mark.parametrize("half", [False, True])
def test_exr_round_trip_with_alpha_and_depth(tmp_path, half):
    rng = np.random.default_rng(0)
    img = rng.random((12, 10, 5)).astype(np.float32) * 4
    write_exr(str(tmp_path / "x.exr"), img, half=half)
    ch = read_exr(str(tmp_path / "x.exr"))
    assert set(ch) == {"R", "G", "B", "A", "depth"}
    for i, n in enumerate(["R", "G", "B", "A", "depth"]):
        expected = img[..., i].astype(np.float16).astype(np.float32) if half else img[..., i]
        np.testing.assert_array_equal(ch[n].astype(np.float32), expected)


def test_png_and_video(tmp_path):
    import imageio.v3 as iio

    img = np.zeros((8, 8, 4), np.float32)
    img[..., 0] = 0.2158605  # sRGB 0.502 = 128/255
    img[..., 3] = 1
    write_png(str(tmp_path / "a.png"), img)
    back = iio.imread(tmp_path / "a.png")
    assert back.shape == (8, 8, 4) and back[0, 0, 0] == 128 and back[0, 0, 3] == 255
    write_video(str(tmp_path / "v.mp4"), [img[..., :3]] * 5, fps=20)
    assert (tmp_path / "v.mp4").stat().st_size > 100
    assert not list(tmp_path.glob(".tmp-*"))
    sheet = contact_sheet([img] * 3, columns=2)
    assert sheet.shape == (16, 16, 4)
