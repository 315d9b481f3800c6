"""The parameters of NCC marker tracking (:mod:`pipeline.tracking.stereo_tracker`), in one frozen object.

Consumes nothing; produces :class:`TrackingParams`, which the stereo tracker, the per-camera
tracker (:mod:`pipeline.tracking.camera_tracker`) and re-tracking after a correction
(:mod:`pipeline.tracking.corrections`) all take.
"""
from __future__ import annotations

from dataclasses import dataclass

from pipeline.core.errors import FacelabError


@dataclass(frozen=True)
class TrackingParams:
    """Parameters of :func:`track_recording` (pixels unless named otherwise).

    Attributes
    ----------
    search_radius_px : the match is searched within ± this of the prediction.
    lost_search_radius_px : likewise, for a lost marker being looked for.
    template_radius_px : templates are ``2 r + 1`` pixels square.
    centroid_radius_px : the centroid is taken within ± this of the match.
    membership_threshold : membership (0–1) below which a pixel does not count ("reliable pixels").
    hue_margin_deg : membership falls from 1 to 0 over this many degrees outside a class's hue range.
    saturation_ramp : membership rises from 0 to 1 between ``saturation_min`` and this above it.
    value_range : brightness (0–255) over which membership rises from 0 to 1 (dark hue is noise).
    edge_gain : unsharp-mask gain of the search images (0: plain membership).
    min_score : NCC below which a tracked sample is rejected.
    reacquire_score : NCC a lost marker needs to be found again.
    area_tolerance, area_slack_px : a blob's area (pixels above the threshold) may differ from
        the median of the marker's recent areas (sums of membership) by ``max(area_tolerance × median, area_slack_px)``.
    template_score : the template is renewed from a sample only when its score reaches this and
        its area is within half the area tolerance (a partly hidden sticker makes a bad template).
    max_jump_px : largest difference between a marker's motion and its neighbours' median motion.
    min_separation_px : a (re)found marker closer than this to another of its colour is rejected.
    neighbours : number of nearest markers whose motion guides a marker.
    area_memory : number of recent good frames whose median area is the reference.
    queue_size : decoded frames buffered per camera.
    coverage_centroid : the final position is the centroid of the sticker's coverage of each
        pixel (:func:`pipeline.tracking.camera_tracker.coverage_centroids`, linear in sub-pixel
        position) rather than the membership-weighted centroid of the thresholded blob, whose
        membership is not linear in coverage and so is biased by up to ~0.1 px depending on
        the sticker's sub-pixel phase.
    coverage_rigid_only : use the coverage centroid for the layout's rigid markers only (they
        fix the head pose, where the bias matters most); it is the costliest step per marker.
    """
    search_radius_px: int = 8
    lost_search_radius_px: int = 10
    template_radius_px: int = 6
    centroid_radius_px: int = 6
    membership_threshold: float = 0.3
    hue_margin_deg: float = 12.0
    saturation_ramp: float = 0.2
    value_range: tuple[float, float] = (30.0, 70.0)
    edge_gain: float = 1.0
    min_score: float = 0.6
    reacquire_score: float = 0.75
    area_tolerance: float = 0.35
    area_slack_px: float = 3.0
    template_score: float = 0.8
    max_jump_px: float = 6.0
    min_separation_px: float = 8.0
    neighbours: int = 4
    area_memory: int = 9
    queue_size: int = 4
    coverage_centroid: bool = True
    coverage_rigid_only: bool = True

    def check(self) -> None:
        """Raise :class:`FacelabError` naming the first parameter that is out of range."""
        ints = {"search_radius_px": 1, "lost_search_radius_px": 1, "template_radius_px": 2,
                "centroid_radius_px": 1, "neighbours": 1, "area_memory": 1, "queue_size": 1}
        for name, low in ints.items():
            value = getattr(self, name)
            if not isinstance(value, int) or value < low:
                raise FacelabError(f"is {value!r}; expected an integer ≥ {low}",
                                   field=f"tracking.{name}")
        for name in ("membership_threshold", "min_score", "reacquire_score"):
            value = getattr(self, name)
            if not 0.0 < value < 1.0:
                raise FacelabError(f"is {value!r}; expected 0 < value < 1", field=f"tracking.{name}")
        if not 0.0 < self.area_tolerance < 1.0 or self.area_slack_px < 0:
            raise FacelabError(f"area_tolerance {self.area_tolerance!r} must be in (0, 1) and "
                               f"area_slack_px {self.area_slack_px!r} ≥ 0",
                               field="tracking.area_tolerance")
        v0, v1 = self.value_range
        if not 0.0 <= v0 < v1 <= 255.0:
            raise FacelabError(f"is {self.value_range!r}; expected 0 ≤ low < high ≤ 255",
                               field="tracking.value_range")
