"""The demo lab's articulatory model (pipeline/demo/articulation.py)."""
from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.demo.articulation import (
    PARAM_NAMES,
    ScriptedPhone,
    SpeakerStyle,
    phones_from_text,
    simulate_articulation,
)
from pipeline.formats.markers import ColorClass, Marker, MarkerLayout
from resources import resource_path

LAYOUT_PATH = resource_path("markers.toml")
WORDS = ("bugün hava çok güzel ama biraz soğuk olabilir yarın sabah erken kalkıp işe "
         "gideceğim annem bana mektup yazdı küçük kedi bahçede oynuyor öğretmen ödev verdi "
         "şehir yeni müze açıldı deniz kenarında yürümek babam gazete okurken çayını içti "
         "rol yapmam gerekmiyordu jöle fıstık vapur zeytin üzüm ıhlamur çiçek şemsiye").split()
LIP_PAIRS = (("8.1", "8.2"), ("8.5", "8.7"), ("8.6", "8.8"))


def load_layout(path: Path = LAYOUT_PATH) -> MarkerLayout:
    with open(path, "rb") as handle:
        data = tomllib.load(handle)
    colors = {k: ColorClass(k, tuple(v["hue"]), v["saturation_min"])
              for k, v in data["colors"].items()}
    return MarkerLayout(colors, tuple(
        Marker(m["name"], m["color"], m["rigid"], m["fdp"], np.array(m["neutral"], float))
        for m in data["marker"]))


@pytest.fixture(scope="module")
def layout() -> MarkerLayout:
    return load_layout()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20240607)


def fdp(layout: MarkerLayout, name: str) -> int:
    return layout.index(layout.by_fdp(name).name)


def sentence(rng, n_words=None) -> str:
    return " ".join(rng.choice(WORDS, size=n_words or int(rng.integers(3, 8))))


def midpoints(phones, labels) -> np.ndarray:
    return np.array([0.5 * (p.start_s + p.end_s) for p in phones if p.label in labels])


def frames(phones, fps=30.0) -> np.ndarray:
    return np.arange(0.0, phones[-1].end_s, 1.0 / fps)


def gaps(motion, layout) -> np.ndarray:
    """(T, 3) vertical gap change of each upper/lower lip pair (0 = lips touching as at rest)."""
    d = motion.displacement_mm[..., 1]
    return np.stack([d[:, fdp(layout, u)] - d[:, fdp(layout, lo)] for u, lo in LIP_PAIRS], -1)


def test_shapes_and_rigid_markers_never_move(layout, rng):
    phones = phones_from_text(sentence(rng), rng=rng)
    t = frames(phones)
    m = simulate_articulation(phones, times_s=t, layout=layout, rng=rng,
                              style=SpeakerStyle.random(rng))
    assert m.displacement_mm.shape == (t.size, len(layout.markers), 3)
    assert m.params.shape == (t.size, len(PARAM_NAMES)) and m.param_names == PARAM_NAMES
    assert np.all(np.isfinite(m.displacement_mm))
    assert np.all(m.displacement_mm[:, layout.rigid_indices] == 0.0)
    assert np.abs(m.displacement_mm[:, layout.speech_indices]).max() > 3.0


def test_lips_never_cross(layout, rng):
    neutral = layout.neutral_mm
    for _ in range(25):
        phones = phones_from_text(sentence(rng), rng=rng, rate_factor=rng.uniform(0.7, 1.6))
        n_words = max(p.word_index for p in phones) + 1
        m = simulate_articulation(phones, times_s=frames(phones, 60.0), layout=layout,
                                  word_emphasis=rng.uniform(0.8, 1.4, n_words),
                                  style=SpeakerStyle.random(rng), rng=rng)
        assert gaps(m, layout).min() >= -1e-9
        y = neutral[None, :, 1] + m.displacement_mm[..., 1]
        for u, lo in LIP_PAIRS:
            assert np.all(y[:, fdp(layout, lo)] < y[:, fdp(layout, u)])


