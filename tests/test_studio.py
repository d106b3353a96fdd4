"""crowdgen studio without a browser: the editing rules, mesh deltas, recipe text edits, and the API's
answers to good and bad requests (Starlette's test client)."""
import http.client
import json
import threading
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
import uvicorn

from crowdgen.face import Face
from crowdgen.recipe import expand, load_recipe
from crowdgen.recipe.parse import parse_toml
from crowdgen.recipe.scenes import recipe_scene
from crowdgen.studio import edit, recipe_text
from crowdgen.studio.cli import _bind
from crowdgen.studio.project import BACKUP_SUFFIX, STUDIO_MARK, Project
from crowdgen.studio.server import MAX_BODY, create_app

ROOT = Path(__file__).resolve().parents[1]
TINY = """# a one-character recipe (kept: the studio edits keys, not comments)
name = "tiny"
scene = "office"
max_iterations = 3

[[group]]
name = "hero"
role = "man"
impressions = { smart = 1.0 }  # the target

[[group]]
name = "pair"
count = 2
role = "woman"
"""


@pytest.fixture
def tiny(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


class Reply:
    def __init__(self, status: int, headers, content: bytes):
        self.status_code, self.headers, self.content = status, headers, content
        self.text = content.decode("utf-8", "replace")

    def json(self):
        return json.loads(self.content)


class Client:
    """The studio served by uvicorn on a free port, in a thread (the real server, as the CLI runs it)."""

    def __init__(self, project, job_fn=None):
        sock = _bind(0)
        self.port = sock.getsockname()[1]
        self.app = create_app(project, job_fn=job_fn, port_ref={"port": self.port})
        self.server = uvicorn.Server(uvicorn.Config(self.app, log_level="warning", lifespan="off"))
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [sock]}, daemon=True)
        self.thread.start()
        while not self.server.started:
            time.sleep(0.02)

    def request(self, method, path, *, json_body=None, content=None, headers=None) -> Reply:
        conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=60)
        headers = dict(headers or {})
        if json_body is not None:
            content, headers["Content-Type"] = json.dumps(json_body).encode(), "application/json"
        conn.request(method, path, body=content, headers=headers)
        r = conn.getresponse()
        reply = Reply(r.status, r.headers, r.read())
        conn.close()
        return reply

    def get(self, path, **kw):
        return self.request("GET", path, **kw)

    def post(self, path, json=None, **kw):
        return self.request("POST", path, json_body=json, **kw)

    def close(self):
        self.server.should_exit = True
        self.thread.join(10)


@pytest.fixture
def client(tiny):
    release = threading.Event()

    def slow_job(spec):  # a stand-in synthesis that waits for the test (the real one is in test_studio_build)
        release.wait(30)
        raise RuntimeError("stand-in job ends here")

    c = Client(Project(str(tiny), use_cache=False), slow_job)
    c.release = release
    yield c
    release.set()
    c.close()


# ------------------------------------------------------------------ pure rules
def test_pack_delta_sends_only_the_changed_rows():
    old = {"skin": np.zeros((10, 6), np.float32), "eyes": np.ones((4, 6), np.float32)}
    new = {"skin": old["skin"].copy(), "eyes": old["eyes"].copy()}
    new["skin"][[3, 7], 1] = 0.5
    parts = edit.unpack_delta(edit.pack_delta(old, new))
    assert parts["skin"][0].tolist() == [3, 7] and parts["eyes"][0].tolist() == []
    assert np.array_equal(parts["skin"][1], new["skin"][[3, 7]])
    full = edit.unpack_delta(edit.pack_delta(None, new))  # the page holds another mesh: everything
    assert full["skin"][0].tolist() == list(range(10))


