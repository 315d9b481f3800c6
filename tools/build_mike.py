"""Build the face "Mike": resources/mike/mike.obj and resources/mike/mike_fdp.toml.

Mike is a smooth-shaded low-polygon face mask like the paper's (Savran et al., Figure 8: 408
vertices, 750 polygons): a skin surface with a mouth slit (the lips touch in the neutral face
and part when the lip FAPs say so), a jaw, cheeks, a nose, eye openings with two eyeballs, and
a small dark mouth cavity behind the lips. Its MPEG-4 feature points are labelled in the TOML
file. The skin follows the demo head surface (pipeline/demo/head_surface.py), so Mike's feature
points sit close to the demo marker layout (resources/markers.toml), in the same head frame
(+x toward the face's own left, +y up, +z toward the viewer, mm).

How it is made: points are laid out in the (x, y) plane — lip contours, eye openings, feature
points, then a hexagonal fill — and triangulated (scipy Delaunay) in a "parameter plane" where
the mouth is opened by a few millimetres; triangles inside the mouth and the eye openings are
dropped; then the points go back to their 3-D neutral places on the surface, where the upper and
lower inner lip contours coincide.

    .venv/bin/python tools/build_mike.py            # rebuild resources/mike/
    .venv/bin/python tools/build_mike.py --render   # also docs/mike_*.png (pyvista, off-screen)
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import Delaunay

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.demo.head_surface import front_surface  # noqa: E402

MOUTH_Y = -105.0        # lip line (markers.toml: lip corners at y = -105)
INNER_HALF_WIDTH = 23.0  # inner lip corners 2.4/2.5 at x = ±23
OUTER_HALF_WIDTH = 26.0  # outer lip corners 8.3/8.4 at x = ±26
OPEN_PARAM = 3.0         # half opening of the mouth in the parameter plane only
EYE_CENTRE = (32.0, -41.0)
EYE_HALF_WIDTH, EYE_HALF_HEIGHT = 13.0, 5.0   # eye opening; IRISD0 = 2 × 5 mm
EYEBALL_RADIUS = 12.0
FACE_CENTRE_Y, FACE_A, FACE_B = -51.5, 73.0, 108.0   # the mask's outline (an ellipse in x, y)


class _Points:
    """Collects 2-D points with their parameter-plane y and optional feature-point label."""

    def __init__(self) -> None:
        self.xy: list[tuple[float, float]] = []
        self.param_y: list[float] = []
        self.z_offset: list[float] = []
        self.labels: dict[str, int] = {}
        self.tags: dict[str, list[int]] = {}

    def add(self, x: float, y: float, *, param_y: float | None = None, label: str | None = None,
            tag: str | tuple[str, ...] | None = None, z_offset: float = 0.0) -> int:
        self.xy.append((float(x), float(y)))
        self.param_y.append(float(y if param_y is None else param_y))
        self.z_offset.append(z_offset)
        index = len(self.xy) - 1
        if label:
            self.labels[label] = index
        for name in ((tag,) if isinstance(tag, str) else tag or ()):
            self.tags.setdefault(name, []).append(index)
        return index

    def too_close(self, x: float, y: float, spacing: float) -> bool:
        if not self.xy:
            return False
        d = np.hypot(np.array(self.xy)[:, 0] - x, np.array(self.xy)[:, 1] - y)
        return bool(d.min() < spacing)


def _mouth_shift(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """How far the parameter plane pushes a non-lip point away from the lip line (mm)."""
    fall = np.exp(-((x / 34.0) ** 2 + ((y - MOUTH_Y) / 16.0) ** 2))
    return OPEN_PARAM * np.sign(y - MOUTH_Y) * fall


def _lips(points: _Points) -> None:
    """Inner contour (two coincident copies), outer contour and a ring just outside it."""
    n = 12
    u = np.linspace(-1.0, 1.0, n + 1)                      # x / half width, right to left
    inner_names = {0: "2.5", 3: "2.7", 6: "2.2", 9: "2.6", 12: "2.4"}
    lower_names = {3: "2.9", 6: "2.3", 9: "2.8"}
    for j, uj in enumerate(u):
        x = INNER_HALF_WIDTH * uj
        opening = OPEN_PARAM * np.sqrt(max(0.0, 1 - uj ** 2))
        corner = j in (0, n)      # the corners belong to both lips: their triangles are lip
        points.add(x, MOUTH_Y, param_y=MOUTH_Y + opening, label=inner_names.get(j),
                   tag=("upper_lip", "lower_lip", "inner_lip") if corner else
                   ("upper_lip", "inner_lip"), z_offset=-1.5)
        if 0 < j < n:
            points.add(x, MOUTH_Y, param_y=MOUTH_Y - opening, label=lower_names.get(j),
                       tag=("lower_lip", "inner_lip"), z_offset=-1.5)
    outer_upper = {0: "8.4", 3: "8.6", 6: "8.1", 9: "8.5", 12: "8.3"}
    outer_lower = {3: "8.8", 6: "8.2", 9: "8.7"}
    for j, uj in enumerate(u):
        x = OUTER_HALF_WIDTH * uj
        top = MOUTH_Y + 6.0 * (1 - uj ** 2)
        bottom = MOUTH_Y - 7.0 * (1 - uj ** 2)
        points.add(x, top, param_y=top + _mouth_shift(np.array(x), np.array(top + 1e-9)).item(),
                   label=outer_upper.get(j),
                   tag=("upper_lip", "lower_lip") if j in (0, n) else "upper_lip")
        if 0 < j < n:
            points.add(x, bottom, param_y=bottom + _mouth_shift(np.array(x), np.array(bottom)).item(),
                       label=outer_lower.get(j), tag="lower_lip")
    for t in np.linspace(0, 2 * np.pi, 18, endpoint=False):     # ring around the lips
        x, y = 34.0 * np.cos(t), MOUTH_Y + (13.0 if np.sin(t) > 0 else 16.0) * np.sin(t)
        points.add(x, y, param_y=y + _mouth_shift(np.array(x), np.array(y)).item())


def _eyes(points: _Points) -> None:
    """Eye openings (almonds) and a ring of outer eyelid points around each."""
    for side, sign in (("left", 1.0), ("right", -1.0)):
        cx, cy = sign * EYE_CENTRE[0], EYE_CENTRE[1]
        names = {0: "3.7" if sign > 0 else "3.12", 3: "3.1" if sign > 0 else "3.2",
                 6: "3.11" if sign > 0 else "3.8", 9: "3.3" if sign > 0 else "3.4"}
        for k in range(12):
            t = 2 * np.pi * k / 12
            c = np.cos(t) * sign            # k = 0 is the outer corner on both sides
            s = np.sin(t)
            x = cx + EYE_HALF_WIDTH * c
            y = cy + EYE_HALF_HEIGHT * s * (1.0 if s > 0 else 1.0)
            points.add(x, y, label=names.get(k), tag=f"{side}_eyelids")
        ring = {3: "3.13" if sign > 0 else "3.14", 9: "3.9" if sign > 0 else "3.10"}
        for k in range(12):
            t = 2 * np.pi * k / 12
            x = cx + 20.0 * np.cos(t) * sign
            y = cy + 11.0 * np.sin(t)
            points.add(x, y, label=ring.get(k))


def _feature_points(points: _Points) -> None:
    """The other labelled points: chin, jaw, cheeks, nose, brows, forehead."""
    fixed = {
        "2.1": (0.0, -147.0), "2.10": (0.0, -136.0), "2.11": (18.0, -136.0),
        "2.12": (-18.0, -136.0), "2.13": (36.0, -110.0), "2.14": (-36.0, -110.0),
        "5.1": (42.0, -89.0), "5.2": (-42.0, -89.0), "5.3": (45.0, -59.0), "5.4": (-45.0, -59.0),
        "9.1": (16.0, -81.0), "9.2": (-16.0, -81.0), "9.3": (0.0, -63.0), "9.15": (0.0, -86.0),
        "9.5": (8.0, -86.0), "9.4": (-8.0, -86.0), "9.7": (9.0, -38.0), "9.6": (-9.0, -38.0),
        "9.12": (0.0, -52.0), "9.13": (10.0, -56.0), "9.14": (-10.0, -56.0),
        "4.1": (14.0, -24.0), "4.2": (-14.0, -24.0), "4.3": (32.0, -19.0), "4.4": (-32.0, -19.0),
        "4.5": (50.0, -26.0), "4.6": (-50.0, -26.0),
        "11.1": (0.0, 38.0), "11.3": (40.0, 28.0), "11.2": (-40.0, 28.0),
    }
    for label, (x, y) in fixed.items():
        points.add(x, y, param_y=y + _mouth_shift(np.array(x), np.array(y)).item(), label=label)
    for x, y in ((0.0, -74.0), (0.0, -80.0), (6.0, -70.0), (-6.0, -70.0), (12.0, -72.0),
                 (-12.0, -72.0), (5.0, -46.0), (-5.0, -46.0), (0.0, -93.0)):   # nose shape
        points.add(x, y)


def _fill(points: _Points, *, spacing: float = 10.5) -> None:
    """Outline ring plus a hexagonal fill of the face ellipse, away from placed points."""
    for t in np.linspace(0, 2 * np.pi, 40, endpoint=False):
        points.add(FACE_A * np.cos(t), FACE_CENTRE_Y + FACE_B * np.sin(t), tag="outline")
    for t in np.linspace(0, 2 * np.pi, 34, endpoint=False) + 0.09:
        points.add(0.93 * FACE_A * np.cos(t), FACE_CENTRE_Y + 0.93 * FACE_B * np.sin(t))
    row = 0
    for y in np.arange(FACE_CENTRE_Y - FACE_B, FACE_CENTRE_Y + FACE_B, spacing * 0.866):
        for x in np.arange(-FACE_A, FACE_A + 1, spacing) + (spacing / 2 if row % 2 else 0):
            if (x / FACE_A) ** 2 + ((y - FACE_CENTRE_Y) / FACE_B) ** 2 > 0.80:
                continue
            if points.too_close(x, y, 0.7 * spacing) or _in_eye(x, y, margin=4.0):
                continue
            if abs(x) < 40 and abs(y - MOUTH_Y) < 20:
                continue
            points.add(x, y, param_y=y + _mouth_shift(np.array(x), np.array(y)).item())
        row += 1


def _in_eye(x, y, *, margin: float = 0.0):
    x = np.abs(np.asarray(x, float))
    y = np.asarray(y, float)
    return ((x - EYE_CENTRE[0]) / (EYE_HALF_WIDTH + margin)) ** 2 \
        + ((y - EYE_CENTRE[1]) / (EYE_HALF_HEIGHT + margin)) ** 2 < 1.0


def _in_mouth(x, y_param):
    x = np.asarray(x, float)
    u = np.clip(x / INNER_HALF_WIDTH, -1, 1)
    return (np.abs(x) < INNER_HALF_WIDTH) & (np.abs(y_param - MOUTH_Y) < OPEN_PARAM * np.sqrt(1 - u**2))


def _skin(points: _Points) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate in the parameter plane; return 3-D vertices (V, 3) mm and triangles (F, 3)."""
    xy = np.array(points.xy)
    param = np.column_stack([xy[:, 0], points.param_y])
    tri = Delaunay(param).simplices
    centroid = param[tri].mean(axis=1)
    keep = ~_in_mouth(centroid[:, 0], centroid[:, 1]) & ~_in_eye(centroid[:, 0], centroid[:, 1])
    tri = tri[keep]
    a, b, c = param[tri[:, 0]], param[tri[:, 1]], param[tri[:, 2]]
    cross = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]
    tri[cross < 0] = tri[cross < 0][:, [0, 2, 1]]            # counter-clockwise seen from +z
    # Outline points lie on the ellipse where the head surface meets its equator: pull them in a
    # hair so that front_surface is defined there.
    scale = np.ones(len(xy))
    scale[points.tags["outline"]] = 0.995
    x = xy[:, 0] * scale
    y = FACE_CENTRE_Y + (xy[:, 1] - FACE_CENTRE_Y) * scale
    z, _ = front_surface(x, y)
    z = z + np.array(points.z_offset)
    return np.column_stack([x, y, z]), tri


