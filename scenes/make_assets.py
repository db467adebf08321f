"""Regenerate the small mesh assets the scene XML files reference (``python scenes/make_assets.py``).

table.ply: mi_msdi's procedural table (1.2 x 0.7 m top at 0.75 m), centred at x=z=0 on y=0,
exported without vertex normals (Mitsuba then uses flat face normals, as the boxes need).
"""

import os

import trimesh

from mi_msdi.assets.objects import furniture_mesh

HERE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "assets")

if __name__ == "__main__":
    os.makedirs(HERE, exist_ok=True)
    mesh = furniture_mesh("table")
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    data = trimesh.exchange.ply.export_ply(mesh, encoding="binary", include_attributes=False,
                                           vertex_normal=False)
    with open(os.path.join(HERE, "table.ply"), "wb") as f:
        f.write(data)
    print("wrote", os.path.join(HERE, "table.ply"), len(mesh.vertices), "vertices")