def test_slider_and_lock_rules_keep_what_the_slider_shows():
    face = Face(attributes={"nose-base-down": 0.2})
    i = edit.Inputs(face=face, impressions={"smart": 1.0})
    moved = {"nose-base-down": 0.1}  # the last synthesis moved it
    assert edit.effective(i, moved, "nose-base-down") == pytest.approx(0.3)
    i2, d = edit.set_attribute(i, moved, "nose-base-down", 0.5)
    assert d == pytest.approx(0.2) and i2.face.attributes["nose-base-down"] == pytest.approx(0.4)
    locked = edit.set_lock(i2, moved, "nose-base-down", True)
    assert locked.locked == {"nose-base-down": pytest.approx(0.5)} and "nose-base-down" not in locked.face.attributes
    i3, d = edit.set_attribute(locked, moved, "nose-base-down", -0.25)
    assert i3.locked["nose-base-down"] == -0.25 and d == pytest.approx(-0.75)
    back = edit.set_lock(i3, moved, "nose-base-down", False)
    assert edit.effective(back, moved, "nose-base-down") == pytest.approx(-0.25) and not back.locked
    with pytest.raises(Exception, match="outside"):
        edit.check_beta("nose-base-down", 1.5)


def test_a_slider_moves_only_its_attributes_vertices(tiny):
    p = Project(str(tiny), use_cache=False)
    ch = p.characters["hero-0"]
    p.face_glb(ch)  # the page's mesh
    before = ch.sent
    p.set_attribute(ch, "nose-base-down", 0.8, commit=True)
    rows = edit.unpack_delta(edit.pack_delta(before, p.head_arrays(ch)))
    assert 0 < len(rows["skin"][0]) < len(before["skin"]) / 4  # the nose, not the head
    # θ holds the region's PCA, so the rows sent are the nose region's (more than the target's own vertices)
    moving = np.flatnonzero(np.abs(p.model.attribute_delta("nose-base-down")[0]).max(axis=1) > 1e-4)
    sent = np.unique(p.sources["skin"][rows["skin"][0]])
    assert np.isin(moving, sent).mean() > 0.9
    assert len(rows["hair"][0]) == 0 and len(rows["teeth"][0]) == 0


def test_office_phrase_written_as_groups_expands_to_the_same_characters():
    path = ROOT / "recipes" / "office.toml"
    p = Project(str(path), use_cache=False)
    text = p._converted(path.read_text())
    assert "phrase" not in tomllib.loads(text) and text.startswith("# Three office characters")
    converted = parse_toml(text, str(path), base=path.parent, default_name="office")
    original = load_recipe(str(path))
    again = expand(converted, recipe_scene(converted))
    assert again == expand(original, recipe_scene(original)) and len(again) == 3


def test_set_group_keys_edits_one_table_and_keeps_the_rest():
    text = recipe_text.set_group_keys(TINY, 0, {"locked": {"mouth-angles-up": 0.25}, "impressions": {"smart": 1.5}})
    assert "# a one-character recipe" in text and "# the target" not in text  # the replaced line's comment goes
    data = tomllib.loads(text)
    assert data["group"][0]["locked"] == {"mouth-angles-up": 0.25} and data["group"][0]["impressions"] == {"smart": 1.5}
    assert data["group"][1] == tomllib.loads(TINY)["group"][1]
    with pytest.raises(Exception, match="sub-table"):
        recipe_text.set_group_keys("[[group]]\nname = 'a'\n[group.locked]\nx = 1\n", 0, {"locked": {}})


