import dataclasses
import json
import math
import threading
import time
from http.server import BaseHTTPRequestHandler, HTTPServer

import numpy as np
import pytest
import torch

from mi_msdi.assets.objects import procedural_object
from mi_msdi.planning.builtin import parse_distance, plan_builtin
from mi_msdi.planning.llm import LLMConfig, LLMPlanner, make_plan
from mi_msdi.planning.plan import ObjectInfo, PlanError, SceneDescription, extract_json, parse_plan
from mi_msdi.planning.refine import GAITS, inflated_rects, point_in_rect, refine


def scene_with(instruction, kind="table", pos=(0.0, 2.0), start=(0.0, 0.0)):
    obj = procedural_object(kind, position=(pos[0], 0.0, pos[1]))
    return SceneDescription(instruction, start, 0.0, [ObjectInfo.from_object(obj)])


def _inside_any(traj, scene, radius=0.3, skip=()):
    rects = inflated_rects(scene, radius, set(skip))
    return [p for p in traj.pelvis[:, [0, 2]] if any(point_in_rect(p, r) for r in rects)]


def test_paper_example_detours_and_ends_four_metres_away():
    scene = scene_with("walk four meters toward a table two meters away")
    traj = refine(plan_builtin(scene), scene)
    assert not _inside_any(traj, scene)  # never enters the inflated footprint
    end = traj.pelvis[-1, [0, 2]]
    assert np.linalg.norm(end - np.array(scene.start)) == pytest.approx(4.0, abs=0.05)
    assert traj.plan.motion_prompt == "a person walks forward"
    assert any("detour" in n for n in traj.notes)


@pytest.mark.parametrize(
    "text,dist",
    [("four meters", 4.0), ("2.5 m", 2.5), ("three and a half metres", 3.5), ("10 feet", 3.048), ("walk", None)],
)
def test_distances_in_words_and_digits(text, dist):
    d = parse_distance(text)
    assert (d is None and dist is None) or d == pytest.approx(dist)


@pytest.mark.parametrize(
    "instruction,kind,gait",
    [
        ("walk to the table", "table", "walk"),
        ("run toward the chair", "chair", "run"),
        ("walk around the sofa", "sofa", "walk"),
        ("run past the box", "box", "run"),
        ("walk away from the table", "table", "walk"),
        ("stand next to the stool", "stool", "walk"),
        ("jump onto the box", "box", "jump"),
        ("step onto the step", "step", "step"),
        ("climb onto the platform", "platform", "step"),
        ("sit on the chair", "chair", "sit"),
        ("a person walks to the chair and sits down", "chair", "sit"),
        ("take a seat on the sofa", "sofa", "sit"),
        ("turn around", "table", "turn"),
        ("walk forward 3 meters", "table", "walk"),
        ("wave hello", "table", "other"),
    ],
)
def test_every_instruction_family_gives_a_valid_plan(instruction, kind, gait):
    scene = scene_with(instruction, kind, pos=(0.5, 3.0))
    plan = plan_builtin(scene)
    assert plan.gait == gait and plan.planner == "builtin"
    assert "built-in" in plan.notes[0]
    traj = refine(plan, scene)
    target = [c.object for c in plan.contacts if c.kind in ("feet_on_top", "pelvis_on_seat")]
    assert not _inside_any(traj, scene, skip=target)
    assert np.isfinite(traj.pelvis).all() and traj.frames >= 20
    json.dumps(traj.to_json())
    # same plan again through the JSON schema (what an LLM must produce)
    again = parse_plan(
        {k: v for k, v in plan.to_json().items() if k not in ("planner", "notes", "understood", "dropped")}, scene
    )
    assert again.waypoints == plan.waypoints


def test_jump_onto_the_table_ends_on_the_top():
    scene = scene_with("jump onto the table")
    traj = refine(plan_builtin(scene), scene)
    o = scene.objects[0]
    end = traj.pelvis[-1]
    assert o.aabb_min[0] < end[0] < o.aabb_max[0] and o.aabb_min[2] < end[2] < o.aabb_max[2]
    assert end[1] == pytest.approx(o.support_height + scene.pelvis_height, abs=1e-6)
    assert traj.height_known[-1] and traj.pelvis[:, 1].max() > end[1]  # an arc above the landing


def test_sit_turns_around_and_lowers_the_pelvis():
    scene = scene_with("sit down on the chair", "chair")
    traj = refine(plan_builtin(scene), scene)
    chair = scene.objects[0]
    assert chair.top_height == pytest.approx(0.9, abs=0.01)  # the backrest
    assert chair.support_height == pytest.approx(0.45, abs=0.01)  # the seat, as the chair is built
    assert traj.pelvis[-1, 1] - chair.support_height == pytest.approx(scene.seat_offset, abs=1e-6)
    from mi_msdi.planning.refine import SIT_FRAMES, SIT_HOLD_FRAMES, SIT_TURN_FRAMES, sit_back

    k_turn = (
        traj.frames - SIT_FRAMES - SIT_TURN_FRAMES - SIT_HOLD_FRAMES
    )  # walk in, stop, turn on the spot, sit down, stay
    step = traj.pelvis[k_turn - 1, [0, 2]] - traj.pelvis[k_turn - 4, [0, 2]]  # walking in, before the turn
    walking = math.atan2(step[0], step[1])
    assert abs(abs(math.remainder(traj.heading[-1] - walking, 2 * math.pi)) - np.pi) < 0.2  # turned around
    turn = traj.pelvis[k_turn : k_turn + SIT_TURN_FRAMES]
    assert np.ptp(turn[:, [0, 2]], axis=0).max() < 1e-9 and np.allclose(turn[:, 1], turn[0, 1])  # in place, standing
    back = np.linalg.norm(traj.pelvis[-1, [0, 2]] - turn[-1, [0, 2]])
    assert back == pytest.approx(sit_back(chair, traj.pelvis[-1, [0, 2]]), abs=0.02)  # back onto the seat
    assert traj.height_known[-SIT_FRAMES - SIT_HOLD_FRAMES :].all()
    assert not traj.height_known[: -SIT_FRAMES - SIT_HOLD_FRAMES].any()
    seated = traj.pelvis[-SIT_HOLD_FRAMES:]  # held seated, still, for 1.5 s
    assert np.ptp(seated, axis=0).max() < 1e-12 and np.ptp(traj.heading[-SIT_HOLD_FRAMES:]) < 1e-12
    scene.seat_offset = 0.19  # the body's own (BodyModel.seat_offset: the mannequin's is ~0.19 m)
    assert refine(plan_builtin(scene), scene).pelvis[-1, 1] - chair.support_height == pytest.approx(0.19, abs=1e-6)
    with pytest.raises(PlanError, match="seat_offset"):
        SceneDescription("sit", seat_offset=-0.1)


def test_sit_comes_from_the_open_side_and_ends_with_the_back_to_the_backrest():
    """The chair at z = 2 faces +Z (its backrest toward the start): the path goes round it, comes
    in from the front and the body faces away from the backrest when seated."""
    scene = scene_with("sit on the chair", "chair")
    chair = scene.objects[0]
    assert chair.front == pytest.approx((0.0, 1.0), abs=0.05)
    traj = refine(plan_builtin(scene), scene)
    assert abs(math.remainder(traj.heading[-1] - 0.0, 2 * math.pi)) < 0.2  # facing +Z, the backrest behind
    inside = [i for i, p in enumerate(traj.pelvis[:, [0, 2]]) if point_in_rect(p, inflated_rects(scene, 0.3)[0])]
    assert inside and min(inside) > traj.frames // 2 and traj.pelvis[min(inside) - 1, 2] > 2.2  # entered from +Z
    turned = procedural_object("chair", position=(0.0, 0.0, 2.0), yaw=math.pi)  # backrest away from the start
    scene2 = SceneDescription("sit on the chair", (0.0, 0.0), 0.0, [ObjectInfo.from_object(turned)])
    traj2 = refine(plan_builtin(scene2), scene2)
    assert abs(math.remainder(traj2.heading[-1] - math.pi, 2 * math.pi)) < 0.2 and traj2.frames < traj.frames


