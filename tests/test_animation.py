"""crowdgen.body.animation and crowdgen.body.bvh: idle loops (breathing, weight shift with planted
feet, head, blinks), the BVH reader and MakeHuman poses retargeted onto the game_engine rig."""
from __future__ import annotations

import numpy as np
import pytest

from crowdgen.body import BodyParams, body_preset, build_body, load_body_model
from crowdgen.body import animation as an
from crowdgen.body import skeleton as sk
from crowdgen.body.bvh import parse_bvh, read_bvh
from crowdgen.errors import AssetError, UnknownNameError
from crowdgen.face import Face, Macro

needs_poses = pytest.mark.skipif(not an.POSES_DIR.is_dir(), reason="MakeHuman CC0 poses not present")


def _body(model, body_model, role, seed, pose):
    preset = body_preset(role, seed, pose=pose)
    face = Face(preset.macro(Macro(caucasian=1.0)))
    params = BodyParams(height=preset.body_params.height, proportions=preset.body_params.proportions,
                        clothing=preset.body_params.clothing, pose=pose)
    return build_body(face.macro, params, model.geometry(face), seed, face_model=model, model=body_model)


@pytest.fixture(scope="module")
def body_model():
    return load_body_model()


@pytest.fixture(scope="module")
def standing(model, body_model):
    return _body(model, body_model, "man", 3, "idle")


@pytest.fixture(scope="module")
def seated(model, body_model):
    return _body(model, body_model, "woman", 4, "sit")


@pytest.fixture(scope="module")
def standing_idle(standing):
    return an.idle_clip(standing, 11)


def _frames_of(body, clip, part_names=None, select=None):
    """(F, k, 3) skinned points of the chosen parts (and rows) over every frame of ``clip``."""
    mats = an.skinning_matrices(body, clip)
    out = []
    for part, j, w in zip(body.parts, body.joints, body.weights):
        if part_names is not None and part.name not in part_names:
            continue
        rows = np.arange(len(part.positions)) if select is None else select(body, part)
        if len(rows):
            out.append(np.stack([sk.skin_points(part.positions[rows], j[rows], w[rows].astype(np.float64), m)
                                 for m in mats]))
    return np.concatenate(out, axis=1)


def _soles(body, part):
    """Rows of a part within 3 cm of the floor in the body's own pose."""
    i = [p.name for p in body.parts].index(part.name)
    return np.flatnonzero(body.posed_parts()[i].positions[:, 1] < 0.03)


# ------------------------------------------------------------------ clips and idle
def test_idle_clip_shapes_and_dtypes(standing, standing_idle):
    clip = standing_idle
    n_joints = len(standing.skeleton.joints)
    assert clip.n_frames == 121 and clip.fps == 30.0 and clip.duration == pytest.approx(4.0) and clip.loop
    assert clip.joints == standing.skeleton.joints and n_joints == 56  # the rig's 53 + jaw, eye_l, eye_r
    assert clip.rotations.shape == (121, n_joints, 4) and clip.rotations.dtype == np.float32
    assert clip.translations.shape == (121, n_joints, 3) and clip.translations.dtype == np.float32
    assert clip.times.shape == (121,) and clip.times[-1] == pytest.approx(4.0)
    assert np.abs(np.linalg.norm(clip.rotations, axis=-1) - 1).max() < 1e-6
    assert set(clip.morph_weights) == {"eyeBlinkLeft", "eyeBlinkRight"}
    for w in clip.morph_weights.values():
        assert w.shape == (121,) and w.dtype == np.float32
    # quaternions stay in one hemisphere from frame to frame (interpolation never flips)
    assert ((clip.rotations[1:] * clip.rotations[:-1]).sum(-1) > 0).all()


def test_pose_clip_is_the_gltf_skin_pose(seated):
    clip, skin = an.pose_clip(seated), seated.gltf_skin()
    np.testing.assert_allclose(clip.translations[0], skin["translations"], atol=1e-6)
    np.testing.assert_allclose(clip.rotations[0], skin["rotations"], atol=1e-6)
    np.testing.assert_allclose(clip.local_matrices()[0], seated.skeleton.local, atol=1e-6)


def test_idle_loop_closes_seamlessly(standing_idle):
    clip = standing_idle
    assert np.array_equal(clip.rotations[0], clip.rotations[-1])
    assert np.array_equal(clip.translations[0], clip.translations[-1])
    for w in clip.morph_weights.values():
        assert w[0] == w[-1]
    # the step across the loop's seam is an ordinary step, not a jump
    step = np.abs(np.diff(clip.rotations, axis=0)).max(axis=(1, 2))
    assert step[-1] <= 2 * np.median(step) + 1e-6


