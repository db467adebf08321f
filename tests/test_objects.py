import numpy as np
import pytest
import torch
import trimesh

from mi_msdi.assets.gaussians import write_ply
from mi_msdi.assets.objects import FURNITURE, ObjectError, load_gaussian_object, load_mesh_object, procedural_object


@pytest.mark.parametrize("kind", sorted(FURNITURE))
def test_furniture_rests_on_floor(kind):
    obj = procedural_object(kind, position=(1.0, 0.0, 2.0))
    lo, hi = obj.aabb
    assert abs(lo[1]) < 1e-6 and hi[1] > 0.1
    assert lo[0] < 1.0 < hi[0] and lo[2] < 2.0 < hi[2]
    pts, n = obj.surface_points(2000)
    assert pts.shape == n.shape and np.allclose(np.linalg.norm(n, axis=1), 1, atol=1e-5)
    # outward normals: every part has positive signed volume
    assert all(part.volume > 0 for part in obj.mesh.split(only_watertight=False))
    g = obj.gaussians.means.numpy()
    assert (g.min(0) > lo - 0.01).all() and (g.max(0) < hi + 0.01).all()


def test_table_dimensions():
    t = procedural_object("table")
    assert abs(t.top_height - 0.75) < 1e-6
    assert np.allclose(t.footprint()[2] - t.footprint()[0], [1.2, 0.7])


def test_unknown_object():
    with pytest.raises(ObjectError, match="unknown object 'tabel'"):
        procedural_object("tabel")


def test_user_mesh_with_to_world(tmp_path):
    box = trimesh.creation.box(extents=(1, 1, 1))
    for ext in ("obj", "stl", "ply", "glb"):
        path = tmp_path / f"box.{ext}"
        box.export(path)
        T = np.eye(4)
        T[:3, 3] = (0, 0.5, 3)
        obj = load_mesh_object(str(path), to_world=T)
        lo, hi = obj.aabb
        np.testing.assert_allclose(lo, [-0.5, 0, 2.5], atol=1e-5)
    with pytest.raises(ObjectError, match="not found"):
        load_mesh_object(str(tmp_path / "none.obj"))
    (tmp_path / "broken.obj").write_text("this is not an obj\n")
    with pytest.raises(ObjectError, match="broken.obj"):
        load_mesh_object(str(tmp_path / "broken.obj"))


def test_user_gaussian_ply_with_to_world(tmp_path):
    src = procedural_object("box")
    write_ply(src.gaussians, tmp_path / "box.ply")
    T = np.diag([2.0, 2.0, 2.0, 1.0])
    T[:3, 3] = (1, 0, 0)
    obj = load_gaussian_object(str(tmp_path / "box.ply"), to_world=T)
    torch.testing.assert_close(
        obj.gaussians.means, src.gaussians.means * 2 + torch.tensor([1.0, 0, 0]), atol=1e-5, rtol=0
    )
    torch.testing.assert_close(obj.gaussians.scales, src.gaussians.scales * 2, atol=1e-6, rtol=1e-5)
    assert obj.mesh is None and obj.aabb[1][1] > 0.9
    with pytest.raises(ObjectError, match="rotation, uniform scale"):
        load_gaussian_object(str(tmp_path / "box.ply"), to_world=np.diag([1.0, 2.0, 1.0, 1.0]))