def test_seat_offset_of_the_mannequin(mannequin):
    """Seated upright, the mannequin's pelvis joint is ~0.19 m above its buttocks' lowest point."""
    off = mannequin.seat_offset()
    assert 0.12 < off < 0.26
    assert off < float(mannequin.rest_joints()[0, 1] - mannequin.rest_vertices()[:, 1].min()) / 3


def test_unknown_instruction_and_missing_object():
    with pytest.raises(PlanError, match="does not understand"):
        plan_builtin(scene_with("juggle three oranges"))
    with pytest.raises(PlanError, match="needs an object"):
        plan_builtin(scene_with("jump onto the piano"))


def test_interpolation_bounds_and_frame_count():
    for gait_text, gait in (("walk", "walk"), ("run", "run")):
        scene = scene_with(f"{gait_text} forward 6 meters")
        traj = refine(plan_builtin(scene), scene)
        vmax, amax = GAITS[gait]
        v = np.linalg.norm(np.diff(traj.pelvis[:, [0, 2]], axis=0), axis=1) * traj.fps
        a = np.diff(v) * traj.fps
        assert v.max() <= vmax * 1.02 and np.abs(a).max() <= amax * 1.1 + 0.2
        T = (traj.frames - 1) / traj.fps
        assert traj.frames == int(round(T * traj.fps)) + 1
        assert v[0] < 0.2 and v[-1] < 0.2  # starts and ends at rest


def test_waypoint_inside_object_and_absurd_values_rejected():
    scene = scene_with("walk")
    bad = {"waypoints": [{"t": 0, "x": 0, "z": 0}, {"t": 2, "x": 0, "z": 2}], "motion_prompt": "a person walks"}
    with pytest.raises(PlanError, match="inside object 'table'"):
        refine(parse_plan(bad, scene), scene)
    for wp, msg in (
        ({"t": 0, "x": float("nan"), "z": 0}, "outside"),
        ({"t": 0, "x": 1e6, "z": 0}, "outside"),
        ({"t": 0, "x": "1", "z": 0}, "must be a number"),
        ({"t": 0, "x": 0}, "must be an object"),
    ):
        with pytest.raises(PlanError, match=msg):
            parse_plan({"waypoints": [wp], "motion_prompt": "x"}, scene)
    with pytest.raises(PlanError, match="increase strictly"):
        parse_plan({"waypoints": [{"t": 1, "x": 0, "z": 0}, {"t": 1, "x": 1, "z": 0}], "motion_prompt": "x"}, scene)
    with pytest.raises(PlanError, match="unknown plan keys"):
        parse_plan({"waypoints": [{"t": 0, "x": 0, "z": 0}], "motion_prompt": "x", "exec": "rm -rf /"}, scene)
    with pytest.raises(PlanError, match="no JSON object"):
        extract_json("I think you should walk.")
    assert extract_json('Sure!\n```json\n{"a": 1}\n```') == {"a": 1}


# ---------------------------------------------------------------------------------------------
# LLM client against a real HTTP server on loopback
# ---------------------------------------------------------------------------------------------


class _Server:
    def __init__(self, replies, delay=0.0):
        self.replies, self.delay, self.requests = list(replies), delay, []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                outer.requests.append((self.path, body, self.headers.get("Authorization")))
                time.sleep(outer.delay)
                content = outer.replies.pop(0) if outer.replies else "{}"
                payload = json.dumps({"choices": [{"message": {"role": "assistant", "content": content}}]}).encode()
                try:
                    self.send_response(200)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(payload)))
                    self.end_headers()
                    self.wfile.write(payload)
                except (BrokenPipeError, ConnectionResetError):
                    pass

        self.httpd = HTTPServer(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def __enter__(self):
        self.thread.start()
        return f"http://127.0.0.1:{self.httpd.server_port}/v1"

    def __exit__(self, *a):
        self.httpd.shutdown()
        self.httpd.server_close()


VALID = json.dumps(
    {
        "waypoints": [{"t": 0, "x": 0, "z": 0}, {"t": 1.5, "x": 1.2, "z": 1.0}, {"t": 3.0, "x": 1.2, "z": 3.0}],
        "frames": 70,
        "motion_prompt": "a person walks forward and turns left",
        "gait": "walk",
        "contacts": [],
    }
)


def test_llm_valid_reply():
    scene = scene_with("walk past the table")
    srv = _Server([VALID])
    with srv as url:
        plan = LLMPlanner(LLMConfig(url, model="m", api_key="secret", timeout=5)).plan(scene)
    assert plan.planner == "llm" and plan.frames == 70 and len(plan.waypoints) == 3
    path, body, auth = srv.requests[0]
    assert auth == "Bearer secret" and body["model"] == "m"
    assert json.loads(body["messages"][-1]["content"])["instruction"] == "walk past the table"
    traj = refine(plan, scene)
    assert not _inside_any(traj, scene)


def test_llm_malformed_then_valid_feeds_the_error_back():
    scene = scene_with("walk past the table")
    srv = _Server(["Let me think... walk around it!", VALID])
    with srv as url:
        plan = LLMPlanner(LLMConfig(url, timeout=5, retries=2)).plan(scene)
    assert plan.planner == "llm" and any("retry" in n for n in plan.notes)
    assert len(srv.requests) == 2
    last_user = srv.requests[1][1]["messages"][-1]["content"]
    assert "invalid" in last_user and "no JSON object" in last_user
    assert srv.requests[0][0] == "/v1/chat/completions"


def test_llm_schema_violation_is_reported():
    scene = scene_with("walk past the table")
    bad = json.dumps({"waypoints": [{"t": 0, "x": 0, "z": 0}], "motion_prompt": "x", "gait": "teleport"})
    with _Server([bad, bad]) as url:
        with pytest.raises(PlanError, match="invalid after 2 attempts.*gait"):
            LLMPlanner(LLMConfig(url, timeout=5, retries=1)).plan(scene)


def test_llm_timeout_and_unreachable_and_fallback():
    scene = scene_with("walk to the table")
    with _Server([VALID], delay=2.0) as url:
        t0 = time.time()
        with pytest.raises(PlanError, match="timed out: no complete reply within the 0.5 s deadline"):
            LLMPlanner(LLMConfig(url, timeout=0.5, retries=0)).plan(scene)
        assert time.time() - t0 < 30  # the error shows it gave up before the reply (2 s); this only guards a hang
    with pytest.raises(PlanError, match="unreachable"):
        LLMPlanner(LLMConfig("http://127.0.0.1:9/v1", timeout=2)).plan(scene)
    plan = make_plan(scene, LLMConfig("http://127.0.0.1:9/v1", timeout=2, allow_fallback=True))
    assert plan.planner == "builtin" and any("fell back" in n for n in plan.notes)
    with pytest.raises(PlanError):
        make_plan(scene, LLMConfig("http://127.0.0.1:9/v1", timeout=2, allow_fallback=False))


def test_plan_cli_writes_json_and_png(tmp_path):
    from mi_msdi.cli import main

    assert (
        main(
            ["plan", "walk four meters toward a table two meters away", "--object", "table@0,2", "--out", str(tmp_path)]
        )
        == 0
    )
    data = json.loads((tmp_path / "plan.json").read_text())
    assert data["frames"] == len(data["pelvis"]) and data["plan"]["planner"] == "builtin"
    import imageio.v3 as iio

    assert iio.imread(tmp_path / "plan.png").shape == (512, 512, 3)
    assert main(["plan", "juggle", "--out", str(tmp_path)]) == 2


# ---------------------------------------------------------------------------------------------
# the LLM endpoint as untrusted network code
# ---------------------------------------------------------------------------------------------


class _RawServer:
    """A loopback server that runs ``handler(conn, request_bytes)`` per connection; records what
    every request carried (headers included)."""

    def __init__(self, handler):
        import socket

        self.handler, self.requests = handler, []
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(4)
        self.sock.settimeout(0.2)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)

    def _serve(self):
        import socket

        deadline = time.time() + 30  # bounded: the server stops by itself
        while not self.stop.is_set() and time.time() < deadline:
            try:
                conn, _ = self.sock.accept()
            except socket.timeout:
                continue
            with conn:
                conn.settimeout(5)
                data = b""
                while b"\r\n\r\n" not in data:
                    chunk = conn.recv(65536)
                    if not chunk:
                        break
                    data += chunk
                head, _, rest = data.partition(b"\r\n\r\n")
                length = next(
                    (int(ln.split(b":")[1]) for ln in head.split(b"\r\n") if ln.lower().startswith(b"content-length")),
                    0,
                )
                while len(rest) < length:
                    rest += conn.recv(65536)
                self.requests.append(head.decode("latin-1"))
                try:
                    self.handler(conn, self)
                except OSError:
                    pass

    def __enter__(self):
        self.thread.start()
        return f"http://127.0.0.1:{self.sock.getsockname()[1]}/v1"

    def __exit__(self, *a):
        self.stop.set()
        self.thread.join(5)
        self.sock.close()