def test_standing_idle_moves_with_feet_planted(standing, standing_idle):
    clip = standing_idle
    world = an.world_matrices(clip.local_matrices(), standing.parents)
    pelvis = world[:, standing.skeleton.index("pelvis"), :3, 3]
    assert np.ptp(pelvis[:, 0]) > 0.02  # the weight shift is there (±1.5 cm, scaled by the seed)
    soles = _frames_of(standing, clip, ("skin", "shoes"), _soles)
    base = soles[:1]
    assert soles.shape[1] > 100
    slide = np.linalg.norm(soles - base, axis=2).max()
    assert slide < 0.01, slide  # measured 3 mm (ankle vertices with some calf weight)
    low = soles[:, :, 1].min(axis=1)
    assert np.abs(low).max() < 0.01  # neither sinking nor lifting off
    # the head moves a little, not much
    head = world[:, standing.skeleton.index("head"), :3, 3]
    assert 0.003 < np.ptp(head, axis=0).max() < 0.05


def test_seated_idle_stays_seated(seated):
    clip = an.idle_clip(seated, 5)
    world = an.world_matrices(clip.local_matrices(), seated.parents)
    names = seated.skeleton.joints
    lower = [i for i, n in enumerate(names) if n in ("Root", "pelvis") or n.split("_")[0] in ("thigh", "calf",
                                                                                               "foot", "ball")]
    assert len(lower) == 10
    assert np.abs(world[:, lower] - world[:1, lower]).max() < 1e-6  # seat and legs do not move
    seat = _frames_of(seated, clip, ("skin", "outfit", "shoes"), lambda b, p: np.flatnonzero(
        np.isin(b.joints[[q.name for q in b.parts].index(p.name)], lower).all(axis=1)))
    assert np.abs(seat - seat[:1]).max() < 1e-5
    chest = world[:, names.index("spine_03"), :3, :3]
    angle = np.degrees(np.arccos(np.clip((np.trace(np.swapaxes(chest[:1], 1, 2) @ chest, axis1=1, axis2=2) - 1) / 2,
                                         -1, 1)))
    assert 0.3 < angle.max() < 5  # it breathes
    hands = world[:, [names.index("hand_l"), names.index("hand_r")], :3][..., 3]
    assert np.ptp(hands, axis=0).max() < 0.015  # hands at a desk barely move (measured 1.1 cm, forward)


def test_blinks(standing_idle):
    w = standing_idle.morph_weights["eyeBlinkLeft"]
    assert np.array_equal(w, standing_idle.morph_weights["eyeBlinkRight"])
    assert w.min() >= 0 and w.max() == 1.0
    assert (w > 0).sum() <= 6  # ~150 ms per blink at 30 fps, one or two blinks
    rng = np.random.default_rng(0)
    for seconds in (4.0, 9.0, 20.0, 31.0):
        n = int(seconds * 30) + 1
        track = an.blink_track(n, 30, rng)
        peaks = np.flatnonzero(track[:-1] == 1.0) / 30
        assert len(peaks) >= 1 and track.min() >= 0 and track.max() <= 1
        gaps = np.diff(np.concatenate([peaks, peaks[:1] + seconds]))
        assert gaps.min() >= 2 - 1 / 30 and gaps.max() <= 6 + 1 / 30, (seconds, gaps)
        on = np.diff(np.concatenate([[0], (track[:-1] > 0).astype(int), [0]]))
        assert ((np.flatnonzero(on < 0) - np.flatnonzero(on > 0)) <= 5).all()  # each blink ≤ 5 frames
    assert not an.blink_track(31, 30, rng).any()  # a 1 s loop has no room for a blink


def test_seeds_give_phases_and_same_seed_same_clip(standing, standing_idle):
    again = an.idle_clip(standing, 11)
    assert np.array_equal(again.rotations, standing_idle.rotations)
    assert np.array_equal(again.translations, standing_idle.translations)
    assert np.array_equal(again.morph_weights["eyeBlinkLeft"], standing_idle.morph_weights["eyeBlinkLeft"])
    other = an.idle_clip(standing, 12)
    j = standing.skeleton.index("spine_02")
    assert np.abs(other.rotations[:, j] - standing_idle.rotations[:, j]).max() > 1e-3
    pelvis = standing.skeleton.index("pelvis")
    a, b = standing_idle.translations[:, pelvis, 0], other.translations[:, pelvis, 0]
    assert np.argmax(a) != np.argmax(b)  # the weight shift peaks at another time
    peaks = {tuple(np.flatnonzero(an.idle_clip(standing, s).morph_weights["eyeBlinkLeft"] == 1)) for s in range(6)}
    assert len(peaks) >= 4


