"""Boundary calibration (pipeline/speech/boundary_calibration.py): known offsets recovered on synthetic
alignments, back-off to general keys, application limits, the json form and the model file."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.formats.textgrid import Alignment, Interval
from pipeline.speech.alignment_eval import boundary_errors
from pipeline.speech.boundary_calibration import (
    ESPEAK_VOWEL_EVENT_DELAY_S,
    MANNER,
    BoundaryCalibration,
    apply_calibration,
    boundary_keys,
    espeak_convention,
    learn_calibration,
)

PHONES = ("a", "e", "i", "o", "m", "n", "l", "r", "t", "k", "s", "S1", "b", "y")
#: The convention the synthetic "aligner" differs from the labels by (aligner − labels, s).
TRUE_OFFSETS = {"NAS>V": -0.018, "LIQ>V": -0.011, "GLI>V": -0.020, "V>LIQ": -0.006,
                "END V>sil": 0.022, "START sil>STOP": -0.012}


def _labelled(rng, n_phones=14):
    labels = ["sil"] + list(rng.choice(PHONES, n_phones)) + ["sil"]
    durations = rng.uniform(0.05, 0.12, len(labels))
    edges = np.concatenate([[0.0], np.cumsum(durations)])
    return Alignment(tuple(Interval(float(a), float(b), lab)
                           for a, b, lab in zip(edges, edges[1:], labels)), None, float(edges[-1]))


def _automatic(labelled, rng, offsets=TRUE_OFFSETS, noise_s=0.004, extra=None):
    """The labels with every boundary moved by its kind's offset plus noise."""
    phones = list(labelled.phones)
    n = len(phones)
    bounds = []
    for k in range(n - 1):
        keys = boundary_keys(phones[k].label, phones[k + 1].label, first=k == 0, last=k + 1 == n - 1)
        shift = (extra or {}).get(keys[2], offsets.get(keys[0], 0.0))
        bounds.append(phones[k].end_s + shift + rng.normal(0, noise_s))
    edges = [0.0] + bounds + [labelled.duration_s]
    return Alignment(tuple(Interval(a, b, p.label) for a, b, p in zip(edges, edges[1:], phones)),
                     None, labelled.duration_s)


def _within(pairs, calibration=None, bound_s=0.010):
    errors = []
    for lab, auto in pairs:
        if calibration is not None:
            auto = Alignment(tuple(apply_calibration(auto.phones, calibration)), None, auto.duration_s)
        errors.append(boundary_errors(lab, auto)[0])
    e = np.abs(np.concatenate(errors))
    return float(np.mean(e <= bound_s + 1e-9)), e


def test_learns_known_offsets_and_corrects_held_out_utterances(rng):
    labelled = [_labelled(rng) for _ in range(160)]
    pairs = [(lab, _automatic(lab, rng)) for lab in labelled]
    cal = learn_calibration([(f"spk01/u{k:03d}", lab, auto) for k, (lab, auto) in enumerate(pairs[:80])])
    assert cal.utterances[0] == "spk01/u000" and len(cal.utterances) == 80
    for key, offset in TRUE_OFFSETS.items():           # class level: many boundaries, little shrink
        n = cal.counts[key]
        assert cal.offsets[key] == pytest.approx(offset * n / (n + 5), abs=0.0025), key
    assert abs(cal.offsets["STOP>V"]) < 0.003              # no convention difference there
    before, _ = _within(pairs[80:])                         # within 10 ms
    after, _ = _within(pairs[80:], cal)
    assert before < 0.90 and after > 0.97
    # on the held-out utterances every kind's bias is gone
    for key, offset in TRUE_OFFSETS.items():
        signed = [], []
        for lab, auto in pairs[80:]:
            fixed = apply_calibration(auto.phones, cal)
            n = len(lab.phones)
            for k in range(n - 1):
                if boundary_keys(lab.phones[k].label, lab.phones[k + 1].label, first=k == 0,
                                 last=k + 1 == n - 1)[0] == key:
                    signed[0].append(auto.phones[k].end_s - lab.phones[k].end_s)
                    signed[1].append(fixed[k].end_s - lab.phones[k].end_s)
        assert np.mean(signed[0]) == pytest.approx(offset, abs=0.003), key
        assert abs(np.mean(signed[1])) < 0.003, key


def test_specific_pairs_override_their_class_and_rare_ones_back_off(rng):
    labelled = [_labelled(rng) for _ in range(200)]
    extra = {"m>a": -0.030}                                # one pair differs from its class
    pairs = [(f"u{k}", lab, _automatic(lab, rng, extra=extra)) for k, lab in enumerate(labelled)]
    cal = learn_calibration(pairs)
    assert cal.offset("m", "a", first=False, last=False) == pytest.approx(-0.030, abs=0.005)
    assert cal.offset("n", "e", first=False, last=False) == pytest.approx(-0.018, abs=0.004)
    # a pair never seen takes its class's offset; an unknown kind of boundary none
    assert cal.offset("m", "U1", first=False, last=False) == cal.offsets["m>V"]
    assert cal.offset("G1", "h", first=False, last=False) == 0.0
    few = learn_calibration(pairs[:1], min_count=1000)     # nothing seen often enough
    assert not few and few.offset("m", "a", first=False, last=False) == 0.0


