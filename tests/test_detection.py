"""Marker detection: face mask, hue/area/circularity candidates and sub-pixel centroids.

References: the demo renderer's exact sticker centres (``cv2.projectPoints`` through the true
lens), its head silhouette (a frame minus the same frame without the head), and discs drawn at
known sub-pixel centres with OpenCV.
"""
from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.formats.markers import ColorClass, read_markers
from pipeline.tracking.detection import Candidates, DetectionParams, detect_candidates, face_mask
from tests.fixtures.scenes import LAYOUT_PATH, Scene, make_scene, seen_whole
from tests.fixtures.seed import SEED

FAR_AWAY = np.array([0.0, 0.0, -2000.0])       # behind the rig: an empty frame


@pytest.fixture(scope="module")
def scene() -> Scene:
    return make_scene(SEED + 11, 4)


def _render(scene: Scene, k: int, rng, **kwargs):
    R, t, markers = scene.poses[k]
    return scene.renderer.render(R, t, markers, rng=rng, **kwargs)


def _silhouette(image, empty) -> np.ndarray:
    """The head as the renderer drew it: where the frame differs from the empty frame."""
    diff = (np.abs(image.astype(int) - empty.astype(int)).sum(axis=2) > 40).astype(np.uint8)
    diff = cv2.morphologyEx(diff, cv2.MORPH_CLOSE, np.ones((9, 9), np.uint8))
    return cv2.morphologyEx(diff, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8)).astype(bool)


def _in_any_class(image, layout) -> np.ndarray:
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV).astype(float)
    hue, sat, val = hsv[..., 0] * 2, hsv[..., 1] / 255, hsv[..., 2] / 255
    return np.any([c.contains_hue(hue) & (sat >= c.saturation_min) & (val >= 0.12)
                   for c in layout.colors.values()], axis=0)


def test_face_mask_is_the_face_not_the_background(scene, rng):
    empty = scene.renderer.render(np.eye(3), FAR_AWAY, scene.layout.neutral_mm, rng=rng)
    n_coloured = 0
    for k in range(len(scene.poses)):
        pair = _render(scene, k, rng)
        for camera, (image, background) in enumerate(((pair.left, empty.left),
                                                      (pair.right, empty.right))):
            truth = _silhouette(image, background)
            mask = face_mask(image)
            assert mask.shape == image.shape[:2] and mask.dtype == bool
            # Most of the head (hair excepted) and every sticker centre; not much more.
            assert (mask & truth).sum() / truth.sum() > 0.85
            assert mask.sum() < 1.5 * truth.sum()
            margin = 2 * DetectionParams().mask_margin_px + 1       # as detect_candidates does
            near = cv2.dilate(mask.astype(np.uint8), np.ones((margin, margin), np.uint8))
            u, v = np.rint(pair.points_px[camera][pair.visible[camera]]).astype(int).T
            assert near[v, u].all()
            # The background's saturated blue and green objects stay outside the mask.
            coloured = _in_any_class(background, scene.layout) & ~cv2.dilate(
                truth.astype(np.uint8), np.ones((25, 25), np.uint8)).astype(bool)
            n_coloured += coloured.sum()
            assert not (mask & coloured).any()
    assert n_coloured > 1000                              # there were such objects in view


def test_candidates_are_the_stickers_with_subpixel_centroids(scene, rng):
    errors = []
    for k in range(len(scene.poses)):
        pair = _render(scene, k, rng)
        whole = seen_whole(scene, k, pair)
        for camera, image in enumerate((pair.left, pair.right)):
            found = detect_candidates(image, scene.layout)
            truth = pair.points_px[camera]
            dist = np.linalg.norm(found.xy_px[:, None] - truth[None], axis=2)
            nearest, d_min = dist.argmin(axis=1), dist.min(axis=1)
            # No false candidate: each is on a sticker of its colour (a sliver of a partly hidden
            # one at worst), one per sticker.
            assert d_min.max() < 4.0
            assert len(set(nearest.tolist())) == len(found)
            colours = np.array([scene.layout.markers[m].color for m in nearest])
            assert (colours == found.color).all()
            # Every sticker seen whole is found, within 1 px.
            exact = whole[camera, nearest]
            assert set(np.flatnonzero(whole[camera]).tolist()) <= set(nearest[exact].tolist())
            assert d_min[exact].max() < 1.0
            errors.extend(d_min[exact])
            assert ((found.area_px >= 6) & (found.area_px <= 250)).all()
            assert (found.circularity >= DetectionParams().circularity_min).all()
    rms = float(np.sqrt(np.mean(np.square(errors))))
    assert len(errors) > 150 and rms < 0.15, rms