def _eyeball(centre: np.ndarray, *, n_lon: int = 10, n_lat: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere with its pole toward +z (the pupil first); vertices (V, 3), triangles (F, 3)."""
    verts = [centre + [0, 0, EYEBALL_RADIUS]]
    for i in range(1, n_lat + 1):
        theta = np.pi * i / (n_lat + 1)
        for k in range(n_lon):
            phi = 2 * np.pi * k / n_lon
            verts.append(centre + EYEBALL_RADIUS * np.array(
                [np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)]))
    verts.append(centre + [0, 0, -EYEBALL_RADIUS])
    last = len(verts) - 1
    tris = []
    for k in range(n_lon):
        tris.append([0, 1 + k, 1 + (k + 1) % n_lon])
        tris.append([last, last - n_lon + (k + 1) % n_lon, last - n_lon + k])
    for i in range(n_lat - 1):
        for k in range(n_lon):
            a, b = 1 + i * n_lon + k, 1 + i * n_lon + (k + 1) % n_lon
            tris += [[a, a + n_lon, b], [b, a + n_lon, b + n_lon]]
    return np.array(verts), np.array(tris)


def _cavity(z_of) -> tuple[np.ndarray, np.ndarray]:
    """A dark curved plate behind the lips, 3 × 5 vertices, facing the viewer."""
    xs, ys = np.linspace(-22, 22, 5), np.array([-93.0, -105.0, -121.0])
    verts = np.array([[x, y, z_of(x, y) - 14.0 - 0.004 * x * x] for y in ys for x in xs])
    tris = []
    for r in range(2):
        for c in range(4):
            a = r * 5 + c
            tris += [[a, a + 1, a + 5], [a + 1, a + 6, a + 5]]
    tris = np.array(tris)[:, [0, 2, 1]]                       # rows go downward: flip to face +z
    return verts, tris


def build() -> dict:
    """Build Mike; return vertices (V, 3) mm, triangles (F, 3), feature points, regions."""
    points = _Points()
    _lips(points)
    _eyes(points)
    _feature_points(points)
    _fill(points)
    vertices, triangles = _skin(points)
    labels = dict(points.labels)
    regions = {k: points.tags[k] for k in ("upper_lip", "lower_lip", "inner_lip")}
    parts = [vertices]
    tri_parts = [triangles]
    offset = len(vertices)
    for side, sign, pupil in (("left", 1.0, "3.5"), ("right", -1.0, "3.6")):
        cx, cy = sign * EYE_CENTRE[0], EYE_CENTRE[1]
        lid_z = float(front_surface(np.array([cx]), np.array([cy]))[0][0])
        ball, ball_tris = _eyeball(np.array([cx, cy, lid_z + 1.0 - EYEBALL_RADIUS]))
        parts.append(ball)
        tri_parts.append(ball_tris + offset)
        labels[pupil] = offset
        regions[f"{side}_eyeball"] = list(range(offset, offset + len(ball)))
        regions[f"{side}_iris"] = [offset]   # the pole: the pupil
        offset += len(ball)
    cavity, cavity_tris = _cavity(lambda x, y: float(front_surface(np.array([x]), np.array([y]))[0][0]))
    parts.append(cavity)
    tri_parts.append(cavity_tris + offset)
    regions["mouth_cavity"] = list(range(offset, offset + len(cavity)))
    return {"vertices_mm": np.vstack(parts), "triangles": np.vstack(tri_parts),
            "feature_points": labels, "regions": regions}


def write(mike: dict, folder: Path) -> None:
    """Write mike.obj and mike_fdp.toml into ``folder`` (atomically)."""
    import tomli_w

    from pipeline.core.atomic import write_text_atomic

    v, f = mike["vertices_mm"], mike["triangles"]
    lines = ["# Mike, facelab's MPEG-4 face: built by tools/build_mike.py (do not edit by hand).",
             "# Head frame, mm: +x toward the face's own left, +y up, +z toward the viewer.",
             f"# {len(v)} vertices, {len(f)} triangles"]
    lines += [f"v {x:.4f} {y:.4f} {z:.4f}" for x, y, z in v]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    write_text_atomic(folder / "mike.obj", "\n".join(lines) + "\n")
    fp = {k: int(mike["feature_points"][k]) for k in sorted(
        mike["feature_points"], key=lambda s: tuple(int(p) for p in s.split(".")))}
    doc = {"format": "facelab-fdp/1", "name": "Mike", "mesh": "mike.obj", "unit_mm": 1.0,
           "feature_points": fp,
           "regions": {k: [int(i) for i in sorted(r)] for k, r in mike["regions"].items()}}
    header = ("# Mike's MPEG-4 feature points (vertex index, 0-based, into mike.obj) and named\n"
              "# vertex regions. Built by tools/build_mike.py; format in docs/mike.md.\n")
    write_text_atomic(folder / "mike_fdp.toml", header + tomli_w.dumps(doc))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "resources" / "mike")
    parser.add_argument("--render", action="store_true", help="also write docs/mike_*.png")
    args = parser.parse_args(argv)
    mike = build()
    write(mike, args.out)
    print(f"Mike: {len(mike['vertices_mm'])} vertices, {len(mike['triangles'])} triangles, "
          f"{len(mike['feature_points'])} feature points -> {args.out}")
    if args.render:
        return render_checks(ROOT / "docs")
    return 0


#: Check poses: FAP number → value. The jaw opens with the lower lip following it; rounded
#: lips pull the corners in and push both lips forward, slightly parted.
POSES = {"neutral": {},
         "jaw_open": {3: 500, 52: -480, 57: -430, 58: -430, 59: -60, 60: -60, 51: -40},
         "lips_rounded": {53: -160, 54: -160, 16: 250, 17: 250, 51: -60, 52: -80,
                          55: -40, 56: -40, 57: -60, 58: -60, 3: 80}}


def render_checks(folder: Path) -> int:
    """Write docs/mike_front.png and docs/mike_profile.png (neutral | jaw open | lips rounded).

    Rendering runs in a child process: VTK may segfault instead of raising without OpenGL.
    """
    import subprocess

    code = (f"import sys; sys.path.insert(0, {str(ROOT)!r}); "
            f"from tools.build_mike import _render; _render({str(folder)!r})")
    env = dict(__import__("os").environ, VTK_DEFAULT_OPENGL_WINDOW="vtkOSOpenGLRenderWindow")
    result = subprocess.run([sys.executable, "-c", code], env=env, timeout=300)
    if result.returncode:
        print(f"rendering failed (exit {result.returncode})", file=sys.stderr)
    return result.returncode


def _render(folder: str) -> None:
    import numpy as np
    import pyvista as pv

    from pipeline.mpeg4.face_model import load_mike
    from pipeline.mpeg4.fap_decoder import FapDecoder

    face = load_mike()
    decoder = FapDecoder(face)
    colours = np.tile([0.93, 0.76, 0.66], (face.n_vertices, 1))
    for region, rgb in (("upper_lip", (0.75, 0.38, 0.38)), ("lower_lip", (0.75, 0.38, 0.38)),
                        ("left_eyeball", (0.97, 0.97, 0.95)), ("right_eyeball", (0.97, 0.97, 0.95)),
                        ("left_iris", (0.25, 0.18, 0.12)), ("right_iris", (0.25, 0.18, 0.12)),
                        ("mouth_cavity", (0.25, 0.05, 0.05))):
        colours[face.regions[region]] = rgb
    faces = np.column_stack([np.full(len(face.triangles), 3), face.triangles]).ravel()
    for view in ("front", "profile"):
        plotter = pv.Plotter(off_screen=True, shape=(1, len(POSES)), window_size=(1200, 520),
                             border=False)
        for column, (pose, faps) in enumerate(POSES.items()):
            values = np.full(68, np.nan)
            for number, value in faps.items():
                values[number - 1] = value
            mesh = pv.PolyData(decoder.deform(values), faces)
            mesh.point_data["rgb"] = (colours * 255).astype(np.uint8)
            plotter.subplot(0, column)
            plotter.set_background("white")
            plotter.add_mesh(mesh, scalars="rgb", rgb=True, smooth_shading=True,
                             specular=0.2)
            plotter.add_text(pose.replace("_", " "), font_size=10, color="black")
            if view == "front":
                plotter.camera_position = [(0, -55, 480), (0, -55, 0), (0, 1, 0)]
            else:   # seen from the face's left (+x)
                plotter.camera_position = [(480, -55, 0), (0, -55, -20), (0, 1, 0)]
        plotter.screenshot(str(Path(folder) / f"mike_{view}.png"))
        plotter.close()


if __name__ == "__main__":
    raise SystemExit(main())