# ------------------------------------------------------------------ the API
def test_the_drag_preview_lands_where_the_server_puts_the_head(client):
    """The page moves the head along GET …/direction while a slider is dragged: positions exactly where
    the released value puts them, normals close; nothing changes on the server until then."""
    c = client
    r = c.get("/api/characters/hero-0/face.glb")
    version = int(r.headers["X-Mesh-Version"])
    ch = c.app.app.state.engine.project.characters["hero-0"]
    start = {k: v.copy() for k, v in ch.sent.items()}
    r = c.get("/api/characters/hero-0/direction?attribute=mouth-angles-up")
    assert r.status_code == 200 and int(r.headers["X-Mesh-Version"]) == version and float(r.headers["X-Value"]) == 0
    direction = edit.unpack_delta(r.content)
    assert set(direction) == {"skin", "eyes", "teeth"} and ch.version == version  # a read: no new mesh
    r = c.post("/api/characters/hero-0/attribute", json={"name": "mouth-angles-up", "value": 0.7, "base": version})
    exact = edit.unpack_delta(r.content)["skin"]
    index, rows = direction["skin"]
    assert np.isin(exact[0], index).all() and 100 < len(index) < len(start["skin"]) / 4
    preview = start["skin"][index] + 0.7 * rows
    final = ch.sent["skin"][index]
    np.testing.assert_allclose(preview[:, :3], final[:, :3], atol=2e-6)  # metres: the head is linear in β
    normal = preview[:, 3:] / np.linalg.norm(preview[:, 3:], axis=1, keepdims=True)
    cos = np.einsum("ij,ij->i", normal, final[:, 3:])  # a linear step of the normals: a preview's shading
    assert np.quantile(cos, 0.99) > np.cos(np.radians(3)) and cos.min() > np.cos(np.radians(15))
    r = c.get("/api/characters/hero-0/direction?attribute=tex-beard-shadow-more")
    assert r.status_code == 400 and "geometry attribute" in r.json()["error"]
    r = c.get("/api/characters/hero-0/direction?attribute=nose-bigger")
    assert r.status_code == 400 and "unknown attribute 'nose-bigger'" in r.json()["error"]


def test_bad_requests_get_a_message_naming_the_field(client):
    c = client
    r = c.post("/api/characters/hero-0/attribute", json={"name": "nose-base-down", "value": 5})
    assert r.status_code == 400 and r.json()["error"] == "attribute 'nose-base-down': value 5 is outside [-1, 1]"
    r = c.post("/api/characters/hero-0/attribute", json={"name": "nose-bigger", "value": 0.1})
    assert r.status_code == 400 and "unknown attribute 'nose-bigger'" in r.json()["error"]
    r = c.post("/api/characters/hero-0/settings", json={"impressions": {"smart": 1, "silly": 1}})
    assert r.status_code == 400 and r.json()["error"].startswith("impressions: contradictory")
    r = c.post("/api/characters/hero-0/settings", json={"lambda": "big"})
    assert r.status_code == 400 and r.json()["error"].startswith("lambda: must be a number")
    r = c.post("/api/characters/hero-0/settings", json={"seed": 1.5})
    assert r.status_code == 400 and r.json()["error"].startswith("seed: must be a whole number")
    r = c.request("POST", "/api/characters/hero-0/attribute", content=b"value=1",
                  headers={"Content-Type": "text/plain"})
    assert r.status_code == 400 and "JSON" in r.json()["error"]
    r = c.get("/api/characters/..%2F..%2Fetc%2Fpasswd")  # a name is looked up, never opened
    assert r.status_code == 404 and "error" in r.json()
    r = c.get("/api/characters/office.toml")
    assert r.status_code == 404 and r.json()["error"].startswith("character: no character 'office.toml'")
    r = c.get("/api/nothing-here")
    assert r.status_code == 404 and "error" in r.json()
    r = c.get("/api/characters/hero-0/export/glb")  # nothing synthesized yet: what a build makes is unknown
    assert r.status_code == 400 and "Synthesize" in r.json()["error"]
    assert "Traceback" not in r.text


def test_limits_host_and_body_size(client):
    assert client.get("/api/health", headers={"Host": "attacker.example:80"}).status_code == 403
    r = client.request("POST", "/api/characters/hero-0/settings", content=b"{" + b" " * MAX_BODY + b"}",
                       headers={"Content-Type": "application/json"})
    assert r.status_code == 413 and "above" in r.json()["error"]


def test_one_synthesis_per_character(client):
    c = client
    assert c.post("/api/characters/hero-0/synthesize", json={}).status_code == 202
    r = c.post("/api/characters/hero-0/synthesize", json={})
    assert r.status_code == 409 and "a synthesis of hero-0 is running" in r.json()["error"]
    r = c.post("/api/characters/hero-0/attribute", json={"name": "nose-base-down", "value": 0.1})
    assert r.status_code == 409  # no edits under a running synthesis
    c.release.set()
    run = c.app.app.state.engine.runs["hero-0"]  # (the limits middleware wraps the Starlette app)
    assert run.finished.wait(30)
    assert run.events[-1]["type"] == "failed" and "stand-in job ends here" in run.events[-1]["message"]


