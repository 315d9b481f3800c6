"""MPEG-4 face models: a triangle mesh with labelled feature points, and the face "Mike".

Consumes a mesh (Wavefront OBJ, or PLY in ASCII or binary) and a feature-point file — facelab's
TOML (``facelab-fdp/1``, described in docs/mike.md) or Xface's XML ``.fdp`` (MPEG4.md §7.1) —
and produces a :class:`FaceModel`: neutral vertices in the head frame (FORMATS.md: +x toward the
face's own left, +y up, +z toward the viewer, mm), triangles, feature point id → vertex index,
and named vertex regions. :data:`SKIN_RGB` / :data:`REGION_RGB` and :func:`triangle_colors_rgb` are
the one definition of the face's display colours (skin, lips, mouth, eyes) that the 3-D view and
the video export share. :func:`load_mike` loads facelab's own face from resources/mike/
(built by tools/build_mike.py). The FAPU of a face come from its own feature points
(:meth:`FaceModel.fapu`, :func:`pipeline.mpeg4.fapu.fapu_from_feature_points`).
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import numpy as np

from pipeline.core.errors import FacelabError
from pipeline.formats.common import load_toml
from pipeline.mpeg4.fapu import FAPU, fapu_from_feature_points
from resources import resource_path

#: The kind of facelab's feature-point file: ``format = "facelab-fdp/1"``.
KIND = "fdp"
#: Display colour of the skin, 8-bit RGB.
SKIN_RGB = (225, 180, 150)
#: Display colours of named regions, 8-bit RGB, applied in this order (later ones win) to the
#: triangles whose three vertices all lie in the region; a region of one vertex (Mike's iris is
#: the eyeball's front pole) colours the triangles around that vertex.
REGION_RGB = {"upper_lip": (190, 110, 110), "lower_lip": (190, 110, 110),
              "mouth_cavity": (90, 30, 40), "left_eyeball": (235, 235, 235),
              "right_eyeball": (235, 235, 235), "left_iris": (40, 60, 90),
              "right_iris": (40, 60, 90)}
MIKE_FOLDER = resource_path("mike")


@dataclass(frozen=True)
class FaceModel:
    """A neutral MPEG-4 face.

    Attributes
    ----------
    vertices_mm : (V, 3) float, neutral vertex positions, head frame, mm.
    triangles : (F, 3) int, vertex indices, counter-clockwise seen from outside.
    feature_points : feature point id (``"8.1"``) → vertex index.
    regions : name → (K,) int vertex indices. Names the decoder uses: ``inner_lip`` (the inner
        lip contour, moved only by FAPs 4–13), ``left_eyeball`` / ``right_eyeball`` (rotated by
        FAPs 23–26); others (``upper_lip``, ``lower_lip``, ``left_iris``, ``mouth_cavity`` …)
        are for display.
    name : a label for messages.
    """
    vertices_mm: np.ndarray
    triangles: np.ndarray
    feature_points: dict[str, int]
    regions: dict[str, np.ndarray] = field(default_factory=dict)
    name: str = "face"

    def __post_init__(self) -> None:
        v, f = np.asarray(self.vertices_mm), np.asarray(self.triangles)
        if v.ndim != 2 or v.shape[1] != 3 or not np.all(np.isfinite(v)):
            raise FacelabError(f"vertices have shape {v.shape} (or are not finite); expected (V, 3)",
                               field=self.name)
        if f.ndim != 2 or f.shape[1] != 3 or (f.size and (f.min() < 0 or f.max() >= len(v))):
            raise FacelabError(f"triangles have shape {f.shape} or indices outside 0..{len(v) - 1}",
                               field=self.name)
        bad = {k: i for k, i in self.feature_points.items() if not 0 <= int(i) < len(v)}
        if bad:
            raise FacelabError(f"feature points refer to vertices that do not exist (the mesh has "
                               f"{len(v)}): {bad}", field=self.name)
        for key, idx in self.regions.items():
            idx = np.asarray(idx)
            if idx.size and (idx.min() < 0 or idx.max() >= len(v)):
                raise FacelabError(f"region {key!r} refers to vertices outside 0..{len(v) - 1}",
                                   field=self.name)

    @property
    def n_vertices(self) -> int:
        return int(len(self.vertices_mm))

    def positions(self) -> dict[str, np.ndarray]:
        """Feature point id → (3,) neutral position, mm."""
        return {k: np.asarray(self.vertices_mm[i], dtype=float) for k, i in self.feature_points.items()}

    def fapu(self) -> FAPU:
        """The face's FAPU, from its own neutral feature points."""
        return fapu_from_feature_points(self.positions())

    def missing(self, required) -> list[str]:
        """The ids in ``required`` that this face does not label, in the given order."""
        return [k for k in required if k not in self.feature_points]

    def require(self, required, *, purpose: str = "the FAP decoder") -> None:
        """Raise a :class:`FacelabError` listing the feature points in ``required`` it lacks."""
        missing = self.missing(required)
        if missing:
            raise FacelabError(f"{purpose} needs feature points this face does not label: "
                               f"{', '.join(missing)}", field=self.name)