def test_idle_arguments_are_checked(standing):
    from crowdgen.errors import ValueRangeError

    with pytest.raises(ValueRangeError):
        an.idle_clip(standing, -1)
    with pytest.raises(ValueRangeError):
        an.idle_clip(standing, 1, seconds=0)
    clip = an.idle_clip(standing, 1, seconds=2.5, fps=24)
    assert clip.n_frames == 61 and clip.duration == pytest.approx(2.5)


# ------------------------------------------------------------------ BVH reader
TINY = """HIERARCHY
ROOT hips
{
  OFFSET 0 0 1
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT knee
  {
    OFFSET 0 0 -0.5
    CHANNELS 3 Xrotation Yrotation Zrotation
    End Site
    {
      OFFSET 0 0 -0.5
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
0 0 1 0 0 0 0 0 0
1 0 1 90 30 0 45 0 0
"""


def test_bvh_reader_tree_channels_and_rotation_order():
    b = parse_bvh(TINY, "tiny.bvh")
    assert b.joints == ("hips", "knee") and b.parents.tolist() == [-1, 0]
    assert b.n_frames == 2 and b.fps == pytest.approx(25.0)
    np.testing.assert_array_equal(b.rest_positions(), [[0, 0, 1], [0, 0, 0.5]])
    np.testing.assert_allclose(b.rest_end_sites()[1], [0, 0, 0])
    assert np.isnan(b.end_sites[0]).all()
    rot = b.local_rotations()
    eye = np.eye(3)
    expected = sk.axis_angle(eye[2], np.pi / 2) @ sk.axis_angle(eye[0], np.pi / 6)  # Z then X, as listed
    np.testing.assert_allclose(rot[1, 0], expected, atol=1e-12)
    np.testing.assert_allclose(rot[1, 1], sk.axis_angle(eye[0], np.pi / 4), atol=1e-12)
    np.testing.assert_allclose(b.positions()[1, 0], [1, 0, 1])
    posed = b.posed_positions()
    np.testing.assert_allclose(posed[1, 1], [0, 0, 1] + expected @ [0, 0, -0.5], atol=1e-12)


@pytest.mark.parametrize("edit, line, words", [
    (("0 0 -0.5\n", "0 zero -0.5\n"), 8, "expected a number"),
    (("CHANNELS 3 Xrotation", "CHANNELS 3 Wrotation"), 9, "unknown channel"),
    (("1 0 1 90 30 0 45 0 0\n", "1 0 1 90 30 0 45 0\n"), 20, "need 18 values, found 17"),
    (("1 0 1 90 30 0 45 0 0\n", "1 0 1 90 30 0 45 0 x\n"), 20, "expected a channel value"),
    (("MOTION", "MOTON"), 16, "expected 'MOTION'"),
    (("Frames: 2", "Frames: two"), 17, "whole number"),
])
def test_malformed_bvh_names_file_and_line(tmp_path, edit, line, words):
    path = tmp_path / "broken.bvh"
    path.write_text(TINY.replace(*edit))
    with pytest.raises(AssetError) as err:
        read_bvh(path)
    assert f"{path}:{line}" in str(err.value) and words in str(err.value), str(err.value)


def test_truncated_and_missing_bvh(tmp_path):
    path = tmp_path / "cut.bvh"
    path.write_text(TINY[:TINY.index("End Site")])
    with pytest.raises(AssetError, match=r"cut\.bvh:9: malformed BVH: the file ends"):
        read_bvh(path)
    with pytest.raises(AssetError, match="cannot read BVH file"):
        read_bvh(tmp_path / "nothing.bvh")


def test_bvh_of_another_skeleton_is_refused(tmp_path, standing):
    path = tmp_path / "tiny.bvh"
    path.write_text(TINY)
    with pytest.raises(AssetError, match=r"tiny\.bvh: not a MakeHuman default-skeleton BVH: no joint spine05"):
        an.bvh_clip(standing, path)


def test_missing_pose_folder_and_unknown_clip(tmp_path, standing):
    with pytest.raises(AssetError, match="BVH pose folder is missing"):
        an.available_clips(tmp_path / "nowhere")
    (tmp_path / "walk.bvh").write_text(TINY)
    assert an.available_clips(tmp_path) == ["walk"]
    with pytest.raises(UnknownNameError, match="unknown BVH clip 'wlak'"):
        an.bvh_clip(standing, "wlak", folder=tmp_path)