def test_bilabials_close_the_lips_and_open_vowels_open_the_jaw(layout, rng):
    text = "ama babam bana mektup yazdı pazartesi mama"
    for _ in range(5):
        phones = phones_from_text(text, rng=rng, rate_factor=rng.uniform(0.8, 1.4))
        closures, opens = midpoints(phones, {"p", "b", "m"}), midpoints(phones, {"a"})
        style = SpeakerStyle.random(rng)
        m = simulate_articulation(phones, times_s=closures, layout=layout, style=style, rng=rng)
        assert np.all(gaps(m, layout)[:, 0] < 1.0)
        m = simulate_articulation(phones, times_s=opens, layout=layout, style=style, rng=rng)
        jaw, chin = fdp(layout, "2.1"), fdp(layout, "2.10")
        assert np.median(gaps(m, layout)[:, 0]) > 5.0
        assert np.median(m.displacement_mm[:, jaw, 1]) < -4.0
        # Jaw rotation: the chin goes down and back; the upper lip barely moves.
        assert np.median(m.displacement_mm[:, chin, 2]) < -1.0
        up, lo = fdp(layout, "8.1"), fdp(layout, "8.2")
        assert np.median(np.abs(m.displacement_mm[:, up, 1])) < \
            0.3 * np.median(np.abs(m.displacement_mm[:, lo, 1]))


def test_rounded_vowels_protrude_and_spread_vowels_spread(layout, rng):
    text = "uzun yol boğaz köprü üzüm ibik şimdi kimi ölü"
    rounded, spread = {"o", "O1", "u", "U1"}, {"i", "e"}
    up, lo, corner = fdp(layout, "8.1"), fdp(layout, "8.2"), fdp(layout, "8.3")
    for _ in range(5):
        phones = phones_from_text(text, rng=rng)
        t = np.concatenate([midpoints(phones, rounded), midpoints(phones, spread)])
        n = len(midpoints(phones, rounded))
        m = simulate_articulation(phones, times_s=t, layout=layout, rng=rng)
        z = m.displacement_mm[:, [up, lo], 2].mean(axis=1)
        assert np.median(z[:n]) > 2.0
        assert np.median(z[:n]) > np.median(z[n:]) + 1.5
        cx = m.displacement_mm[:, corner, 0]                    # left corner: +x = outward
        assert np.median(cx[n:]) > np.median(cx[:n]) + 2.0


def test_rounding_spreads_over_neighbouring_consonants(layout, rng):
    """Cohen–Massaro coarticulation: the /t/ of 'utu' is rounded, that of 'iti' is not."""
    def run(word):
        phones = [ScriptedPhone("sil", 0.0, 0.3, -1)]
        t = 0.3
        for label in word:
            phones.append(ScriptedPhone(label, t, t + 0.09, 0))
            t += 0.09
        phones.append(ScriptedPhone("sil", t, t + 0.3, -1))
        mid = midpoints(phones, {"t"})
        return simulate_articulation(phones, times_s=mid, layout=layout,
                                     rng=np.random.default_rng(1)).params
    lip_round = PARAM_NAMES.index("lip_round")
    assert run(["u", "t", "u"])[0, lip_round] > 0.4
    assert run(["i", "t", "i"])[0, lip_round] < 0.1


def test_emphasis_opens_the_jaw_and_fast_speech_undershoots(layout):
    text = "bugün hava çok güzel ama biraz soğuk"
    jaw = fdp(layout, "2.1")

    def opening(emphasis=1.0, rate=1.0):
        phones = phones_from_text(text, rng=np.random.default_rng(5), rate_factor=rate)
        n_words = max(p.word_index for p in phones) + 1
        vowels = midpoints(phones, {"a", "e", "o", "O1", "U1", "u", "i", "I1"})
        m = simulate_articulation(phones, times_s=vowels, layout=layout,
                                  word_emphasis=np.full(n_words, emphasis), rate_factor=rate,
                                  rng=np.random.default_rng(7))
        return -m.displacement_mm[:, jaw, 1].mean()

    assert opening(emphasis=1.3) > 1.15 * opening(emphasis=1.0)
    assert opening(rate=1.7) < 0.9 * opening(rate=1.0)


