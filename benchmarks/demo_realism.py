"""Realism of the demo lab's articulatory model (docs/demo-lab.md, "Measured").

Simulates ~40 made-up Turkish sentences (random speakers, rates and emphasis), then prints

* the share of variance explained by the first 5 and 20 principal components of the 87-dim
  displacements of the 29 speech markers (the paper: about 90 % with 5 PCs, 99 % with 20);
* the share explained by a per-phone mean trajectory (phone label and relative position in the
  phone, 3 bins), which must stay clearly below 1 because of coarticulation and prosody;
* the time per utterance.

Run: ``.venv/bin/python benchmarks/demo_realism.py [--sentences 40] [--seed 0]``
"""
from __future__ import annotations

import argparse
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.demo.articulation import SpeakerStyle, phones_from_text, simulate_articulation  # noqa: E402
from pipeline.formats.markers import ColorClass, Marker, MarkerLayout  # noqa: E402
from resources import resource_path  # noqa: E402

WORDS = ("bugün hava çok güzel ama biraz soğuk olabilir yarın sabah erken kalkıp işe gideceğim "
         "annem bana mektup yazdı küçük kedi bahçede oynuyor öğretmen öğrencilere ödev verdi "
         "şehir merkezinde yeni bir müze açıldı deniz kenarında yürümek çok hoş ve rahatlatıcı "
         "babam gazete okurken çayını içti ağaçların yaprakları sararıp döküldü pazartesi "
         "toplantıya katılmam gerekiyor rol yapmam gerekmiyordu jöle fıstık vapur zeytin "
         "üzüm ıhlamur çiçek şemsiye gözlük boğaz köprü dağ yol").split()


def load_layout(path: Path) -> MarkerLayout:
    """Read markers.toml into the layout dataclasses (minimal, no validation)."""
    with open(path, "rb") as handle:
        data = tomllib.load(handle)
    colors = {k: ColorClass(k, tuple(v["hue"]), v["saturation_min"])
              for k, v in data["colors"].items()}
    markers = tuple(Marker(m["name"], m["color"], m["rigid"], m["fdp"],
                           np.array(m["neutral"], float)) for m in data["marker"])
    return MarkerLayout(colors, markers)


def simulate_corpus(layout: MarkerLayout, *, n_sentences: int = 40, seed: int = 0,
                    n_speakers: int = 1, fps: float = 30.0):
    """Simulate ``n_sentences`` random sentences; returns (motions, phone lists, seconds)."""
    rng = np.random.default_rng(seed)
    styles = [SpeakerStyle.random(rng) for _ in range(n_speakers)]
    motions, phone_lists, elapsed = [], [], 0.0
    for k in range(n_sentences):
        text = " ".join(rng.choice(WORDS, size=int(rng.integers(3, 8))))
        rate = float(np.exp(rng.normal(0.0, 0.1)))
        phones = phones_from_text(text, rng=rng, rate_factor=rate)
        n_words = max(p.word_index for p in phones) + 1
        emphasis = np.where(rng.random(n_words) < 0.2, rng.uniform(1.1, 1.3, n_words),
                            rng.uniform(0.9, 1.05, n_words))
        times = np.arange(0.0, phones[-1].end_s, 1.0 / fps)
        start = time.perf_counter()
        motions.append(simulate_articulation(phones, times_s=times, layout=layout,
                                             word_emphasis=emphasis, rate_factor=rate,
                                             style=styles[k % n_speakers], rng=rng))
        elapsed += time.perf_counter() - start
        phone_lists.append(phones)
    return motions, phone_lists, elapsed


def pca_shares(motions, layout: MarkerLayout, counts=(5, 20)) -> dict[int, float]:
    """Cumulative explained-variance share of the first k PCs of the speech-marker data."""
    x = np.concatenate([m.displacement_mm[:, layout.speech_indices].reshape(len(m.times_s), -1)
                        for m in motions])
    s = np.linalg.svd(x - x.mean(axis=0), compute_uv=False) ** 2
    return {k: float(s[:k].sum() / s.sum()) for k in counts}


def phone_mean_share(motions, phone_lists, layout: MarkerLayout, bins: int = 3) -> float:
    """Variance share explained by the mean per (phone label, relative-position bin)."""
    xs, keys = [], []
    for motion, phones in zip(motions, phone_lists):
        start = np.array([p.start_s for p in phones])
        end = np.array([p.end_s for p in phones])
        i = np.clip(np.searchsorted(start, motion.times_s, side="right") - 1, 0, len(phones) - 1)
        rel = np.clip((motion.times_s - start[i]) / (end[i] - start[i]), 0, 0.999)
        keys += [f"{phones[j].label}/{int(r * bins)}" for j, r in zip(i, rel)]
        xs.append(motion.displacement_mm[:, layout.speech_indices].reshape(len(i), -1))
    x = np.concatenate(xs)
    _, cell = np.unique(np.array(keys), return_inverse=True)
    sums = np.zeros((cell.max() + 1, x.shape[1]))
    np.add.at(sums, cell, x)
    means = sums / np.bincount(cell)[:, None]
    resid = x - means[cell]
    return float(1.0 - (resid**2).sum() / ((x - x.mean(axis=0)) ** 2).sum())


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sentences", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--speakers", type=int, default=1)
    args = parser.parse_args(argv)
    layout = load_layout(resource_path("markers.toml"))
    motions, phones, elapsed = simulate_corpus(layout, n_sentences=args.sentences,
                                               seed=args.seed, n_speakers=args.speakers)
    frames = sum(len(m.times_s) for m in motions)
    shares = pca_shares(motions, layout)
    print(f"{args.sentences} sentences, {frames} frames, {len(layout.speech_indices) * 3} dims, "
          f"{args.speakers} speaker(s), seed {args.seed}")
    print(f"PCA: 5 PCs {100 * shares[5]:.1f} %, 20 PCs {100 * shares[20]:.1f} %")
    print(f"per-phone mean trajectory (3 bins) explains {phone_mean_share(motions, phones, layout):.3f}")
    print(f"simulation: {1e3 * elapsed / len(motions):.2f} ms per utterance")


if __name__ == "__main__":
    main()
