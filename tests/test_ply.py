import numpy as np
import pytest
import torch

from mi_msdi.assets.gaussians import GaussianCloud, read_ply, write_ply
from mi_msdi.assets.ply import PLYError, read_vertices, write_vertices


def test_fixture_matches_mitsuba_decoding(train_ply, variant):
    import mitsuba as mi

    cloud = read_ply(train_ply)
    assert len(cloud) == 1000 and cloud.degree == 3
    scene = mi.load_dict({"type": "scene", "e": {"type": "ellipsoids", "filename": train_ply}})
    p = mi.traverse(scene)
    data = np.array(p["e.data"]).reshape(-1, 10)
    np.testing.assert_allclose(cloud.means.numpy(), data[:, :3], rtol=0, atol=0)
    np.testing.assert_allclose(cloud.scales.numpy(), data[:, 3:6], rtol=2e-6, atol=1e-12)
    q = cloud.quats.numpy()
    np.testing.assert_allclose(np.concatenate([q[:, 1:], q[:, :1]], 1), data[:, 6:10], rtol=0, atol=2e-7)
    np.testing.assert_allclose(cloud.opacities.numpy(), np.array(p["e.opacities"]).reshape(-1), rtol=2e-6, atol=1e-7)
    sh = np.array(p["e.sh_coeffs"]).reshape(1000, -1)
    np.testing.assert_array_equal(cloud.sh.numpy().reshape(1000, -1), sh)


def test_round_trip_is_bit_exact(train_ply, tmp_path):
    out = tmp_path / "copy.ply"
    cloud = read_ply(train_ply)
    write_ply(cloud, out)
    a, b = read_vertices(train_ply), read_vertices(out)
    assert a.dtype.names == b.dtype.names
    for n in a.dtype.names:
        np.testing.assert_array_equal(a[n].view(np.uint32), b[n].view(np.uint32), err_msg=n)
    again = read_ply(out)
    for f in ("means", "quats", "scales", "opacities", "sh"):
        assert torch.equal(getattr(cloud, f), getattr(again, f)), f


def test_modified_cloud_writes_new_values(train_ply, tmp_path):
    cloud = read_ply(train_ply)
    cloud.scales = cloud.scales * 2
    write_ply(cloud, tmp_path / "m.ply")
    back = read_ply(tmp_path / "m.ply")
    np.testing.assert_allclose(back.scales.numpy(), cloud.scales.numpy(), rtol=1e-6)
    np.testing.assert_allclose(back.opacities.numpy(), cloud.opacities.numpy(), rtol=1e-5, atol=1e-6)


def test_reads_file_without_normals(train_ply, tmp_path):
    v = read_vertices(train_ply)
    keep = [n for n in v.dtype.names if n not in ("nx", "ny", "nz")]
    stripped = np.empty(len(v), dtype=[(n, "<f4") for n in keep])
    for n in keep:
        stripped[n] = v[n]
    path = tmp_path / "gsplat.ply"
    write_vertices(path, stripped)
    a, b = read_ply(train_ply), read_ply(path)
    assert torch.equal(a.means, b.means) and torch.equal(a.sh, b.sh)
    write_ply(b, tmp_path / "with_normals.ply")
    assert {"nx", "ny", "nz"} <= set(read_vertices(tmp_path / "with_normals.ply").dtype.names)


def test_extras_round_trip(tmp_path):
    n = 5
    c = GaussianCloud(
        torch.randn(n, 3),
        torch.nn.functional.normalize(torch.randn(n, 4), dim=-1),
        torch.rand(n, 3) + 0.1,
        torch.rand(n) * 0.8 + 0.1,
        torch.randn(n, 1, 3),
        extras={"bind_face": np.arange(n, dtype=np.int32), "bind_bary": np.random.rand(n, 3).astype(np.float32)},
    )
    write_ply(c, tmp_path / "x.ply")
    b = read_ply(tmp_path / "x.ply")
    np.testing.assert_array_equal(b.extras["bind_face"], c.extras["bind_face"])
    np.testing.assert_array_equal(b.extras["bind_bary"], c.extras["bind_bary"])
    assert b.degree == 0


def _corrupt(tmp_path, train_ply, edit):
    blob = open(train_ply, "rb").read()
    path = tmp_path / "bad.ply"
    path.write_bytes(edit(blob))
    return path


@pytest.mark.parametrize(
    "edit,message",
    [
        (lambda b: b[: len(b) // 2], "truncated"),
        (lambda b: b"garbage" + b, "not a PLY"),
        (lambda b: b.replace(b"end_header", b"end_hexder"), "end_header"),
        (lambda b: b.replace(b"property float opacity", b"property float opacitx"), "opacity"),
        (lambda b: b.replace(b"binary_little_endian", b"binary_middle_endian"), "format"),
    ],
)
def test_bad_files_give_clear_errors(tmp_path, train_ply, edit, message):
    path = _corrupt(tmp_path, train_ply, edit)
    with pytest.raises(PLYError, match=message) as e:
        read_ply(path)
    assert str(path) in str(e.value)


def test_nan_and_missing_and_degree(tmp_path, train_ply):
    v = read_vertices(train_ply)
    v["scale_1"][7] = np.nan
    write_vertices(tmp_path / "nan.ply", v)
    with pytest.raises(PLYError, match=r"'scale_1'.*NaN.*vertex 7"):
        read_ply(tmp_path / "nan.ply")
    with pytest.raises(PLYError, match="no such file"):
        read_ply(tmp_path / "missing.ply")
    # degree 4: 3*(25-1) = 72 f_rest properties
    n = 3
    fields = [(c, "<f4") for c in ("x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2")]
    fields += [(f"f_rest_{i}", "<f4") for i in range(72)]
    fields += [("opacity", "<f4")] + [(f"scale_{i}", "<f4") for i in range(3)] + [(f"rot_{i}", "<f4") for i in range(4)]
    d = np.zeros(n, dtype=fields)
    d["rot_0"] = 1
    write_vertices(tmp_path / "deg4.ply", d)
    with pytest.raises(PLYError, match="degree 4"):
        read_ply(tmp_path / "deg4.ply")


def test_bound_ply_loads_in_mitsubas_ellipsoids(tmp_path, mannequin, variant):
    """A PLY with the binding as extra properties (what `mi-msdi bind` writes) stays loadable by
    Mitsuba's own ellipsoids loader (it needs scale_*/rot_* as the last seven properties)."""
    import mitsuba as mi

    from mi_msdi.assets.gaussians import read_ply, write_ply
    from mi_msdi.assets.human import GaussianHuman

    cloud = GaussianHuman.create("procedural", mannequin, count=300, seed=0).cloud
    assert {"bind_face", "bind_bary"} <= set(cloud.extras)
    path = tmp_path / "bound.ply"
    write_ply(cloud, path)
    shape = mi.load_dict({"type": "ellipsoids", "filename": str(path)})
    data = np.array(mi.traverse(shape)["data"]).reshape(-1, 10)
    np.testing.assert_allclose(data[:, :3], cloud.means.numpy(), atol=1e-6)
    back = read_ply(path)
    np.testing.assert_array_equal(back.extras["bind_face"], cloud.extras["bind_face"])