def test_mesh_updates_undo_redo(client):
    c = client
    r = c.get("/api/characters/hero-0/face.glb")
    assert r.content[:4] == b"glTF"
    version = int(r.headers["X-Mesh-Version"])
    r = c.post("/api/characters/hero-0/attribute", json={"name": "nose-base-down", "value": 0.6, "base": version})
    changed = edit.unpack_delta(r.content)
    assert 0 < len(changed["skin"][0]) < 1000 and float(r.headers["X-Value"]) == 0.6
    r = c.post("/api/characters/hero-0/lock", json={"name": "nose-base-down", "locked": True})
    assert r.json()["locked"] == {"nose-base-down": 0.6}
    assert c.post("/api/characters/hero-0/undo", json={}).json()["locked"] == {}
    assert c.post("/api/characters/hero-0/undo", json={}).json()["values"].get("nose-base-down") is None
    assert c.post("/api/characters/hero-0/redo", json={}).json()["values"]["nose-base-down"] == 0.6
    r = c.get("/api/characters/hero-0/mesh?base=-1&source=history&index=0")  # compare: the state before
    assert len(edit.unpack_delta(r.content)["skin"][0]) > 4000  # a full mesh for an unknown base


def test_save_writes_face_file_and_keys_and_keeps_a_backup(client, tiny):
    c = client
    c.post("/api/characters/hero-0/attribute", json={"name": "nose-base-down", "value": 0.6})
    c.post("/api/characters/hero-0/lock", json={"name": "mouth-angles-up", "locked": True})
    c.post("/api/characters/hero-0/settings", json={"impressions": {"smart": 2.0}, "strength": "strong"})
    r = c.post("/api/characters/pair-0/attribute", json={"name": "nose-base-down", "value": 0.3})
    r = c.post("/api/save", json={})
    assert r.status_code == 400 and "one of the 2 characters of group 'pair'" in r.json()["error"]
    c.post("/api/characters/pair-0/undo", json={})
    r = c.post("/api/save", json={})
    assert r.status_code == 200, r.text
    assert (tiny.parent / (tiny.name + BACKUP_SUFFIX)).read_text() == TINY
    data = tomllib.loads(tiny.read_text())
    g = data["group"][0]
    assert g["face"] == "faces/tiny-hero-0.json" and g["impressions"] == {"smart": 2.0} and g["strength"] == "strong"
    assert set(g["locked"]) == {"mouth-angles-up"} and data["group"][1] == tomllib.loads(TINY)["group"][1]
    face = json.loads((tiny.parent / g["face"]).read_text())
    assert face["written_by"] == STUDIO_MARK and face["face"]["attributes"]["nose-base-down"] == 0.6
    assert "# a one-character recipe" in tiny.read_text()


def test_save_never_replaces_a_file_the_studio_did_not_write(client, tiny):
    (tiny.parent / "faces").mkdir()
    mine = tiny.parent / "faces" / "tiny-hero-0.json"
    mine.write_text('{"face": {}}')
    client.post("/api/characters/hero-0/attribute", json={"name": "nose-base-down", "value": 0.6})
    r = client.post("/api/save", json={})
    assert r.status_code == 400 and "did not write" in r.json()["error"]
    assert mine.read_text() == '{"face": {}}' and tiny.read_text() == TINY


def test_a_phrase_session_has_nothing_to_save_into(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    c = Client(Project(None, use_cache=False))
    info = c.get("/api/project").json()
    assert info["can_save"] is False and len(info["attributes"]) > 200
    c.post("/api/characters/person-0/attribute", json={"name": "nose-base-down", "value": 0.6})
    r = c.post("/api/save", json={})
    assert r.status_code == 400 and "no recipe file" in r.json()["error"]
    c.close()
    assert list(tmp_path.iterdir()) == []


def test_nothing_but_the_cli_imports_the_studio():
    users = [p for p in (ROOT / "crowdgen").rglob("*.py") if "studio" not in p.parts
             and "crowdgen.studio" in p.read_text()]
    assert [p.relative_to(ROOT).as_posix() for p in users] == ["crowdgen/cli/main.py"]