def test_apply_keeps_edges_order_and_the_shortest_phone():
    cal = BoundaryCalibration(offsets={"NAS>V": -0.050, "V>NAS": 0.040})
    phones = [Interval(0.0, 0.10, "sil"), Interval(0.10, 0.13, "m"), Interval(0.13, 0.16, "a"),
              Interval(0.16, 0.30, "n"), Interval(0.30, 0.40, "sil")]
    out = apply_calibration(phones, cal, min_phone_s=0.01)
    assert out[0].start_s == 0.0 and out[-1].end_s == 0.40
    assert all(a.end_s == b.start_s for a, b in zip(out, out[1:]))
    assert all(iv.end_s - iv.start_s >= 0.01 - 1e-12 for iv in out)
    # m > a moves 50 ms later but must leave "a" 10 ms; a > n moves 40 ms earlier, stopped by "a"
    assert out[1].end_s == pytest.approx(0.15) and out[2].end_s == pytest.approx(0.16)
    assert apply_calibration(phones, BoundaryCalibration()) == phones


def test_json_round_trip_and_bad_input():
    cal = BoundaryCalibration(offsets={"NAS>V": -0.0175, "m>a": -0.03}, counts={"NAS>V": 40, "m>a": 9},
                              utterances=("spk01/u001",), n_boundaries=300)
    data = json.loads(json.dumps(cal.to_json()))
    back = BoundaryCalibration.from_json(data)
    assert back.offsets == pytest.approx(cal.offsets) and back.counts == cal.counts
    assert back.utterances == cal.utterances and back.n_boundaries == 300
    assert not BoundaryCalibration.from_json(None) and not BoundaryCalibration.from_json({})
    with pytest.raises(FacelabError, match="facelab-boundary-calibration/1"):
        BoundaryCalibration.from_json({"format": "other/9"})
    with pytest.raises(FacelabError, match="offsets_ms"):
        BoundaryCalibration.from_json({"format": "facelab-boundary-calibration/1",
                                       "offsets_ms": {"NAS>V": "late"}})
    with pytest.raises(FacelabError, match="no boundary"):
        learn_calibration([])


def test_keys_use_the_manner_classes():
    assert set(MANNER) >= set(PHONES) | {"sil", "sp", "G1"}
    assert boundary_keys("sil", "t", first=True, last=False) == ("START sil>STOP", "START sil>STOP",
                                                                 "START sil>t")
    assert boundary_keys("a", "sil", first=False, last=True)[0] == "END V>sil"
    assert boundary_keys("m", "a", first=False, last=False) == ("NAS>V", "m>V", "m>a")


def test_model_file_keeps_the_calibration(tmp_path):
    from dataclasses import replace

    from pipeline.speech.hmm import MODELS, TrainingUtterance, flat_start, load_hmm, save_hmm
    rng = np.random.default_rng(3)
    utt = TrainingUtterance(rng.normal(size=(200, 6)), (("a", "m", "a"),), np.arange(200) * 0.01)
    hmm = flat_start([utt])
    cal = BoundaryCalibration(offsets={"NAS>V": -0.02}, counts={"NAS>V": 30}, utterances=("s/u",))
    path = save_hmm(replace(hmm, calibration=cal.to_json()), tmp_path / "m")
    back = load_hmm(path)
    assert BoundaryCalibration.from_json(back.calibration).offsets == pytest.approx({"NAS>V": -0.02})
    assert not load_hmm(save_hmm(hmm, tmp_path / "plain")).calibration and len(MODELS) == 30
    header = json.loads(path.read_text())
    header["boundary_calibration"]["offsets_ms"]["NAS>V"] = "x"
    path.write_text(json.dumps(header))
    with pytest.raises(FacelabError) as info:
        load_hmm(path)
    assert "m.json" in str(info.value) and "boundary_calibration.offsets_ms" in str(info.value)


def test_the_engine_convention_starts_vowels_after_sonorants_later_and_nothing_else():
    convention = espeak_convention()
    phones = [Interval(0.0, 0.1, "sil"), Interval(0.1, 0.2, "m"), Interval(0.2, 0.3, "a"),
              Interval(0.3, 0.4, "t"), Interval(0.4, 0.5, "a"), Interval(0.5, 0.6, "y"),
              Interval(0.6, 0.7, "e"), Interval(0.7, 0.8, "r"), Interval(0.8, 0.9, "e"),
              Interval(0.9, 1.0, "sil")]
    moved = apply_calibration(phones, convention)
    ends = [round(p.end_s, 4) for p in moved]
    delay = ESPEAK_VOWEL_EVENT_DELAY_S
    assert ends == [0.1, round(0.2 + delay, 4), 0.3, 0.4, 0.5, round(0.6 + delay, 4), 0.7,
                    round(0.8 + delay, 4), 0.9, 1.0]
    assert BoundaryCalibration.from_json(convention.to_json()).offsets == pytest.approx(convention.offsets)