def test_background_objects_are_found_without_the_mask_and_not_with_it(scene, rng):
    empty = scene.renderer.render(np.eye(3), FAR_AWAY, scene.layout.neutral_mm, rng=rng)
    loose = DetectionParams(area_px=(6.0, 1e6), circularity_min=0.0)
    everywhere = [detect_candidates(image, scene.layout, mask=np.ones((480, 640), bool),
                                    params=loose) for image in (empty.left, empty.right)]
    assert sum(len(c) for c in everywhere) >= 1          # the wall has blue/green objects
    for k in range(len(scene.poses)):
        pair = _render(scene, k, rng)
        for camera, image in enumerate((pair.left, pair.right)):
            on_face = detect_candidates(image, scene.layout, params=loose)
            dist = np.linalg.norm(on_face.xy_px[:, None] - pair.points_px[camera][None], axis=2)
            assert dist.min(axis=1).max() < 4.0


def _disc_image(centres, radii_px, hsv_colour, *, size=(200, 300), ellipse=None):
    """Grey skin-like image with anti-aliased discs at sub-pixel centres (and one ellipse)."""
    image = np.full((size[0], size[1], 3), (120, 140, 170), np.uint8)
    bgr = tuple(int(v) for v in cv2.cvtColor(np.uint8([[hsv_colour]]), cv2.COLOR_HSV2BGR)[0, 0])
    for (x, y), r in zip(centres, radii_px):
        cv2.circle(image, (int(round(x * 16)), int(round(y * 16))), int(round(r * 16)), bgr, -1,
                   cv2.LINE_AA, shift=4)
    if ellipse is not None:
        cv2.ellipse(image, ellipse, bgr, -1, cv2.LINE_AA)
    return image


def test_wrapping_hue_range_area_and_circularity(rng):
    red = ColorClass("red", (340.0, 20.0), 0.4)          # wraps through 0°
    layout = replace(read_markers(LAYOUT_PATH), colors={"red": red})
    grid = np.array([(x, y) for x in (120.0, 170.0, 220.0, 270.0) for y in (40.0, 100.0, 160.0)])
    centres = grid + rng.uniform(-0.5, 0.5, grid.shape)    # sub-pixel centres, well apart
    radii = rng.uniform(3.0, 5.0, len(centres))
    for hue_cv in (175, 5):                                # 350° and 10°: both sides of the wrap
        image = _disc_image(centres, radii, (hue_cv, 200, 200),
                            ellipse=((50, 160), (40, 6), 30.0))    # a 7:1 streak, not a sticker
        colour = tuple(int(v) for v in image[int(round(centres[0][1])), int(round(centres[0][0]))])
        cv2.circle(image, (45, 60), 30, colour, -1)        # too large for a sticker
        found = detect_candidates(image, layout, mask=np.ones(image.shape[:2], bool))
        dist = np.linalg.norm(found.xy_px[:, None] - centres[None], axis=2)
        assert len(found) == len(centres)                  # streak and big blob rejected
        assert dist.min(axis=0).max() < 0.1               # OpenCV draws at 1/16 px
        assert (found.color == "red").all()
        assert (found.circularity > 4).all()
    green = _disc_image(centres, radii, (60, 200, 200))   # 120°: outside the red class
    assert len(detect_candidates(green, layout, mask=np.ones(green.shape[:2], bool))) == 0


def test_circularity_separates_discs_from_elongated_blobs():
    layout = replace(read_markers(LAYOUT_PATH), colors={"blue": ColorClass("blue", (200, 240), 0.4)})
    params = DetectionParams(circularity_min=0.0, area_px=(1, 1e5))
    circ = {}
    for name, axes in (("disc", (5, 5)), ("ellipse2", (8, 4)), ("ellipse4", (12, 3)),
                       ("streak", (25, 2))):
        image = np.full((80, 80, 3), (120, 140, 170), np.uint8)
        cv2.ellipse(image, ((40.3, 39.6), (2 * axes[0], 2 * axes[1]), 20.0), (200, 80, 30), -1)
        found = detect_candidates(image, layout, mask=np.ones((80, 80), bool), params=params)
        assert len(found) == 1
        circ[name] = float(found.circularity[0])
    assert circ["disc"] > circ["ellipse2"] > circ["ellipse4"] > circ["streak"]
    # Haralick's measure: a line's radial distance is uniform, mean/std → √3.
    assert circ["disc"] > 10 and circ["streak"] < DetectionParams().circularity_min < circ["ellipse4"]
    assert circ["streak"] > np.sqrt(3) - 0.05


def test_bad_inputs_are_refused(scene):
    with pytest.raises(FacelabError, match="image_bgr"):
        face_mask(np.zeros((480, 640), np.uint8))
    with pytest.raises(FacelabError, match="image_bgr"):
        detect_candidates(np.zeros((480, 640, 3), np.float32), scene.layout)
    with pytest.raises(FacelabError, match="mask"):
        detect_candidates(np.zeros((480, 640, 3), np.uint8), scene.layout,
                          mask=np.ones((100, 100), bool))
    empty = Candidates.empty()
    assert len(empty) == 0 and empty.of_color("blue").size == 0