# ------------------------------------------------------------------ retargeting MakeHuman's poses
@needs_poses
def test_available_clips():
    names = an.available_clips()
    assert len(names) == 15 and {"sit01", "standing01", "run01"} <= set(names)


@needs_poses
@pytest.mark.parametrize("name", ["standing01", "standing02", "standing03"])
def test_standing_bvh_retargets_onto_the_rig(standing, name):
    clip = an.bvh_clip(standing, name)
    assert clip.name == name and clip.n_frames == 1 and not clip.loop and clip.morph_weights == {}
    assert np.isfinite(clip.rotations).all() and np.isfinite(clip.translations).all()
    assert np.abs(np.linalg.norm(clip.rotations, axis=-1) - 1).max() < 1e-6
    # bone lengths are the body's
    np.testing.assert_allclose(clip.translations[0, 1:], standing.skeleton.rest_local[1:, :3, 3], atol=1e-6)
    parts = an.posed_parts(standing, clip, 0)
    shoes = parts[[p.name for p in parts].index("shoes")].positions
    assert abs(shoes[:, 1].min()) < 1e-4  # the soles stand on the floor
    if name != "standing01":  # (its relaxed left leg is straight, and stops 7 mm short)
        for side in (shoes[:, 0] > 0, shoes[:, 0] < 0):  # both feet
            assert -1e-3 < shoes[side, 1].min() < 0.005
    top = max(p.positions[:, 1].max() for p in parts if p.name != "hair")
    assert top > 0.95 * standing.metrics["height_m"]  # it stands
    world = an.world_matrices(clip.local_matrices(), standing.parents)[0]
    for side in "lr":  # the feet are under the body, the hands below the shoulders
        assert world[standing.skeleton.index(f"foot_{side}"), 1, 3] < 0.15
        assert world[standing.skeleton.index(f"hand_{side}"), 1, 3] < world[standing.skeleton.index(
            f"upperarm_{side}"), 1, 3]


@needs_poses
def test_sit_bvh_sits(standing):
    clip = an.bvh_clip(standing, "sit01")  # MakeHuman's sit01 sits on the floor, leaning on a hand
    parts = an.posed_parts(standing, clip, 0)
    top = max(p.positions[:, 1].max() for p in parts)
    low = min(p.positions[:, 1].min() for p in parts)
    assert abs(low) < 1e-6 and top < 0.6 * standing.metrics["height_m"]
    world = an.world_matrices(clip.local_matrices(), standing.parents)[0]
    assert world[standing.skeleton.index("pelvis"), 1, 3] < 0.25


@needs_poses
def test_bvh_root_motion_is_kept_body_sized(tmp_path, standing):
    text = (an.POSES_DIR / "standing02.bvh").read_text()
    head, frame = text.rsplit("Frame Time:", 1)[0], text.strip().splitlines()[-1].split()
    moved = list(frame)
    moved[0] = str(float(frame[0]) + 2.0)  # the root steps 2 file units (2 dm) to its left (+x)
    moved[2] = str(float(frame[2]) + 1.0)  # and rises 1 dm
    path = tmp_path / "step.bvh"
    path.write_text(head.replace("Frames: 1", "Frames: 2") + "Frame Time: 0.5\n" + " ".join(frame) + "\n"
                    + " ".join(moved) + "\n")
    clip = an.bvh_clip(standing, path)
    assert clip.n_frames == 2 and clip.fps == 2.0
    step = clip.translations[1, 0] - clip.translations[0, 0]
    b = read_bvh(path)
    rest, bind = b.rest_positions(), standing.skeleton.bind
    leg_bvh = (np.linalg.norm(rest[b.index("lowerleg01.L")] - rest[b.index("upperleg01.L")])
               + np.linalg.norm(rest[b.index("foot.L")] - rest[b.index("lowerleg01.L")]))
    leg_body = (np.linalg.norm(bind[standing.skeleton.index("calf_l"), :3, 3] - bind[standing.skeleton.index(
        "thigh_l"), :3, 3]) + np.linalg.norm(bind[standing.skeleton.index("foot_l"), :3, 3]
                                            - bind[standing.skeleton.index("calf_l"), :3, 3]))
    np.testing.assert_allclose(step, [2.0 * leg_body / leg_bvh, 1.0 * leg_body / leg_bvh, 0.0], atol=1e-5)
    np.testing.assert_array_equal(clip.rotations[0], clip.rotations[1])
