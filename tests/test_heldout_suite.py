"""The held-out configuration suite (benchmarks/bench_heldout.py): what it covers, that its seeds
are used nowhere else, and that its summary picks the median and the worst configuration."""
from __future__ import annotations

import re
from pathlib import Path

from benchmarks import bench_heldout
from pipeline.demo.occluders import OCCLUDER_KINDS
from pipeline.demo.rig import RIG_PRESETS

ROOT = Path(__file__).resolve().parent.parent


def test_the_suite_covers_every_rig_both_layouts_turns_every_occluder_and_the_light():
    configs = bench_heldout.HELD_OUT
    assert len(configs) >= 8
    assert {c.lab.rig for c in configs} == set(RIG_PRESETS)
    assert {c.lab.markers for c in configs} == {"shipped", "paper-minimal"}
    assert any(c.lab.head.turn_deg == (25.0, 15.0, 10.0) and c.lab.head.turns_per_take > 0
               for c in configs)
    assert {e.kind for c in configs for e in c.lab.occluders} == set(OCCLUDER_KINDS)
    assert any(c.lab.imaging.changes_per_take > 0 for c in configs)
    assert any(c.lab.imaging.exposure_ms > 0 for c in configs)
    assert any(c.lab.stickers.radius_mm[0] < c.lab.stickers.radius_mm[1] for c in configs)
    assert any(c.lab.voices == "wide" for c in configs)
    # the suite's occluders fit the takes it builds (five sentences a take)
    takes = -(-bench_heldout.UTTERANCES // 5)
    assert all(e.take <= takes for c in configs for e in c.lab.occluders)


def test_held_out_seeds_are_unique_and_used_nowhere_else():
    seeds = [c.seed for c in bench_heldout.HELD_OUT]
    assert len(set(seeds)) == len(seeds)
    names = [c.name for c in bench_heldout.HELD_OUT]
    assert len(set(names)) == len(names)
    pattern = re.compile(r"\b(" + "|".join(str(s) for s in seeds) + r")\b")
    suite = ROOT / "benchmarks" / "bench_heldout.py"
    for folder in ("pipeline", "app", "widgets", "tests", "tools", "benchmarks"):
        for path in (ROOT / folder).rglob("*.py"):
            if path == suite or path == Path(__file__).resolve():
                continue
            text = path.read_text(encoding="utf-8")
            assert not pattern.search(text), f"{path} uses a held-out seed"


def test_the_summary_gives_median_and_worst_and_checks_the_targets():
    results = {
        "bumblebee": {"facelab: 3-D RMS error, head frame (mm)": 0.20,
                      "reference: 3-D RMS error, head frame (mm)": 0.30,
                      "facelab: visible samples reported (share)": 0.99,
                      "codebook: PM margin over the per-phone baseline": 0.10},
        "bumblebee-turns": {"facelab: 3-D RMS error, head frame (mm)": 0.30,
                            "reference: 3-D RMS error, head frame (mm)": 0.25,
                            "facelab: visible samples reported (share)": 0.95,
                            "codebook: PM margin over the per-phone baseline": 0.05},
        "wide": {"facelab: 3-D RMS error, head frame (mm)": 0.40,
                 "reference: 3-D RMS error, head frame (mm)": 0.50,
                 "facelab: visible samples reported (share)": 0.97,
                 "codebook: PM margin over the per-phone baseline": 0.09},
    }
    rows = {r.name: r for r in bench_heldout.rows(results)}
    assert rows["held-out median: facelab: 3-D RMS error, head frame (mm)"].value == 0.30
    assert rows["held-out worst: facelab: 3-D RMS error, head frame (mm)"].value == 0.40
    assert rows["held-out worst: facelab: visible samples reported (share)"].value == 0.95
    assert rows["held-out worst: codebook: PM margin over the per-phone baseline"].value == 0.05
    median_bb = rows["target: head frame RMS, bumblebee configurations (median)"]
    assert median_bb.value == 0.25 and median_bb.ok
    beaten = [r for n, r in rows.items() if n.startswith("target: facelab at least as precise")
              and "head frame" in n][0]
    assert beaten.value == 1 and not beaten.ok and "bumblebee-turns" in beaten.target
    turns = rows["target: truth-visible samples reported valid, configurations with ±25° turns (worst)"]
    assert turns.value == 95.0 and not turns.ok
    margin = rows["target: codebook PM margin over the per-phone baseline (worst)"]
    assert margin.value == 0.05 and not margin.ok


def test_worst_means_lowest_for_shares_and_pm_and_highest_for_errors():
    assert bench_heldout.higher_is_better("facelab: visible samples reported (share)")
    assert bench_heldout.higher_is_better("codebook: test PM smoothed")
    assert bench_heldout.higher_is_better("alignment: boundaries within 20 ms, calibrated (share)")
    assert not bench_heldout.higher_is_better("facelab: 3-D RMS error, head frame (mm)")
    assert not bench_heldout.higher_is_better("pipeline: samples missing after automatic labelling (share)")
    assert not bench_heldout.higher_is_better("facelab: samples > 3 mm off reported valid")


def test_the_readme_table_has_a_line_per_configuration_and_the_summary():
    results = {"bumblebee": {"facelab: 3-D RMS error, head frame (mm)": 0.2,
                             "reference: 3-D RMS error, head frame (mm)": 0.3,
                             "codebook: PM margin over the per-phone baseline": 0.1,
                             "codebook: test PM smoothed": 0.8},
               "wide-stickers-light": {"facelab: 3-D RMS error, head frame (mm)": 0.4,
                                       "reference: 3-D RMS error, head frame (mm)": 0.5,
                                       "codebook: PM margin over the per-phone baseline": 0.06,
                                       "codebook: test PM smoothed": 0.7}}
    lines = bench_heldout.markdown(bench_heldout.rows(results)).splitlines()
    assert len(lines) == 2 + 2 + 2
    assert lines[2].startswith("| bumblebee |") and "0.200 (0.300)" in lines[2] and "+0.100 (0.800)" in lines[2]
    assert lines[-1].startswith("| **worst** |") and "0.400 (0.500)" in lines[-1] and "+0.060" in lines[-1]