def triangle_colors_rgb(face: FaceModel) -> np.ndarray:
    """(F, 3) uint8 RGB display colour of each triangle of ``face``.

    :data:`SKIN_RGB`, except triangles whose three vertices all lie in a region named in
    :data:`REGION_RGB` (lips, mouth cavity, eyeballs, irises), which take its colour, and the
    triangles around a one-vertex region (the iris: the eyeball's pole); a face without those
    regions is all skin.
    """
    tri = np.asarray(face.triangles)
    colors = np.tile(np.array(SKIN_RGB, np.uint8), (len(tri), 1))
    for name, rgb in REGION_RGB.items():
        if name in face.regions:
            index = np.asarray(face.regions[name], dtype=np.int64)
            member = np.zeros(face.n_vertices, bool)
            member[index] = True
            inside = member[tri].any(axis=1) if len(index) == 1 else member[tri].all(axis=1)
            colors[inside] = rgb
    return colors


# --- meshes --------------------------------------------------------------------------------

def read_obj(path: str | PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and triangles (F, 3) of a Wavefront OBJ file; polygons are fanned."""
    path = Path(path)
    vertices, triangles = [], []
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as error:
        raise FacelabError(f"cannot read the mesh: {error.strerror}", path=path) from error
    for number, line in enumerate(text.splitlines(), 1):
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        try:
            if tokens[0] == "v":
                vertices.append([float(t) for t in tokens[1:4]])
                if len(vertices[-1]) != 3:
                    raise ValueError("a vertex needs x, y and z")
            elif tokens[0] == "f":
                idx = [int(t.split("/")[0]) for t in tokens[1:]]
                idx = [i - 1 if i > 0 else len(vertices) + i for i in idx]
                if len(idx) < 3:
                    raise ValueError("a face needs at least 3 vertices")
                triangles += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
        except ValueError as error:
            raise FacelabError(f"{error}: {line.strip()!r}", path=path, field=f"line {number}") \
                from error
    return _mesh_arrays(vertices, triangles, path)


def _mesh_arrays(vertices, triangles, path) -> tuple[np.ndarray, np.ndarray]:
    v = np.array(vertices, dtype=float).reshape(-1, 3)
    f = np.array(triangles, dtype=np.int64).reshape(-1, 3)
    if not len(v) or not len(f):
        raise FacelabError(f"the mesh has {len(v)} vertices and {len(f)} faces", path=path)
    if f.min() < 0 or f.max() >= len(v):
        raise FacelabError(f"a face uses a vertex outside 1..{len(v)}", path=path)
    return v, f


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
              "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
              "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}


def read_ply(path: str | PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and triangles (F, 3) of a PLY file (ascii or binary); polygons are fanned."""
    path = Path(path)
    data = path.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise FacelabError("not a PLY file (no 'ply' … 'end_header')", path=path)
    header = data[:end].decode("ascii", errors="replace").splitlines()
    body = data[data.index(b"\n", end) + 1:]
    fmt = "ascii"
    elements: list[tuple[str, int, list[list[str]]]] = []   # (name, count, properties)
    for line in header[1:]:
        tokens = line.split()
        if not tokens:
            continue
        if tokens[0] == "format":
            fmt = tokens[1]
        elif tokens[0] == "element":
            elements.append((tokens[1], int(tokens[2]), []))
        elif tokens[0] == "property" and elements:
            elements[-1][2].append(tokens[1:])
    order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(fmt)
    if fmt != "ascii" and order is None:
        raise FacelabError(f"PLY format {fmt!r} is not ascii or binary", path=path)
    reader = _PlyAscii(body) if order is None else _PlyBinary(body, order)
    vertices, faces = None, []
    for name, count, props in elements:
        rows = [reader.row(props, path) for _ in range(count)]
        if name == "vertex":
            names = [p[-1] for p in props]
            try:
                cols = [names.index(c) for c in "xyz"]
            except ValueError as error:
                raise FacelabError("the vertex element has no x, y, z", path=path) from error
            vertices = [[row[c] for c in cols] for row in rows]
        elif name == "face":
            lists = [i for i, p in enumerate(props) if p[0] == "list"]
            if not lists:
                raise FacelabError("the face element has no vertex index list", path=path)
            for row in rows:
                idx = [int(i) for i in row[lists[0]]]
                faces += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
    if vertices is None:
        raise FacelabError("the PLY file has no vertex element", path=path)
    return _mesh_arrays(vertices, faces, path)


class _PlyAscii:
    def __init__(self, body: bytes) -> None:
        self.tokens = body.decode("ascii", errors="replace").split()
        self.at = 0

    def _next(self, path) -> str:
        if self.at >= len(self.tokens):
            raise FacelabError("the PLY body ends early", path=path)
        self.at += 1
        return self.tokens[self.at - 1]

    def row(self, props, path) -> list:
        out: list[float | list[float]] = []
        for p in props:
            if p[0] == "list":
                n = int(self._next(path))
                out.append([float(self._next(path)) for _ in range(n)])
            else:
                out.append(float(self._next(path)))
        return out


class _PlyBinary:
    def __init__(self, body: bytes, order: str) -> None:
        self.body, self.order, self.at = body, order, 0

    def _read(self, kind: str, path, n: int = 1) -> np.ndarray:
        dtype = np.dtype(self.order + _PLY_TYPES[kind])
        size = dtype.itemsize * n
        if self.at + size > len(self.body):
            raise FacelabError("the PLY body ends early", path=path)
        out = np.frombuffer(self.body, dtype=dtype, count=n, offset=self.at)
        self.at += size
        return out

    def row(self, props, path) -> list:
        out = []
        for p in props:
            if p[0] == "list":
                n = int(self._read(p[1], path)[0])
                out.append(self._read(p[2], path, n).tolist())
            else:
                out.append(float(self._read(p[0], path)[0]))
        return out


def read_mesh(path: str | PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and triangles (F, 3) of an ``.obj`` or ``.ply`` file."""
    suffix = Path(path).suffix.lower()
    if suffix == ".obj":
        return read_obj(path)
    if suffix == ".ply":
        return read_ply(path)
    raise FacelabError(f"mesh format {suffix!r} is not .obj or .ply", path=path)


# --- feature-point files -------------------------------------------------------------------

def read_feature_points(path: str | PathLike) -> dict:
    """Read a facelab TOML (``facelab-fdp/1``) or Xface XML ``.fdp`` feature-point file.

    Returns
    -------
    dict with ``feature_points`` (id → vertex index), ``regions`` (name → index array),
    ``mesh`` (file named by the file, or None), ``unit_mm`` (mm per mesh unit), ``name``.
    Xface areas of influence become regions ``aoi:<id>``.
    """
    path = Path(path)
    if path.suffix.lower() == ".toml":
        return _read_toml(path)
    return _read_xface(path)


def _read_toml(path: Path) -> dict:
    doc = load_toml(path, kind=KIND)
    points = doc.get("feature_points", {})
    for key, value in points.items():
        if not isinstance(value, int) or isinstance(value, bool):
            raise FacelabError(f"vertex index {value!r} is not an integer", path=path,
                               field=f"feature_points.{key}")
    regions = {k: np.asarray(v, dtype=np.int64) for k, v in doc.get("regions", {}).items()}
    return {"feature_points": dict(points), "regions": regions, "mesh": doc.get("mesh"),
            "unit_mm": float(doc.get("unit_mm", 1.0)), "name": str(doc.get("name", path.stem))}


def _read_xface(path: Path) -> dict:
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as error:
        raise FacelabError(f"cannot read the Xface .fdp XML: {error}", path=path) from error
    points, regions, mesh = {}, {}, None
    for element in root.iter("fdp"):
        name, index = element.get("name"), element.get("index")
        if name is None or index is None:
            raise FacelabError("an <fdp> element lacks 'name' or 'index'", path=path)
        points[name] = int(index)
        indices = element.find("indices")
        if indices is not None and indices.text:
            regions[f"aoi:{name}"] = np.array(indices.text.split(), dtype=np.int64)
    for element in root.iter("mesh"):
        mesh = element.get("file")
        break
    return {"feature_points": points, "regions": regions, "mesh": mesh, "unit_mm": 1.0,
            "name": path.stem}


def load_face(feature_points_path: str | PathLike, *, mesh_path: str | PathLike | None = None,
              required=()) -> FaceModel:
    """Load a face from a feature-point file and its mesh.

    Parameters
    ----------
    feature_points_path : facelab TOML or Xface ``.fdp``.
    mesh_path : the OBJ/PLY mesh; default the file the feature-point file names, beside it.
    required : feature point ids the caller needs; a missing one raises a
        :class:`FacelabError` that lists them all.
    """
    fdp_path = Path(feature_points_path)
    info = read_feature_points(fdp_path)
    if mesh_path is None:
        if not info["mesh"]:
            raise FacelabError("names no mesh file; give the mesh", path=fdp_path)
        mesh_path = fdp_path.parent / info["mesh"]
    vertices, triangles = read_mesh(mesh_path)
    face = FaceModel(vertices_mm=vertices * info["unit_mm"], triangles=triangles,
                     feature_points=info["feature_points"], regions=info["regions"],
                     name=str(fdp_path))
    face.require(required, purpose="this use")
    return face


def load_mike(*, required=()) -> FaceModel:
    """facelab's face "Mike" (resources/mike/, built by tools/build_mike.py)."""
    face = load_face(MIKE_FOLDER / "mike_fdp.toml", required=required)
    return FaceModel(face.vertices_mm, face.triangles, face.feature_points, face.regions,
                     name="Mike")