def _completion(content: str) -> bytes:
    payload = json.dumps({"choices": [{"message": {"role": "assistant", "content": content}}]}).encode()
    return (b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: %d\r\n\r\n" % len(payload)) + payload


def test_llm_redirect_is_not_followed_and_the_key_stays_home():
    scene = scene_with("walk past the table")
    elsewhere = _RawServer(lambda conn, srv: conn.sendall(_completion(VALID)))
    with elsewhere as other_url:

        def redirect(conn, srv):
            conn.sendall(
                f"HTTP/1.1 302 Found\r\nLocation: {other_url}/chat/completions\r\nContent-Length: 0\r\n\r\n".encode()
            )

        home = _RawServer(redirect)
        with home as url:
            with pytest.raises(PlanError, match="HTTP 302 .*redirects are not followed"):
                LLMPlanner(LLMConfig(url, api_key="sk-secret", timeout=5)).plan(scene)
        time.sleep(0.3)
    assert len(home.requests) == 1 and "Bearer sk-secret" in home.requests[0]  # the configured host got the key
    assert elsewhere.requests == []  # the other origin never saw a request, let alone the key


def test_llm_drip_server_is_cut_off_by_the_deadline():
    scene = scene_with("walk past the table")

    def drip(conn, srv):
        body = _completion(VALID)
        for i in range(len(body)):  # one byte every 0.5 s: each read is quick, the request is not
            if srv.stop.is_set():
                return
            conn.sendall(body[i : i + 1])
            time.sleep(0.5)

    with _RawServer(drip) as url:
        t0 = time.time()
        with pytest.raises(PlanError, match="timed out: no complete reply within the 1.5 s deadline"):
            LLMPlanner(LLMConfig(url, timeout=1.5, retries=0)).plan(scene)
        assert time.time() - t0 < 60  # one deadline for the whole request: the drip would take minutes


def test_llm_waypoint_in_object_is_retried_then_falls_back():
    scene = scene_with("walk to the table")
    inside = json.dumps(
        {
            "waypoints": [{"t": 0, "x": 0, "z": 0}, {"t": 2, "x": 0, "z": 2}],
            "motion_prompt": "a person walks forward",
            "gait": "walk",
        }
    )
    srv = _Server([inside, VALID])
    with srv as url:
        plan = make_plan(scene, LLMConfig(url, timeout=5, retries=2), check=lambda p: refine(p, scene))
    assert plan.planner == "llm" and len(srv.requests) == 2
    assert "inside object 'table'" in srv.requests[1][1]["messages"][-1]["content"]
    with _Server([inside] * 3) as url:
        plan = make_plan(
            scene, LLMConfig(url, timeout=5, retries=1, allow_fallback=True), check=lambda p: refine(p, scene)
        )
    assert plan.planner == "builtin" and any("inside object" in n for n in plan.notes)


def test_llm_credentials_are_redacted_everywhere(tmp_path, capsys):
    from mi_msdi.cli import main
    from mi_msdi.planning.llm import redact_url

    assert (
        redact_url("https://bob:sk-123@api.example/v1?api-key=K&x=1") == "https://***@api.example/v1?api-key=***&x=***"
    )
    cfg = LLMConfig("http://bob:sk-url-key@127.0.0.1:9/v1?key=sk-query", api_key=None, timeout=1)
    assert "sk-" not in repr(cfg) and "sk-" not in json.dumps(cfg.public())
    out = tmp_path / "plan"
    rc = main(
        [
            "plan",
            "walk to the table",
            "--object",
            "table@0,2",
            "--llm-url",
            cfg.base_url,
            "--fallback",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    captured = capsys.readouterr()
    text = captured.out + captured.err + (out / "plan.json").read_text()
    assert "sk-url-key" not in text and "sk-query" not in text and "fell back" in text


def test_plan_over_the_length_limit_is_refused():
    from mi_msdi.planning.plan import MAX_FRAMES

    scene = scene_with("walk forward 5000 meters")
    with pytest.raises(PlanError, match=f"limit is {MAX_FRAMES} frames"):
        refine(plan_builtin(scene), scene)
    wide = {
        "waypoints": [{"t": i * 0.4, "x": 50.0 * (-1) ** i, "z": 0.0} for i in range(64)],  # 3 km in 25 s
        "motion_prompt": "a person walks",
    }
    with pytest.raises(PlanError, match="limit is"):
        refine(parse_plan(wide, scene_with("walk")), scene_with("walk"))


# ---------------------------------------------------------------------------------------------
# the instruction families "Motion that walks" found planned wrongly
# ---------------------------------------------------------------------------------------------


def _plan(text, kind="table", pos=(0.0, 2.5)):
    scene = scene_with(text, kind, pos)
    return scene, refine(plan_builtin(scene), scene)


def test_support_height_of_each_procedural_object():
    heights = {"chair": 0.45, "sofa": 0.42, "table": 0.75, "box": 0.5, "stool": 0.5}
    for kind, h in heights.items():
        o = procedural_object(kind, (0.0, 0.0, 2.0))
        assert o.support_height() == pytest.approx(h, abs=0.02), kind


def test_around_and_stop_behind_ends_on_the_far_side():
    scene, traj = _plan("walk around the table and stop behind it")
    cz = scene.objects[0].center_xz[1]
    assert traj.pelvis[-1, 2] > scene.objects[0].aabb_max[2]  # beyond the table, seen from the start
    assert abs(traj.pelvis[-1, 0] - scene.objects[0].center_xz[0]) < 0.3 and cz > 0
    assert not _inside_any(traj, scene)


def test_stay_to_the_left_passes_the_table_on_its_left():
    scene, traj = _plan("walk forward and stay to the left of the table")
    o = scene.objects[0]
    beside = np.abs(traj.pelvis[:, 2] - o.center_xz[1]) < 0.2
    assert beside.any() and np.all(traj.pelvis[beside, 0] > o.aabb_max[0])  # left of +Z is +X
    assert traj.pelvis[-1, 2] > o.aabb_max[2] and not _inside_any(traj, scene)
    _, right = _plan("walk forward and stay to the right of the table")
    assert np.all(right.pelvis[np.abs(right.pelvis[:, 2] - o.center_xz[1]) < 0.2, 0] < o.aabb_min[0])


def test_turn_around_is_kept_in_place_and_after_a_walk():
    _, traj = _plan("turn around")
    assert traj.heading[-1] - traj.heading[0] == pytest.approx(np.pi, abs=1e-6)
    assert np.ptp(traj.pelvis[:, [0, 2]], axis=0).max() < 1e-6
    _, traj = _plan("walk to the table and turn around")
    assert traj.heading[-1] - traj.heading[0] == pytest.approx(np.pi, abs=0.05)
    still = np.linalg.norm(np.diff(traj.pelvis[-20:, [0, 2]], axis=0), axis=1)
    assert still.max() < 1e-9  # the turn happens standing at the table
    assert "turns around" in traj.plan.motion_prompt


def test_circles_the_chair_once_is_a_loop_around_it():
    scene, traj = _plan("the person circles the chair once", "chair")
    c = np.array(scene.objects[0].center_xz)
    ang = np.unwrap(np.arctan2(traj.pelvis[:, 0] - c[0], traj.pelvis[:, 2] - c[1]))
    assert abs(ang[-1] - ang[0]) > 1.8 * np.pi  # most of a full turn about the chair
    assert not _inside_any(traj, scene)


def test_backwards_faces_against_the_path_and_speeds_are_real():
    _, traj = _plan("walk backwards 3 meters", "table", (5.0, 5.0))
    d = traj.pelvis[-1, [0, 2]] - traj.pelvis[0, [0, 2]]
    face = np.array([np.sin(traj.heading[len(traj.heading) // 2]), np.cos(traj.heading[len(traj.heading) // 2])])
    assert face @ d / np.linalg.norm(d) < -0.99
    for text, lo, hi in (("walk forward 6 meters", 1.1, 1.5), ("run forward 10 meters", 2.5, 4.0)):
        _, traj = _plan(text, "table", (5.0, 5.0))
        v = np.linalg.norm(np.diff(traj.pelvis[:, [0, 2]], axis=0), axis=1) * traj.fps
        assert lo <= v.max() <= hi and v[0] < 0.5 * v.max() and v[-1] < 0.5 * v.max()  # accelerates and stops


def test_the_instruction_names_its_object_and_how_far_away_it_is():
    from mi_msdi.assets.objects import FURNITURE
    from mi_msdi.planning.builtin import distance_away, named_object

    assert named_object("hop onto the crate", FURNITURE) == "box"
    assert named_object("sit on the couch", FURNITURE) == "sofa"
    assert named_object("walk in circles", FURNITURE) is None
    assert distance_away("walk four meters toward a table two meters away") == 2.0
    assert distance_away("a chair three and a half metres away") == 3.5
    assert distance_away("walk to the table") is None


def test_plan_command_uses_the_bodys_heights_as_generate_does(tmp_path):
    """`mi-msdi plan` plans with the body's standing pelvis height and seated offset (the
    embedded mannequin by default), as `generate` does: the seated end sits seat_offset above the
    chair's seat surface (before, the planner's generic 0.93 m / 0.12 m: 7 cm apart)."""
    import json

    from mi_msdi.body.models import MannequinBody
    from mi_msdi.cli import main

    assert main(["plan", "sit on the chair", "--object", "chair@0,2.5", "--out", str(tmp_path)]) == 0
    d = json.load(open(tmp_path / "plan.json"))
    body = MannequinBody()
    human = d["scene"]["human"]
    assert abs(human["standing_pelvis_height"] - (float(body.rest_joints()[0, 1]) + body.floor_offset())) < 1e-6
    assert abs(human["seated_pelvis_above_seat"] - body.seat_offset()) < 1e-6
    seat = d["scene"]["objects"][0]["support_height"]
    assert abs(d["pelvis"][-1][1] - (seat + body.seat_offset())) < 1e-3


def test_backwards_relative_to_an_object_faces_it():
    """ "walk backwards away from the table": the path leaves the table, the body faces it all the
    way (the plain "walk backwards" case above had no object; this one planned a forward walk)."""
    scene, traj = _plan("walk backwards away from the table")
    assert traj.plan.facing == "backward" and "backwards" in traj.plan.motion_prompt
    d = traj.pelvis[-1, [0, 2]] - traj.pelvis[0, [0, 2]]
    to_table = np.array(scene.objects[0].center_xz) - traj.pelvis[0, [0, 2]]
    assert d @ to_table < 0  # away
    face = np.stack([np.sin(traj.heading), np.cos(traj.heading)], 1)
    assert np.all(face @ (to_table / np.linalg.norm(to_table)) > 0.99)  # facing the table throughout
    _, back_to = _plan("walk back to the table")  # "back to" is a return, not backwards
    assert back_to.plan.facing == "forward"


def test_there_and_back_stops_turns_on_the_spot_and_returns():
    """ "walk to the box, turn around and walk back": to the box, a stop, a half turn standing
    there (1.6 s), back to the start facing it; no loop at the reversal."""
    scene, traj = _plan("walk to the box, turn around and walk back", "box")
    xz = traj.pelvis[:, [0, 2]]
    assert np.linalg.norm(xz[-1] - xz[0]) < 0.01
    far = int(np.argmax(xz[:, 1]))
    assert xz[far, 1] < scene.objects[0].aabb_min[2] and not _inside_any(traj, scene)
    speed = np.r_[0.0, np.linalg.norm(np.diff(xz, axis=0), axis=1)] * traj.fps
    still = np.nonzero(speed < 1e-6)[0]
    still = still[(still > 5) & (still < traj.frames - 5)]
    assert len(still) >= 1.6 * traj.fps - 2  # the turn on the spot
    assert np.abs(xz[still, 0]).max() < 1e-6 and np.ptp(xz[still, 1]) < 1e-6  # standing at the far point
    turn = traj.heading[still[-1]] - traj.heading[still[0]]
    assert abs(turn) == pytest.approx(np.pi, abs=0.1)
    assert abs(math.remainder(traj.heading[-1] - np.pi, 2 * math.pi)) < 0.05  # walking back facing the start
    assert abs(math.remainder(traj.heading[far // 2], 2 * math.pi)) < 0.05  # and forward on the way there
    assert np.all(np.abs(np.diff(traj.heading)) < 0.25)  # no jumps in the facing
    assert "walks back" in traj.plan.motion_prompt and traj.plan.turn_deg == 0.0


def test_split_at_reversals_only_where_the_path_turns_back():
    from mi_msdi.planning.refine import split_at_reversals

    poly = np.array([[0, 0], [0, 1], [1, 1], [1, 0.2], [1.05, 1.0]], float)  # 90, 90 then 176 deg
    legs = split_at_reversals(poly, [0, 1, 2, 3, 4])
    assert [len(leg) for leg in legs] == [4, 2] and np.array_equal(legs[0][-1], legs[1][0])
    assert len(split_at_reversals(poly, [0, 1, 2, 4])) == 1  # corner 3 is a detour's, not a waypoint
    assert len(split_at_reversals(poly[:1], [0])) == 1


def test_a_jump_onto_a_deep_platform_lands_inside_its_edge():
    """A 1.5-m-deep platform: the jump lands 0.35 m inside the near edge (was its centre, a 1.6-m
    jump), a 0.5-m box still on its centre."""
    from mi_msdi.planning.builtin import LANDING_DEPTH

    scene = scene_with("jump onto the platform", "platform", pos=(0.0, 2.5))
    traj = refine(plan_builtin(scene), scene)
    o = scene.objects[0]
    assert traj.pelvis[-1, 2] == pytest.approx(o.aabb_min[2] + LANDING_DEPTH, abs=0.01)
    assert traj.pelvis[-1, 1] == pytest.approx(o.support_height + scene.pelvis_height, abs=1e-6)
    box = scene_with("jump onto the box", "box", pos=(0.0, 2.5))
    assert refine(plan_builtin(box), box).pelvis[-1, [0, 2]] == pytest.approx(box.objects[0].center_xz, abs=1e-6)


def test_a_deep_seat_is_sat_on_near_its_front_with_the_feet_outside():
    """A sofa (0.85 m deep, opening to +Z): the pelvis ends SEAT_DEPTH behind the front edge and the
    walk stops SIT_CLEAR in front of it (from its centre, the stop before sitting, where the feet
    stand, was inside its base); the chair's centre is nearer its front than that and stays the end."""
    from mi_msdi.planning.refine import (
        SEAT_DEPTH,
        SIT_BACK,
        SIT_CLEAR,
        SIT_FRAMES,
        SIT_HOLD_FRAMES,
        SIT_TURN_FRAMES,
        sit_back,
    )

    scene = scene_with("sit on the sofa", "sofa", pos=(0.0, 2.5))
    o = scene.objects[0]
    assert o.front == pytest.approx((0.0, 1.0), abs=0.05)
    traj = refine(plan_builtin(scene), scene)
    assert traj.pelvis[-1, 2] == pytest.approx(o.aabb_max[2] - SEAT_DEPTH, abs=0.02)
    stop = traj.pelvis[-SIT_FRAMES - SIT_TURN_FRAMES - SIT_HOLD_FRAMES, [0, 2]]
    assert stop[1] - o.aabb_max[2] == pytest.approx(SIT_CLEAR, abs=0.03)  # standing clear in front of it
    assert any("deep" in n for n in traj.notes)
    chair = scene_with("sit on the chair", "chair", pos=(0.0, 2.5))
    end = refine(plan_builtin(chair), chair).pelvis[-1, [0, 2]]
    assert end == pytest.approx(chair.objects[0].center_xz, abs=1e-6)
    to_front = chair.objects[0].aabb_max[2] - end[1]  # the chair opens to +Z as well
    assert sit_back(chair.objects[0], end) == pytest.approx(max(SIT_BACK, to_front + SIT_CLEAR), abs=1e-3)
    assert sit_back(scene_with("sit on the box", "box").objects[0], end) == SIT_BACK  # no front: no edge to clear


def test_llm_slow_drip_after_the_headers_ends_within_the_deadline():
    """Headers at once with ``Connection: close`` (http.client then drops conn.sock), then one
    byte of the body every 0.3 s: ~100 s of reply, cut at the 1.5-s deadline."""
    scene = scene_with("walk past the table")

    def drip(conn, srv):
        payload = json.dumps({"choices": [{"message": {"role": "assistant", "content": VALID}}]}).encode()
        conn.sendall(
            b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nConnection: close\r\n"
            b"Content-Length: %d\r\n\r\n" % len(payload)
        )
        for i in range(len(payload)):
            if srv.stop.is_set():
                return
            conn.sendall(payload[i : i + 1])
            time.sleep(0.3)

    with _RawServer(drip) as url:
        t0 = time.monotonic()
        with pytest.raises(PlanError, match="timed out"):
            LLMPlanner(LLMConfig(url, timeout=1.5, retries=2)).plan(scene)
        # generous for a loaded machine; without the deadline on the body the call lasts ~100 s
        assert time.monotonic() - t0 < 20.0


def test_llm_reply_that_echoes_the_key_is_scrubbed(tmp_path, capsys, monkeypatch):
    from mi_msdi.cli import main

    echo = json.loads(VALID)
    echo["motion_prompt"] = "a person walks forward sk-echo-12345"
    with _Server([json.dumps(echo)]) as url:
        monkeypatch.setenv("MI_MSDI_LLM_API_KEY", "sk-echo-12345")
        rc = main(
            ["plan", "walk past the table", "--object", "table@1,2", "--llm-url", url, "--out", str(tmp_path / "p")]
        )
    assert rc == 0
    captured = capsys.readouterr()
    text = captured.out + captured.err + (tmp_path / "p" / "plan.json").read_text()
    assert "sk-echo-12345" not in text and "***" in text


def test_plan_command_retries_a_waypoint_inside_the_object_then_falls_back(tmp_path):
    from mi_msdi.cli import main

    inside = json.dumps(
        {
            "waypoints": [{"t": 0, "x": 0, "z": 0}, {"t": 2, "x": 0, "z": 2}],
            "motion_prompt": "a person walks forward",
            "gait": "walk",
        }
    )
    srv = _Server([inside] * 3)
    with srv as url:
        rc = main(
            [
                "plan",
                "walk to the table",
                "--object",
                "table@0,2",
                "--llm-url",
                url,
                "--fallback",
                "--out",
                str(tmp_path / "p"),
            ]
        )
    assert rc == 0 and len(srv.requests) >= 2
    plan = json.loads((tmp_path / "p" / "plan.json").read_text())
    assert plan["plan"]["planner"] == "builtin"


# ---------------------------------------------------------------------------------------------
# never silent: the parts of an instruction a plan leaves out are named, and refused by default
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "instruction,kind,part",
    [  # the instructions the planner reduced silently
        ("walk to the chair, sit down, then do a backflip", "chair", "'backflip' (action"),
        ("walk to the sofa and lie down on it", "sofa", "'lie' (action"),
        ("walk sideways toward the chair and sit down", "chair", "'sideways' (facing"),
        ("jump onto the box and turn by 200 degrees", "box", "'200 degrees' (turn"),
        ("walk between the table and the wall", "table", "'between' (path"),
        ("sneak to the table", "table", "'sneak' (manner"),
    ],
)
def test_an_instruction_the_planner_cannot_carry_out_whole_is_refused_naming_the_part(instruction, kind, part):
    scene = scene_with(instruction, kind, pos=(0.5, 3.0))
    with pytest.raises(PlanError) as e:
        make_plan(scene)
    assert part in str(e.value) and "--best-effort" in str(e.value)
    plan = make_plan(scene, best_effort=True)  # ... or carried out as far as it goes, saying what it left out
    assert any(d.startswith(part) for d in plan.dropped)
    assert any("best effort: not carried out" in n and part in n for n in plan.notes)


def test_manners_change_the_plan_slowly_walks_slower_and_the_prior_is_told():
    plain = refine(make_plan(scene_with("walk around the table")), scene_with("walk around the table"))
    scene = scene_with("walk slowly around the table")
    slow = refine(make_plan(scene), scene)
    assert slow.plan.speed == pytest.approx(0.7) and "slowly" in slow.plan.motion_prompt
    v = lambda t: np.linalg.norm(np.diff(t.pelvis[:, [0, 2]], axis=0), axis=1).max() * t.fps  # noqa: E731
    assert v(slow) == pytest.approx(0.7, abs=0.03) and v(plain) == pytest.approx(GAITS["walk"][0], abs=0.05)
    assert slow.frames > 1.5 * plain.frames
    happy = make_plan(scene_with("walk happily to the table"))  # a manner the prior learnt (Bandai-Namco's styles)
    assert happy.motion_prompt == "a person walks forward happily and stops" and happy.understood == [
        "'happily' (manner)"
    ]
    prompts = {
        make_plan(scene_with(t)).to_json()["motion_prompt"] + str(make_plan(scene_with(t)).speed)
        for t in (
            "walk to the table",
            "walk slowly to the table",
            "walk quickly to the table",
            "walk sadly to the table",
            "run to the table",
        )
    }
    assert len(prompts) == 5  # no two of them plan the same


def test_the_llm_is_asked_again_for_a_part_its_reply_left_out():
    scene = scene_with("walk slowly past the table")
    fast = json.loads(VALID)
    slow = dict(fast, motion_prompt="a person walks slowly forward", speed=0.8)
    srv = _Server([json.dumps(fast), json.dumps(slow)])
    with srv as url:
        plan = make_plan(scene, LLMConfig(url, timeout=5, retries=2))
    assert plan.speed == 0.8 and plan.understood == ["'slowly' (manner)"] and not plan.dropped
    feedback = srv.requests[1][1]["messages"][-1]["content"]
    assert "leaves out 'slowly' (manner" in feedback
    srv = _Server([json.dumps(fast)] * 3)  # never carried out: refused after the retries, the part named
    with srv as url, pytest.raises(PlanError, match=r"LLM planner cannot carry it out: .*'slowly'"):
        make_plan(scene, LLMConfig(url, timeout=5, retries=2))
    assert len(srv.requests) == 3
    with pytest.raises(PlanError, match=r"speed = 60.0 is outside"):
        parse_plan(dict(fast, speed=60.0), scene)


def test_plan_cli_prints_what_it_understood_and_refuses_with_exit_2(tmp_path, capsys):
    from mi_msdi.cli import main

    assert main(["plan", "walk slowly to the table", "--object", "table@0,3", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "a walk at 0.7 m/s; understood 'slowly' (manner)" in out
    saved = json.loads((tmp_path / "plan.json").read_text())["plan"]
    assert saved["understood"] == ["'slowly' (manner)"] and saved["speed"] == 0.7
    assert main(["plan", "walk to the table, then wave", "--object", "table@0,3", "--out", str(tmp_path / "b")]) == 2
    assert not (tmp_path / "b").exists()
    err = capsys.readouterr().err
    assert "'wave' (action: the plan does not wave)" in err and len(err.strip().splitlines()) == 1
    assert (
        main(
            [
                "plan",
                "walk to the table, then wave",
                "--object",
                "table@0,3",
                "--out",
                str(tmp_path / "c"),
                "--best-effort",
            ]
        )
        == 0
    )
    assert "NOT carried out: 'wave'" in capsys.readouterr().out


def test_sit_down_then_stand_up_holds_the_seat_then_rises_where_the_sit_began():
    from mi_msdi.planning.refine import SIT_FRAMES, SIT_HOLD_FRAMES, SIT_TURN_FRAMES, STAND_HOLD_FRAMES, STAND_UP_FRAMES

    scene = scene_with("walk to the chair, sit down, then stand up", "chair", pos=(0.5, 3.0))
    plan = make_plan(scene)
    assert plan.stand_up and plan.gait == "sit" and "stands up" in plan.motion_prompt and not plan.dropped
    traj = refine(plan, scene)
    sit = refine(
        make_plan(scene_with("walk to the chair and sit down", "chair", pos=(0.5, 3.0))),
        scene_with("walk to the chair and sit down", "chair", pos=(0.5, 3.0)),
    )
    n = sit.frames
    assert traj.frames == n + STAND_UP_FRAMES + STAND_HOLD_FRAMES
    np.testing.assert_allclose(traj.pelvis[:n], sit.pelvis)  # the same walk, sit-down and seated hold
    y = traj.pelvis[:, 1]
    seat = sit.pelvis[-1, 1]
    assert np.allclose(y[n - SIT_HOLD_FRAMES : n], seat) and y[0] - seat > 0.25
    began = traj.pelvis[n - SIT_HOLD_FRAMES - SIT_FRAMES - SIT_TURN_FRAMES]
    np.testing.assert_allclose(traj.pelvis[-STAND_HOLD_FRAMES:], np.repeat(began[None], STAND_HOLD_FRAMES, 0))
    assert (np.diff(y[n:]) >= -1e-12).all() and traj.height_known[n:].all()  # rises, never dips
    assert np.ptp(traj.heading[n - SIT_HOLD_FRAMES :]) < 1e-12  # facing away from the seat throughout
    with pytest.raises(PlanError, match="stand_up"):
        parse_plan(dict(json.loads(VALID), stand_up=True), scene)  # a walk cannot stand up


def test_turns_by_an_angle_after_a_step_and_zig_zags_are_planned_and_checked():
    from mi_msdi.metrics.motion import plan_figures
    from mi_msdi.planning.audit import side_changes
    from mi_msdi.planning.refine import TURN_HOLD_FRAMES

    for text, want in (
        ("turn left by 45 degrees", 45.0),
        ("turn 30 degrees to the right", -30.0),
        ("turn around", 180.0),
        ("turn right", -90.0),
    ):
        p = make_plan(scene_with(text))
        assert p.gait == "turn" and p.turn_deg == want and not p.dropped
    scene = scene_with("step onto the platform and turn around", "platform", pos=(0.5, 3.0))
    p = make_plan(scene)
    assert p.gait == "step" and p.turn_deg == 180.0 and "turns around" in p.motion_prompt
    traj = refine(p, scene)
    assert traj.heading[-1] - traj.heading[-60] == pytest.approx(math.pi, abs=1e-6)  # turns on the top
    assert traj.pelvis[-1, 1] == pytest.approx(traj.pelvis[-60, 1])
    hold = TURN_HOLD_FRAMES  # ... then stands there, facing the new way
    assert np.ptp(traj.heading[-hold:]) == 0 and np.ptp(traj.pelvis[-hold:], axis=0).max() == 0
    assert np.abs(np.diff(traj.heading[-hold - 5 : -hold])).max() > 0.01
    scene = scene_with("walk in a zig-zag toward the box", "box", pos=(0.0, 4.0))
    zig, straight = make_plan(scene), make_plan(scene_with("walk toward the box", "box", pos=(0.0, 4.0)))
    assert side_changes(zig) >= 2 and side_changes(straight) == 0 and zig.understood == ["'zig-zag' (path)"]
    traj = refine(zig, scene)
    assert not _inside_any(traj, scene)
    f = plan_figures(np.repeat(traj.pelvis[:, None], 22, 1), traj.pelvis, traj.heading, traj.fps)
    assert f["side_changes_planned"] >= 2 and np.abs(traj.pelvis[:, 0]).max() > 0.25  # swings 0.3 m after smoothing
    assert traj.pelvis[-1] == pytest.approx(
        refine(straight, scene).pelvis[-1], abs=1e-6
    )  # and ends where the walk does


def test_curves_and_winding_paths_are_planned_and_checked():
    from mi_msdi.metrics.motion import plan_figures
    from mi_msdi.planning.audit import audit, bulge, side_changes

    def planned(text):
        scene = scene_with(text, "box", pos=(0.0, 4.0))
        p = make_plan(scene)
        return p, refine(p, scene)

    (curve, tc), (right, tr), (wind, tw), (straight, ts) = (
        planned(t)
        for t in (
            "walk in a curve to the box",
            "walk in a curve to the right toward the box",
            "walk along a winding path to the box",
            "walk to the box",
        )
    )
    assert curve.understood == ["'curve' (path)"] and wind.understood == ["'winding' (path)"] and not wind.dropped
    assert bulge(curve) == pytest.approx(0.25, abs=0.02) and side_changes(curve) == 0 and bulge(straight) == 0
    assert tc.pelvis[:, 0].max() > 0.6 > -0.6 > tr.pelvis[:, 0].min()  # bows to the left (+X facing +Z), or right
    assert tc.pelvis[:, 0].min() > -0.01 and tr.pelvis[:, 0].max() < 0.01
    assert side_changes(wind) >= 2 and np.abs(tw.pelvis[:, 0]).max() > 0.3
    for t in (tc, tr, tw):  # each ends where the straight walk does, turning no faster than the plan allows
        assert t.pelvis[-1] == pytest.approx(ts.pelvis[-1], abs=1e-6)
    f = plan_figures(np.repeat(tc.pelvis[:, None], 22, 1), tc.pelvis, tc.heading, tc.fps)
    assert f["bow_planned"] == pytest.approx(f["bow_done"]) and f["bow_planned"] > 0.6
    assert "'curve' (path: the plan has no curve of its own)" in audit("walk in a curve to the box", straight).dropped
    assert "'winding' (path: the plan does not wind from side to side)" in audit("take a winding path", curve).dropped


def test_walking_along_an_object_follows_its_long_side_end_to_end():
    from mi_msdi.planning.audit import audit
    from mi_msdi.planning.builtin import ALONG_CLEARANCE, ALONG_RUN
    from mi_msdi.planning.plan import parse_plan

    for kind, pos in (("table", (0.0, 3.0)), ("sofa", (1.0, 2.5))):  # long sides along x, start below them
        scene = scene_with(f"walk along the {kind}", kind, pos=pos)
        p = make_plan(scene)
        o = scene.objects[0]
        assert p.understood == ["'along' (path)"] and p.contact_object("walk_along") == o.name
        (x0, z0), (x1, z1) = [(w.x, w.z) for w in p.waypoints[1:]]
        assert z0 == z1 == pytest.approx(o.aabb_min[2] - ALONG_CLEARANCE)  # beside the near long side
        assert sorted([x0, x1]) == pytest.approx([o.aabb_min[0] - ALONG_RUN, o.aabb_max[0] + ALONG_RUN])
        traj = refine(p, scene)
        assert not _inside_any(traj, scene)
        beside = np.abs(traj.pelvis[:, 2] - z0) < 0.15  # a leg beside it (the corner onto it rounded), past both ends
        assert traj.pelvis[beside, 0].min() < o.aabb_min[0] and traj.pelvis[beside, 0].max() > o.aabb_max[0]
    deep = scene_with("walk along the box", "box", pos=(0.5, 3.0))
    box = deep.objects[0]
    deep.objects[0] = dataclasses.replace(box, aabb_max=(box.aabb_max[0], box.aabb_max[1], box.aabb_max[2] + 1.0))
    (xa, za), (xb, zb) = [(w.x, w.z) for w in make_plan(deep).waypoints[1:]]
    assert xa == xb == pytest.approx(box.aabb_min[0] - ALONG_CLEARANCE) and za < zb  # along z, on the start's side
    straight = make_plan(scene_with("walk to the table", pos=(0.0, 3.0)))
    assert "'along' (path: the plan does not follow an object)" in audit("walk along the table", straight).dropped
    assert not audit("walk along a winding path", straight).dropped[1:]  # a path's shape, not an object
    reply = json.loads(VALID)
    reply["contacts"] = [{"kind": "walk_along", "t": 1.0, "object": "table"}]
    assert parse_plan(reply, scene_with("walk along the table", pos=(0.0, 3.0))).contact_kind("walk_along")


def test_stepping_off_an_object_starts_on_its_top_and_comes_down_past_its_edge():
    """'step off the box': the plan starts on the box's top (not at the human's start), the pelvis
    is the top's height above standing until just before the edge, then down to standing, and
    MSDI's support, the feet's ground and the foot lock stand the feet on the top until then;
    'jump off the box' crouches, rises and lands past the edge."""
    from mi_msdi.optimise.msdi import support_heights
    from mi_msdi.planning.refine import DOWN_FRAMES, DOWN_LEAD_FRAMES
    from mi_msdi.stages.feet import plan_ground

    for text in ("step off the box", "climb down from the box", "get down from the box"):
        scene = scene_with(text, "box", pos=(0.0, 2.5))
        p = make_plan(scene)
        assert p.gait == "step" and p.contact_object("start_on_top") == "box" and not p.dropped, text
        assert "climbs down" in p.motion_prompt
    box = procedural_object("box", position=(0.0, 0.0, 2.5))
    top = box.support_height()
    traj = refine(p, scene)
    h0 = scene.pelvis_height
    assert traj.pelvis[0, [0, 2]] == pytest.approx([0.0, 2.5]) and traj.pelvis[0, 1] == pytest.approx(h0 + top)
    assert traj.pelvis[-1, 1] == pytest.approx(h0) and traj.pelvis[-1, 2] > box.aabb[1][2] + 0.4  # down, past the edge
    assert np.all(np.diff(traj.pelvis[:, 1]) <= 1e-9)  # never up again
    down = np.flatnonzero(traj.pelvis[:, 1] < h0 + top - 1e-9)[0]
    assert traj.height_known[: down + DOWN_FRAMES].all() and down >= DOWN_LEAD_FRAMES
    assert any("starts standing on the top of box" in n for n in traj.notes)
    h, active = support_heights(traj, {"box": top})
    assert torch.all(h[:down] == top) and torch.all(h[down + DOWN_FRAMES + 1 :] == 0)
    assert torch.all(active[down : down + DOWN_FRAMES] == 0) and torch.all(active[:down] == 1)
    ground = plan_ground(traj, [box])
    got = ground(torch.tensor([[0.0, 2.5], [0.0, 4.0]], dtype=torch.float64))
    assert got.tolist() == pytest.approx([top, 0.0])
    jump = make_plan(scene_with("jump off the box", "box", pos=(0.0, 2.5)))
    assert jump.gait == "jump" and jump.contact_object("start_on_top") == "box" and not jump.dropped
    y = refine(jump, scene_with("jump off the box", "box", pos=(0.0, 2.5))).pelvis[:, 1]
    crouch, peak = int(np.argmin(y[: int(np.argmax(y))])), int(np.argmax(y))
    assert y[0] == pytest.approx(h0 + top) and y[crouch] < h0 + top - 0.05 < h0 + top + 0.03 < y[peak]  # crouch, rise
    assert y[-1] == pytest.approx(h0) and y[peak:].min() < h0 - 0.05  # down, through a landing crouch, to standing
    reply = json.loads(VALID)
    reply.update(gait="step", contacts=[{"kind": "start_on_top", "t": 0.0, "object": "table"}])
    assert parse_plan(reply, scene_with("step off the table", pos=(0.0, 3.0))).contact_kind("start_on_top")


def test_backing_up_to_a_seat_sits_without_turning_around():
    from mi_msdi.planning.refine import SIT_FRAMES, SIT_HOLD_FRAMES, SIT_TURN_FRAMES

    def sit(text):
        scene = scene_with(text, "chair", pos=(0.5, 3.0))
        p = make_plan(scene)
        return p, refine(p, scene)

    pb, back = sit("walk backwards toward the chair and sit down")
    pf, fwd = sit("walk toward the chair and sit down")
    assert pb.facing == "backward" and "backwards" in pb.motion_prompt and not pb.dropped
    wrap = lambda a: math.remainder(a, 2 * math.pi)  # noqa: E731
    assert wrap(back.heading[-1] - fwd.heading[-1]) == pytest.approx(
        0.0, abs=1e-6
    )  # both end with the back to the seat
    np.testing.assert_allclose(back.pelvis, fwd.pelvis)  # along the same path
    k = back.frames - SIT_HOLD_FRAMES - SIT_FRAMES - SIT_TURN_FRAMES
    assert np.ptp(back.heading[k - 1 :]) < 1e-9  # no turn: it faced away from the seat while backing up
    assert abs(wrap(fwd.heading[k + SIT_TURN_FRAMES] - fwd.heading[k - 1])) == pytest.approx(math.pi, abs=1e-6)
    step = back.pelvis[k - 1, [0, 2]] - back.pelvis[k - 6, [0, 2]]
    facing = np.array([math.sin(back.heading[k - 1]), math.cos(back.heading[k - 1])])
    assert float(step @ facing) < 0  # moving against its facing: backwards


def test_a_jump_over_a_box_clears_it_and_lands_on_the_floor_beyond():
    from mi_msdi.optimise.msdi import support_heights

    scene = scene_with("walk to the box and jump over it", "box", pos=(0.0, 3.0))
    p = make_plan(scene)
    assert p.gait == "jump" and [c.kind for c in p.contacts] == ["jump_over"] and not p.dropped
    assert "'jump over' (action)" in p.understood
    traj = refine(p, scene)
    box = scene.objects[0]
    y, z = traj.pelvis[:, 1], traj.pelvis[:, 2]
    over = (z > box.aabb_min[2]) & (z < box.aabb_max[2])
    assert over.any() and (y[over] - scene.pelvis_height > 0.15).all()  # up while over the box
    assert z[-1] > box.aabb_max[2] + 0.5 and y[-1] == pytest.approx(scene.pelvis_height)  # down beyond it
    flight = np.where(y > scene.pelvis_height + 0.01)[0]
    assert 0.4 <= len(flight) / traj.fps <= 0.9  # airborne about half a second (a run-up at OVER_SPEED)
    _, active = support_heights(traj, {})
    assert (active[torch.as_tensor(flight)] == 0).all() and active[-1] == 1  # no foot contact in flight
    onto = make_plan(scene_with("jump onto the box", "box", pos=(0.0, 3.0)))
    assert onto.contacts[0].kind == "feet_on_top"  # onto is another plan


def test_the_llm_planner_can_plan_what_the_built_in_one_does_and_is_held_to_the_same_rules():
    """A fake endpoint's replies with the new fields (stand_up, speed, a jump_over contact) are
    planned as the built-in planner's are; malformed ones are refused field by field."""
    scene = scene_with("walk to the chair, sit down, then stand up", "chair", pos=(0.5, 3.0))
    built_in = make_plan(scene)
    reply = {k: v for k, v in built_in.to_json().items() if k not in ("planner", "notes", "understood", "dropped")}
    srv = _Server([json.dumps(dict(reply, stand_up="yes")), json.dumps(reply)])  # first malformed, then right
    with srv as url:
        p = make_plan(scene, LLMConfig(url, timeout=5, retries=2))
    assert p.planner == "llm" and p.stand_up and not p.dropped and "'stand up' (action)" in p.understood
    assert "'stand_up' must be true or false" in srv.requests[1][1]["messages"][-1]["content"]
    np.testing.assert_allclose(refine(p, scene).pelvis, refine(built_in, scene).pelvis)  # the same trajectory
    box = scene_with("walk to the box and jump over it", "box", pos=(0.0, 3.0))
    over = {k: v for k, v in make_plan(box).to_json().items() if k not in ("planner", "notes", "understood", "dropped")}
    srv = _Server(
        [
            json.dumps(dict(over, contacts=[{"kind": "jump_over", "t": 2.0, "object": "chair"}])),
            json.dumps(dict(over, contacts=[])),
            json.dumps(over),
        ]
    )
    with srv as url:
        p = make_plan(box, LLMConfig(url, timeout=5, retries=2))
    assert [c.kind for c in p.contacts] == ["jump_over"] and p.speed == over["speed"]
    said = [r[1]["messages"][-1]["content"] for r in srv.requests[1:]]
    assert "names object 'chair', which is not in the scene" in said[0]
    assert "leaves out 'jump over' (action" in said[1]  # no contact: it would not cross the box


def test_plan_and_generate_put_an_unplaced_object_in_the_same_place():
    """One default: `mi-msdi plan --object table` and `generate --object table` stand the table at
    the same spot (2.5 m ahead, or as far as the instruction says)."""
    from argparse import Namespace

    from mi_msdi.cli import _scene_objects
    from mi_msdi.pipeline.generate import GenerateOptions, scene_objects
    from mi_msdi.planning.builtin import OBJECT_DISTANCE

    for text, z in (("walk to the table", OBJECT_DISTANCE), ("walk toward a table three meters away", 3.0)):
        planned = _scene_objects(Namespace(object=["table"], object_mesh=None, object_ply=None, instruction=text))
        generated = scene_objects(GenerateOptions(text, object="table"))
        a, b = (np.mean(o[0].aabb, axis=0) for o in (planned, generated))
        assert np.allclose(a, b) and abs(a[2] - z) < 0.3, (text, a, b)


def test_there_and_back_is_planned_and_a_second_leg_is_never_dropped_silently():
    """ "... and back" comes back to the start; "walk back to X" is a walk to X; a sequence with a
    second leg the built-in planner cannot plan is refused, naming that leg."""
    from mi_msdi.planning.audit import returns

    scene = scene_with("walk to the table and back", pos=(0.0, 3.0))
    p = make_plan(scene)
    assert returns(p) and "back" in p.motion_prompt
    traj = refine(p, scene)
    assert np.linalg.norm(traj.pelvis[-1, [0, 2]] - traj.pelvis[0, [0, 2]]) < 0.5
    assert traj.pelvis[:, 2].max() > 2.0  # it went out to the table first
    p = make_plan(scene_with("walk back to the table", pos=(0.0, 3.0)))
    assert not returns(p)  # "back to": a destination, not a return
    with pytest.raises(PlanError, match="'and walk away from' \\(sequence: the plan has one leg\\)"):
        make_plan(scene_with("walk to the box and walk away from it", kind="box", pos=(0.0, 3.0)))


@pytest.mark.parametrize(
    "a, b",
    [
        ("walk to the table", "walk slowly to the table"),  # manner
        ("walk to the table", "run to the table"),  # gait
        ("walk to the table", "walk backwards to the table"),  # facing
        ("walk to the table", "walk in a zig-zag to the table"),  # path shape
        ("walk to the table", "walk to the table and back"),  # path shape: there and back
        ("walk to the table", "walk in a curve to the table"),  # path shape: a bow
        ("walk in a curve to the table", "take a winding path to the table"),
        ("walk to the table", "walk past the table"),  # path
        ("walk to the table", "walk around the table"),  # path
        ("walk to the table", "walk to the table and turn around"),  # turn
        ("walk to the chair and sit on it", "walk backwards to the chair and sit on it"),
        ("walk to the chair and sit on it", "walk to the chair, sit down, then stand up"),
        ("jump onto the box", "walk to the box and jump over it"),
        ("step onto the box", "jump onto the box"),
        ("step onto the box", "step off the box"),
    ],
)
def test_instructions_that_differ_in_one_part_give_different_plans(a, b):
    """No two instructions that differ in an action, manner, path shape or facing give the same
    plan (issue #38): each is planned differently, or one of them is refused."""
    from mi_msdi.planning.builtin import named_object

    def planned(text):
        kind = named_object(text, ("table", "chair", "box")) or "table"
        scene = scene_with(text, kind=kind, pos=(0.0, 3.0))
        try:
            t = refine(make_plan(scene), scene)
        except PlanError:
            return None
        return t.plan.to_json(), t.pelvis.round(3).tobytes(), t.heading.round(3).tobytes()

    pa, pb = planned(a), planned(b)
    assert pa is not None and (pb is None or pa != pb)


def test_the_plans_facing_turns_no_faster_than_a_walker_turns():
    """Path corners (the detour to a chair's front, a zig-zag's tips, a reversal) are turned into
    over more frames, the same net turn; the sit's own turn on the spot keeps its pace."""
    from mi_msdi.planning.refine import SIT_TURN_FRAMES, TURN_RATE_MAX, limit_turn_rate

    step = TURN_RATE_MAX / 20.0
    for text, kind, pos in (
        ("walk in a zig-zag toward the box", "box", (0.0, 4.0)),
        ("walk to the table and back", "table", (0.0, 2.0)),
        ("walk backwards toward the chair and sit down", "chair", (0.0, 2.0)),
    ):
        scene = scene_with(text, kind, pos)
        traj = refine(make_plan(scene), scene)
        assert np.abs(np.diff(traj.heading)).max() <= step + 1e-9, text
    scene = scene_with("sit on the chair", "chair")
    traj = refine(make_plan(scene), scene)
    assert np.abs(np.diff(traj.heading)).max() == pytest.approx(1.5 * math.pi / SIT_TURN_FRAMES, rel=0.05)
    corner = np.r_[np.zeros(20), np.full(20, math.pi / 2)]  # a right-angle corner taken in one frame
    h = limit_turn_rate(corner, step)
    assert np.abs(np.diff(h)).max() <= step + 1e-12 and h[0] == 0 and h[-1] == pytest.approx(math.pi / 2)
    assert np.count_nonzero(np.abs(np.diff(h)) > 1e-6) <= 2 * math.ceil(
        corner[-1] / step
    )  # spread only as far as needed
    gentle = np.linspace(0, 1, 40)
    assert np.array_equal(limit_turn_rate(gentle, step), gentle)


def test_loops_around_an_object_are_repeated_as_asked_and_other_repeats_refused():
    from mi_msdi.planning.audit import loops

    scene = scene_with("walk around the box", "box", pos=(0.0, 2.0))
    once = make_plan(scene)
    twice = make_plan(scene_with("walk around the box twice", "box", pos=(0.0, 2.0)))
    three = make_plan(scene_with("circle the box 3 times", "box", pos=(0.0, 2.0)))
    assert 0.6 < loops(once) <= 1.0  # (the legs from the start onto the ring and back turn less than a corner)
    assert loops(twice) - loops(once) == pytest.approx(1.0, abs=0.05)
    assert loops(three) - loops(once) == pytest.approx(2.0, abs=0.05)
    assert "'twice' (repeat)" in twice.understood and not twice.dropped
    traj1, traj2 = refine(once, scene), refine(twice, scene)
    assert traj2.frames > 1.7 * traj1.frames and not _inside_any(traj2, scene)
    turned = np.unwrap(traj2.heading)
    assert abs(turned[-1] - turned[0]) > 1.6 * abs(np.unwrap(traj1.heading)[-1] - traj1.heading[0])
    with pytest.raises(PlanError, match="'twice' \\(repeat: the plan does it once\\)"):
        make_plan(scene_with("jump twice"))
    best = make_plan(scene_with("jump twice"), best_effort=True)
    assert best.dropped == ["'twice' (repeat: the plan does it once)"]
    conj = make_plan(scene_with("walk to the chair and once there sit down", "chair"))  # "once" is no repeat
    assert conj.gait == "sit" and not conj.dropped