def test_same_seed_same_result(layout):
    phones = phones_from_text("deniz kenarında yürümek", rng=np.random.default_rng(3))
    t = frames(phones)
    a, b, c = (simulate_articulation(phones, times_s=t, layout=layout,
                                     rng=np.random.default_rng(seed)) for seed in (9, 9, 10))
    np.testing.assert_array_equal(a.displacement_mm, b.displacement_mm)
    np.testing.assert_array_equal(a.params, b.params)
    assert not np.allclose(a.displacement_mm, c.displacement_mm)


def test_bad_input_is_refused(layout, rng):
    good = phones_from_text("ama", rng=rng)
    bad = good[:1] + [ScriptedPhone("x", 0.3, 0.4, 0)]
    with pytest.raises(FacelabError, match="'x'"):
        simulate_articulation(bad, times_s=np.arange(3) / 30, layout=layout, rng=rng)
    with pytest.raises(FacelabError, match="word_emphasis"):
        simulate_articulation(good, times_s=np.arange(3) / 30, layout=layout,
                              word_emphasis=[], rng=rng)
    with pytest.raises(FacelabError, match="rate_factor"):
        simulate_articulation(good, times_s=np.arange(3) / 30, layout=layout,
                              rate_factor=0.0, rng=rng)
    no_lips = MarkerLayout(layout.colors, tuple(m for m in layout.markers if m.fdp != "8.3"))
    with pytest.raises(FacelabError, match="8.3"):
        simulate_articulation(good, times_s=np.arange(3) / 30, layout=no_lips, rng=rng)


def test_realism_pca_and_phone_identity(layout):
    """Paper §3.1: ~5 PCs explain 90 % of the variance, 20 PCs nearly all; phone identity alone
    (per-phone mean, 3 position bins) explains clearly less than all of it."""
    rng = np.random.default_rng(11)
    styles = [SpeakerStyle.random(rng) for _ in range(2)]
    data, cells = [], []
    for k in range(40):
        rate = float(np.exp(rng.normal(0.0, 0.1)))
        phones = phones_from_text(sentence(rng), rng=rng, rate_factor=rate)
        n_words = max(p.word_index for p in phones) + 1
        emph = np.where(rng.random(n_words) < 0.2, rng.uniform(1.1, 1.3, n_words),
                        rng.uniform(0.9, 1.05, n_words))
        t = frames(phones)
        m = simulate_articulation(phones, times_s=t, layout=layout, word_emphasis=emph,
                                  rate_factor=rate, style=styles[k % 2], rng=rng)
        data.append(m.displacement_mm[:, layout.speech_indices].reshape(t.size, -1))
        for time in t:
            p = next(p for p in phones if p.start_s <= time < p.end_s)
            cells.append((p.label, min(int(3 * (time - p.start_s) / (p.end_s - p.start_s)), 2)))
    x = np.concatenate(data)
    assert x.shape[1] == 87
    eig = np.sort(np.linalg.eigvalsh(np.cov(x, rowvar=False)))[::-1]
    share = np.cumsum(eig) / eig.sum()
    assert 0.85 <= share[4] <= 0.95
    assert share[19] >= 0.97
    assert share[0] >= 0.5                           # the jaw dominates (paper: above 60 %)
    keys = {c: i for i, c in enumerate(sorted(set(cells)))}
    idx = np.array([keys[c] for c in cells])
    fitted = np.zeros_like(x)
    for i in range(len(keys)):
        fitted[idx == i] = x[idx == i].mean(axis=0)
    explained = 1.0 - ((x - fitted) ** 2).sum() / ((x - x.mean(axis=0)) ** 2).sum()
    assert 0.4 <= explained <= 0.85
