"""Scenes of several objects (mi_msdi.assets.scene_file) and how instructions refer to them
(mi_msdi.planning.builtin.find_object)."""

import json
import math
import os

import numpy as np
import pytest
import trimesh

from mi_msdi.assets.objects import ObjectError
from mi_msdi.assets.scene_file import load_scene
from mi_msdi.planning.llm import make_plan
from mi_msdi.planning.plan import ObjectInfo, PlanError, SceneDescription
from mi_msdi.planning.refine import refine

ISSUE_SCENE = """objects:
  - {kind: chair, name: chair, position: [1.2, 2.0], yaw: 180}
  - {kind: table, name: table, position: [-1.2, 3.5]}
"""


def _write(tmp_path, text, name="scene.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def _scene(objects, instruction):
    return SceneDescription(instruction, objects=[ObjectInfo.from_object(o) for o in objects])


def test_the_issues_scene_loads_with_names_positions_and_yaw(tmp_path):
    chair, table = load_scene(_write(tmp_path, ISSUE_SCENE))
    assert (chair.name, chair.kind, table.name, table.kind) == ("chair", "chair", "table", "table")
    for o, (x, z) in ((chair, (1.2, 2.0)), (table, (-1.2, 3.5))):
        lo, hi = o.aabb
        assert np.allclose((lo + hi)[[0, 2]] / 2, (x, z), atol=0.15) and abs(lo[1]) < 1e-6  # on the floor there
    # yaw 180: the chair's seat opens the other way than an unturned chair's
    plain = load_scene(_write(tmp_path, "objects: [{kind: chair}]", "plain.yaml"))[0]
    assert np.dot(chair.seat_front(), plain.seat_front()) < -0.9
    js = _write(
        tmp_path, json.dumps({"objects": [{"kind": "box", "name": "red box", "colour": [0.8, 0.1, 0.1]}]}), "scene.json"
    )
    (box,) = load_scene(js)
    assert box.name == "red box" and ObjectInfo.from_object(box).colour == "red"


def test_a_mesh_entry_is_placed_scaled_turned_and_stood_on_the_floor(tmp_path):
    mesh = trimesh.creation.box((1.0, 0.4, 0.2))
    mesh.apply_translation((0.0, -1.0, 0.0))  # the file's origin is not at its base
    mesh.export(tmp_path / "plank.obj")
    (o,) = load_scene(_write(tmp_path, "objects: [{mesh: plank.obj, position: [2, 3], yaw: 90, scale: 2}]"))
    lo, hi = o.aabb
    assert o.name == "plank" and abs(lo[1]) < 1e-6 and hi[1] == pytest.approx(0.8, abs=1e-6)
    assert (hi - lo)[[0, 2]] == pytest.approx([0.4, 2.0], abs=1e-6)  # turned 90 degrees, twice the size
    assert np.allclose((lo + hi)[[0, 2]] / 2, (2.0, 3.0), atol=1e-6)


@pytest.mark.parametrize(
    "text, message",
    [
        ("objects: {kind: chair}", "a list 'objects'"),
        ("objects: []", "holds 0 entries"),
        ("objects: [chair]", "objects[0]: expected a mapping"),
        ("objects: [{kind: throne}]", "objects[0].kind: unknown kind 'throne'"),
        ("objects: [{kind: chair, ply: x.ply}]", "give exactly one of kind, mesh, ply"),
        ("objects: [{kind: chair, size: 2}]", "unknown key 'size'"),
        ("objects: [{kind: chair, position: [1, 2, 3]}]", "objects[0].position: expected a list of 2 numbers"),
        ("objects: [{kind: chair, position: [.nan, 2]}]", "objects[0].position"),
        ("objects: [{kind: chair, position: [1.0e+9, 2]}]", "outside [-50, 50]"),
        ("objects: [{kind: chair, yaw: north}]", "objects[0].yaw: expected a number"),
        ("objects: [{kind: chair, colour: [2, 0, 0]}]", "objects[0].colour"),
        ("objects: [{kind: chair, scale: 2}]", "procedural objects have their own size"),
        ("objects: [{kind: chair}, {kind: chair}]", "objects[1].name: two objects are named 'chair'"),
        ("objects: [{mesh: missing.obj}]", "missing.obj: object mesh not found"),
        ("objects: [" + ", ".join(["{kind: box, name: b%d}" % i for i in range(65)]) + "]", "holds 65 entries"),
        ("objects: [{kind: chair", "not a readable YAML"),
    ],
)
def test_a_bad_scene_file_is_one_line_naming_the_file_and_entry(tmp_path, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(ObjectError) as e:
        load_scene(path)
    msg = str(e.value)
    assert message in msg and len(msg.splitlines()) == 1
    assert "scene.yaml" in msg or "missing.obj" in msg
    with pytest.raises(ObjectError, match="scene file not found"):
        load_scene(str(tmp_path / "nope.yaml"))


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    text = """objects:
  - {kind: chair, name: chair_a, position: [1.5, 3.0]}
  - {kind: chair, name: chair_b, position: [-1.5, 3.0]}
  - {kind: box, name: box, position: [0.0, 5.0], colour: [0.8, 0.1, 0.1]}
  - {kind: table, name: desk, position: [0.0, 1.8]}
"""
    return load_scene(_write(tmp_path_factory.mktemp("room"), text))


@pytest.mark.parametrize(
    "instruction, target",
    [
        ("walk to the left chair", "chair_a"),  # facing +Z from the origin, left is +X
        ("walk to the right chair", "chair_b"),
        ("walk to the red box", "box"),
        ("walk to chair_b", "chair_b"),  # a name without an article
        ("sit on the chair_a", "chair_a"),
        ("walk to the desk", "desk"),
        ("walk to the blue box", "box"),  # a colour that fits no box does not narrow: the only box
        ("walk to the table", "desk"),  # its kind
    ],
)
def test_an_instruction_refers_to_one_object_of_a_room(room, instruction, target):
    plan = make_plan(_scene(room, instruction))
    traj = refine(plan, _scene(room, instruction))
    goal = next(o for o in room if o.name == target)
    lo, hi = goal.aabb
    end = traj.pelvis[-1, [0, 2]]
    assert np.linalg.norm(end - (lo + hi)[[0, 2]] / 2) < 1.2, (instruction, end)  # it went there
    others = [o for o in room if o.name != target]
    assert all(np.linalg.norm(end - (o.aabb[0] + o.aabb[1])[[0, 2]] / 2) > 0.6 for o in others)


@pytest.mark.parametrize(
    "instruction, message",
    [
        ("walk to the chair", "'the chair' matches 2 objects (chair_a, chair_b)"),
        ("walk to the sofa", "'the sofa' matches no object of the scene (objects: chair_a, chair_b, box, desk)"),
        ("walk to the desk and sit on the left chair", "'the desk' and 'the left chair' are two objects"),
    ],
)
def test_a_reference_that_fits_no_object_or_several_is_refused_naming_them(room, instruction, message):
    with pytest.raises(PlanError) as e:
        make_plan(_scene(room, instruction))
    assert message in str(e.value) and len(str(e.value).splitlines()) == 1


def test_the_walk_to_a_chair_detours_around_the_desk_in_the_way(room):
    """Every object of the scene is an obstacle: the desk stands between the start and the box."""
    scene = _scene(room, "walk to the red box")
    traj = refine(make_plan(scene), scene)
    desk = next(o for o in room if o.name == "desk")
    lo, hi = desk.aabb
    inside = [
        (lo[0] - 0.1 <= x <= hi[0] + 0.1) and (lo[2] - 0.1 <= z <= hi[2] + 0.1) for x, z in traj.pelvis[:, [0, 2]]
    ]
    assert not any(inside) and math.isfinite(float(traj.pelvis[-1, 2]))


def test_plan_and_generate_take_a_scene_file(tmp_path, capsys):
    from mi_msdi.cli import main
    from mi_msdi.pipeline.generate import GenerateOptions, scene_objects

    path = _write(tmp_path, ISSUE_SCENE)
    assert main(["plan", "sit on the chair", "--scene", path, "--out", str(tmp_path / "p")]) == 0
    saved = json.loads((tmp_path / "p" / "plan.json").read_text())
    assert [o["name"] for o in saved["scene"]["objects"]] == ["chair", "table"]
    assert [o.name for o in scene_objects(GenerateOptions("sit on the chair", scene=path))] == ["chair", "table"]
    with pytest.raises(ValueError, match="at most one of object, object_mesh, object_ply, scene"):
        GenerateOptions("sit on the chair", scene=path, object="box").validate()
    assert main(["generate", "sit on the chair", "--scene", path, "--object", "box", "--out", str(tmp_path / "g")]) == 2
    assert "at most one of --object, --object-mesh, --object-ply, --scene" in capsys.readouterr().err


def test_a_reference_ends_at_punctuation_and_before_a_verb_that_is_also_a_noun(tmp_path):
    """'walk to the platform, step onto it': "step" is a verb here, not "the platform step" (an
    object called step) — it was refused so; the same without the comma; the whole plan is made."""
    from mi_msdi.planning.builtin import find_object

    objs = load_scene(_write(tmp_path, "objects: [{kind: platform, position: [0, 3]}, {kind: box, position: [3, 0]}]"))
    for text in (
        "walk to the platform, step onto it and turn around",
        "walk to the platform step onto it",
        "walk to the platform; step up. Then turn around",
    ):
        assert find_object(text, _scene(objs, text)).name == "platform", text
    assert make_plan(_scene(objs, "walk to the platform, step onto it and turn around")).turn_deg == pytest.approx(180)


ROOM_XML = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scenes", "room.xml")


def test_a_mitsuba_scene_xml_gives_its_meshes_as_objects_named_by_id_and_coloured_by_bsdf(tmp_path, capsys):
    """scenes/room.xml: a PLY table and a cube placed by their to_world, the floor rectangle, a
    sensor and an emitter; the two meshes are the objects (Mitsuba's own reader), the rest left out;
    plan and generate take the file as --scene."""
    from mi_msdi.cli import main
    from mi_msdi.pipeline.generate import GenerateOptions, scene_objects
    from mi_msdi.render.scene_xml import load_any_scene

    objs = {o.name: o for o in load_any_scene(ROOM_XML, count=500)}
    assert sorted(objs) == ["box", "table"]
    lo, hi = objs["box"].aabb
    np.testing.assert_allclose(lo, [0.75, 0.0, 2.25], atol=1e-5)  # the unit cube scaled by 0.25, lifted 0.25
    np.testing.assert_allclose(hi, [1.25, 0.5, 2.75], atol=1e-5)
    assert objs["table"].top_height == pytest.approx(0.75, abs=1e-3)
    assert (objs["table"].aabb[0] + objs["table"].aabb[1])[[0, 2]] / 2 == pytest.approx([-1.2, 3.5], abs=1e-3)
    assert objs["box"].color == pytest.approx((0.7, 0.2, 0.15)) and len(objs["box"].gaussians) == 500
    assert sorted(o.name for o in scene_objects(GenerateOptions("walk to the box", scene=ROOM_XML))) == ["box", "table"]
    assert main(["plan", "walk to the red box", "--scene", ROOM_XML, "--out", str(tmp_path / "p")]) == 0
    saved = json.loads((tmp_path / "p" / "plan.json").read_text())
    end = saved["pelvis"][-1]
    assert math.dist((end[0], end[2]), (1.0, 2.5)) < 1.0  # walks to the box, not the table


@pytest.mark.parametrize(
    "text, message",
    [
        (None, "scene file not found"),
        ("<scene version='3.0.0'><shape type='cube'>", "Mitsuba cannot load this scene"),
        ("<scene version='3.0.0'><shape type='nonesuch'/></scene>", "Mitsuba cannot load this scene"),
        (
            "<scene version='3.0.0'><shape type='rectangle'><transform name='to_world'><rotate x='1' angle='-90'/>"
            "</transform></shape><shape type='sphere'/>"
            "<shape type='cube'><transform name='to_world'><scale value='2'/><translate y='-2'/></transform></shape>"
            "</scene>",
            "no mesh objects in this scene",
        ),
    ],
)
def test_a_bad_scene_xml_is_one_line_naming_the_file(tmp_path, text, message):
    from mi_msdi.render.scene_xml import load_xml_scene

    path = tmp_path / "room.xml"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ObjectError, match=message) as e:
        load_xml_scene(str(path))
    assert str(e.value).startswith(str(path)) and "\n" not in str(e.value)
