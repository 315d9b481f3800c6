"""Faces: Mike's mesh and feature points, OBJ / PLY / TOML / Xface .fdp loading, bad input."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.mpeg4.face_model import FaceModel, load_face, load_mike, read_mesh, read_obj, read_ply
from pipeline.mpeg4.fap_decoder import REQUIRED_FEATURE_POINTS

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def mike() -> FaceModel:
    return load_mike()


def test_mike_is_a_low_polygon_face_like_the_papers(mike):
    assert 380 <= mike.n_vertices <= 440 and 700 <= len(mike.triangles) <= 800
    mike.require(REQUIRED_FEATURE_POINTS)
    for fp in ("2.2", "2.3", "3.1", "3.3", "3.5", "3.6", "9.15", "2.10", "9.3"):
        assert fp in mike.feature_points


def test_mike_mesh_is_a_clean_surface(mike):
    f = mike.triangles
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert counts.max() == 2                                   # manifold: no edge in 3 faces
    assert np.unique(f).size == mike.n_vertices                # no stray vertices
    v = mike.vertices_mm
    normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    assert np.all(np.linalg.norm(normals, axis=1) > 1e-6)      # no degenerate triangles
    skin = np.setdiff1d(np.arange(len(f)), np.flatnonzero(
        np.isin(f, np.concatenate([mike.regions["left_eyeball"], mike.regions["right_eyeball"]])
                ).any(axis=1)))
    front = skin[v[f[skin]].mean(axis=1)[:, 2] > 0]
    assert np.mean(normals[front, 2] > 0) > 0.97              # the face looks toward +z


def test_mike_lips_touch_in_the_neutral_face_but_are_not_joined(mike):
    p, fp = mike.vertices_mm, mike.feature_points
    np.testing.assert_allclose(p[fp["2.2"]], p[fp["2.3"]])     # MPEG4.md §1 rule 7
    assert fp["2.2"] != fp["2.3"]
    f = mike.triangles
    pairs = {tuple(sorted(e)) for t in f for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))}
    assert (min(fp["2.2"], fp["2.3"]), max(fp["2.2"], fp["2.3"])) not in pairs
    assert p[fp["8.3"], 0] > 0 > p[fp["8.4"], 0]              # left is +x
    assert p[fp["8.1"], 1] > p[fp["2.2"], 1] > p[fp["8.2"], 1]


def test_mike_fapu_from_his_own_feature_points(mike):
    q = mike.positions()
    fapu = mike.fapu()
    assert fapu.estimated == ()
    np.testing.assert_allclose(fapu.es0_mm, abs(q["3.5"][0] - q["3.6"][0]))
    np.testing.assert_allclose(fapu.mw0_mm, abs(q["8.3"][0] - q["8.4"][0]))
    np.testing.assert_allclose(fapu.mns0_mm, abs(q["9.15"][1] - q["2.2"][1]))
    np.testing.assert_allclose(fapu.ens0_mm, abs((q["3.5"][1] + q["3.6"][1]) / 2 - q["9.15"][1]))
    np.testing.assert_allclose(fapu.irisd0_mm, abs(q["3.1"][1] - q["3.3"][1]))


def test_resource_matches_the_build_script(mike):
    sys.path.insert(0, str(ROOT))
    from tools.build_mike import build
    built = build()
    np.testing.assert_allclose(built["vertices_mm"], mike.vertices_mm, atol=1e-4)
    np.testing.assert_array_equal(built["triangles"], mike.triangles)
    assert built["feature_points"] == mike.feature_points
    assert {k: sorted(r) for k, r in built["regions"].items()} == \
        {k: sorted(map(int, r)) for k, r in mike.regions.items()}


def test_every_triangle_on_the_inner_lip_rim_is_lip_coloured(mike):
    # The corners 2.4/2.5 (and 8.3/8.4) belong to both lips, so the triangles that join a lip's
    # inner rim to its outer contour at the corners are lip, not skin patches (issue #8).
    from pipeline.mpeg4.face_model import REGION_RGB, triangle_colors_rgb

    f = mike.triangles
    colors = triangle_colors_rgb(mike)
    for lip in ("upper_lip", "lower_lip"):
        rim = np.intersect1d(mike.regions[lip], mike.regions["inner_lip"])
        touching = np.isin(f, rim).any(axis=1)
        assert touching.sum() >= 2 * (len(rim) - 1)           # both sides of each rim edge
        assert (colors[touching] == REGION_RGB[lip]).all(), lip
    corners = {mike.feature_points[p] for p in ("2.4", "2.5", "8.3", "8.4")}
    assert corners <= set(mike.regions["upper_lip"]) & set(mike.regions["lower_lip"])


def _quad_mesh(rng):
    v = rng.normal(size=(6, 3))
    quads = np.array([[0, 1, 2, 3], [2, 3, 4, 5]])
    fan = np.array([[0, 1, 2], [0, 2, 3], [2, 3, 4], [2, 4, 5]])
    return v, quads, fan


def test_obj_and_ply_read_the_same_mesh(tmp_path, rng):
    v, quads, fan = _quad_mesh(rng)
    obj = tmp_path / "m.obj"
    obj.write_text("# c\nvn 0 0 1\n" + "".join(f"v {a:.17g} {b:.17g} {c:.17g}\n" for a, b, c in v)
                   + "".join("f " + " ".join(f"{i + 1}/{i + 1}/1" for i in q) + "\n" for q in quads))
    ascii_ply = tmp_path / "a.ply"
    ascii_ply.write_text(
        "ply\nformat ascii 1.0\nelement vertex 6\nproperty float x\nproperty float y\n"
        "property float z\nproperty uchar red\nelement face 2\nproperty list uchar int "
        "vertex_indices\nend_header\n"
        + "".join(f"{a:.17g} {b:.17g} {c:.17g} 7\n" for a, b, c in v)
        + "".join("4 " + " ".join(map(str, q)) + "\n" for q in quads))
    binary_ply = tmp_path / "b.ply"
    header = (b"ply\nformat binary_little_endian 1.0\nelement vertex 6\nproperty double x\n"
              b"property double y\nproperty double z\nelement face 2\n"
              b"property list uchar int vertex_indices\nend_header\n")
    body = v.astype("<f8").tobytes() + b"".join(
        np.uint8(4).tobytes() + q.astype("<i4").tobytes() for q in quads)
    binary_ply.write_bytes(header + body)
    for path, tol in ((obj, 0), (ascii_ply, 0), (binary_ply, 0)):
        got_v, got_f = read_mesh(path)
        np.testing.assert_allclose(got_v, v, atol=tol)
        np.testing.assert_array_equal(got_f, fan)
    assert read_ply(binary_ply)[0].dtype == float


def test_obj_negative_indices(tmp_path):
    obj = tmp_path / "n.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\n")
    np.testing.assert_array_equal(read_obj(obj)[1], [[0, 1, 2]])


def test_bad_obj_names_the_line(tmp_path):
    obj = tmp_path / "bad.obj"
    obj.write_text("v 0 0 0\nv 1 0 zero\n")
    with pytest.raises(FacelabError, match="line 2"):
        read_obj(obj)


def test_toml_face_with_missing_feature_points_lists_them(tmp_path):
    (tmp_path / "t.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "t.toml").write_text('format = "facelab-fdp/1"\nmesh = "t.obj"\nunit_mm = 10.0\n'
                                     '[feature_points]\n"8.1" = 0\n"2.1" = 2\n')
    face = load_face(tmp_path / "t.toml")
    np.testing.assert_allclose(face.vertices_mm[1], [10, 0, 0])
    with pytest.raises(FacelabError) as info:
        load_face(tmp_path / "t.toml", required=REQUIRED_FEATURE_POINTS)
    for fp in set(REQUIRED_FEATURE_POINTS) - {"8.1", "2.1"}:
        assert fp in str(info.value)
    assert "8.1," not in str(info.value)


def test_feature_point_outside_the_mesh_is_an_error(tmp_path):
    (tmp_path / "t.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "t.toml").write_text('format = "facelab-fdp/1"\nmesh = "t.obj"\n'
                                     '[feature_points]\n"8.1" = 3\n')
    with pytest.raises(FacelabError, match="8.1"):
        load_face(tmp_path / "t.toml")


@pytest.mark.parametrize("fmt, message", [('format = "facelab-fdp/2"', "version 2"),
                                          ('format = "facelab-labels/1"', "not facelab-fdp"),
                                          ('name = "no format"', "has no format key")])
def test_feature_point_file_of_another_format_is_refused(tmp_path, fmt, message):
    (tmp_path / "t.toml").write_text(f'{fmt}\nmesh = "t.obj"\n', encoding="utf-8")
    with pytest.raises(FacelabError, match=message) as info:
        load_face(tmp_path / "t.toml")
    assert info.value.path == str(tmp_path / "t.toml") and info.value.field == "format"


def test_xface_fdp_xml(tmp_path, mike):
    from tools.build_mike import write
    write({"vertices_mm": mike.vertices_mm, "triangles": mike.triangles,
           "feature_points": mike.feature_points, "regions": {}}, tmp_path)
    items = "".join(
        f'<fdp affects="mike.obj" index="{i}" name="{k}"><indices>{i} 0 1</indices>'
        f'<influence fap="2" type="RaisedCosInfluenceSph" weight="0.3"/></fdp>'
        for k, i in mike.feature_points.items())
    (tmp_path / "mike.fdp").write_text(
        '<xfdp><head><file version="0.2"/><fapu ENS0="45" ES0="64" IRISD0="10" MNS0="19" '
        f'MW0="52"/></head><source><entity alias="Rest" category="Expression">'
        f'<mesh file="mike.obj" format="obj"/></entity></source>{items}</xfdp>')
    face = load_face(tmp_path / "mike.fdp", required=REQUIRED_FEATURE_POINTS)
    assert face.feature_points == mike.feature_points
    np.testing.assert_array_equal(face.regions["aoi:2.1"], [mike.feature_points["2.1"], 0, 1])
    np.testing.assert_allclose(face.vertices_mm, mike.vertices_mm, atol=1e-4)
