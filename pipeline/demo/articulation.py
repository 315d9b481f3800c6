"""The demo lab's articulatory model: tr29 phone timings -> facial marker displacements.

Stands in for the paper's motion-capture speaker (section 2): from the phones of one utterance
(label, start, end, word) it simulates the 3-D displacements of the speech markers of a
:class:`~pipeline.formats.markers.MarkerLayout` from their neutral positions, in the head frame
(head motion is added elsewhere, :mod:`pipeline.demo.head_motion`).

The model, in three steps:

1. Articulatory parameter tracks. Each phone has targets for jaw opening, lip rounding,
   protrusion, spreading, upper-lip raise and lower-lip eversion, with a dominance per
   parameter (Cohen & Massaro 1993): a phone's dominance is flat over its core and decays
   exponentially outside it, faster after the phone (carry-over) than before (anticipation), so
   rounding spreads over neighbouring consonants, which have little dominance over it. The
   blended targets pass a critically damped second-order system (muscle and tissue), so short
   phones undershoot. Bilabial closure and labiodental contact are demands that reach 1 over
   the core of p b m (f v); chin raise follows closure; cheeks puff before plosive releases.
   Prosody: per-utterance effort and rate, per-word emphasis (larger jaw opening, sharper
   dominance = hyperarticulation). Non-speech events (smile, lip press, swallow) and a slight
   opening for inhalation in some pauses are added; so is a little smooth noise.
2. Parameters -> displacements. Jaw opening rotates the lower face about a jaw axis behind the
   ear (chin, jaw and lower lip move down and back; the upper lip barely moves); the other
   parameters move markers along per-marker basis vectors that follow from where a marker sits
   relative to the mouth (lip region, upper/lower lip, corner-ness, cheek, chin), with mild
   nonlinearities (spreading saturates, rounding and protrusion interact). A per-speaker
   asymmetry scales the face's left and right sides differently.
3. Lip contact. For each upper/lower lip marker pair the vertical gap (upper minus lower
   displacement; 0 in the neutral face, where the lips touch) is closed by the closure demand
   and never allowed below 0: lips meet, they never pass through each other.

Consumes phone sequences (objects with ``label``, ``start_s``, ``end_s``, ``word_index``) and a
marker layout; produces :class:`Motion`. Vectorised numpy; a few milliseconds per utterance.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from pipeline.core.errors import FacelabError
from pipeline.demo.head_surface import front_surface
from pipeline.formats.markers import MarkerLayout
from pipeline.formats.phoneset import LETTER_TO_PHONE, PAUSES, TR29_LABELS

#: Parameter tracks of :class:`Motion`, in column order (dimensionless; 1 = a full movement).
PARAM_NAMES: tuple[str, ...] = (
    "jaw_open", "lip_round", "lip_protrude", "lip_spread", "upper_lip_raise", "lower_lip_evert",
    "lip_close", "labiodental", "chin_raise", "cheek_puff", "lip_corner_depress", "lip_tension",
    "corner_pull_left", "corner_pull_right", "smile", "lip_press", "swallow")
#: Continuous parameters blended by dominance functions, in target-table column order.
_BLENDED = ("jaw_open", "lip_round", "lip_protrude", "lip_spread", "upper_lip_raise",
            "lower_lip_evert")
_GRID_HZ = 200.0

# Per-phone targets (jaw, round, protrude, spread, upper-lip raise, lower-lip eversion) and
# dominances of the same six parameters. Vowels dominate everything; consonants dominate the
# jaw where they need it raised (labials, sibilants) and leave the lips to their neighbours.
_V = (1.0, 1.0, 1.0, 1.0, 0.6, 0.6)
_TARGETS: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "a": ((1.00, 0.00, 0.00, 0.15, 0.10, 0.05), _V),
    "e": ((0.70, 0.00, 0.00, 0.45, 0.15, 0.00), _V),
    "I1": ((0.35, 0.00, 0.00, 0.30, 0.05, 0.00), _V),
    "i": ((0.25, 0.00, 0.00, 0.80, 0.20, 0.00), _V),
    "o": ((0.60, 0.80, 0.80, 0.00, 0.00, 0.20), _V),
    "O1": ((0.45, 0.75, 0.70, 0.00, 0.05, 0.15), _V),
    "u": ((0.30, 1.00, 1.00, 0.00, 0.00, 0.15), _V),
    "U1": ((0.25, 0.95, 0.90, 0.00, 0.05, 0.10), _V),
    "p": ((0.15, 0.0, 0.0, 0.0, 0.0, 0.0), (0.7, 0.1, 0.1, 0.2, 0.3, 0.3)),
    "b": ((0.15, 0.0, 0.0, 0.0, 0.0, 0.0), (0.7, 0.1, 0.1, 0.2, 0.3, 0.3)),
    "m": ((0.15, 0.0, 0.0, 0.0, 0.0, 0.0), (0.6, 0.1, 0.1, 0.2, 0.3, 0.3)),
    "f": ((0.15, 0.0, 0.0, 0.1, 0.3, 0.0), (0.7, 0.1, 0.1, 0.2, 0.5, 0.3)),
    "v": ((0.18, 0.0, 0.0, 0.1, 0.3, 0.0), (0.6, 0.1, 0.1, 0.2, 0.5, 0.3)),
    "t": ((0.20, 0.0, 0.0, 0.1, 0.0, 0.0), (0.4, 0.2, 0.2, 0.2, 0.1, 0.1)),
    "d": ((0.22, 0.0, 0.0, 0.1, 0.0, 0.0), (0.35, 0.2, 0.2, 0.2, 0.1, 0.1)),
    "n": ((0.25, 0.0, 0.0, 0.1, 0.0, 0.0), (0.3, 0.2, 0.2, 0.2, 0.1, 0.1)),
    "l": ((0.30, 0.0, 0.0, 0.1, 0.0, 0.0), (0.25, 0.2, 0.2, 0.2, 0.1, 0.1)),
    "r": ((0.30, 0.0, 0.0, 0.0, 0.0, 0.0), (0.25, 0.1, 0.1, 0.1, 0.1, 0.1)),
    "s": ((0.10, 0.0, 0.0, 0.35, 0.1, 0.0), (0.8, 0.1, 0.1, 0.4, 0.2, 0.1)),
    "z": ((0.12, 0.0, 0.0, 0.30, 0.1, 0.0), (0.7, 0.1, 0.1, 0.4, 0.2, 0.1)),
    "S1": ((0.15, 0.35, 0.65, 0.0, 0.3, 0.5), (0.7, 0.5, 0.7, 0.5, 0.5, 0.6)),
    "j": ((0.15, 0.35, 0.60, 0.0, 0.3, 0.5), (0.6, 0.5, 0.7, 0.5, 0.5, 0.6)),
    "C1": ((0.15, 0.30, 0.60, 0.0, 0.3, 0.45), (0.7, 0.5, 0.7, 0.5, 0.5, 0.6)),
    "c": ((0.18, 0.30, 0.55, 0.0, 0.3, 0.45), (0.6, 0.5, 0.7, 0.5, 0.5, 0.6)),
    "y": ((0.15, 0.0, 0.0, 0.50, 0.1, 0.0), (0.5, 0.25, 0.25, 0.6, 0.2, 0.1)),
    "k": ((0.30, 0.0, 0.0, 0.0, 0.0, 0.0), (0.25, 0.1, 0.1, 0.1, 0.1, 0.1)),
    "g": ((0.30, 0.0, 0.0, 0.0, 0.0, 0.0), (0.2, 0.1, 0.1, 0.1, 0.1, 0.1)),
    "h": ((0.45, 0.0, 0.0, 0.0, 0.0, 0.0), (0.05, 0.05, 0.05, 0.05, 0.05, 0.05)),
    "G1": ((0.50, 0.0, 0.0, 0.0, 0.0, 0.0), (0.05, 0.05, 0.05, 0.05, 0.05, 0.05)),
    "sil": ((0.0, 0.0, 0.0, 0.0, 0.0, 0.0), (0.5, 0.5, 0.5, 0.5, 0.5, 0.5)),
    "sp": ((0.05, 0.0, 0.0, 0.0, 0.0, 0.0), (0.25, 0.25, 0.25, 0.25, 0.25, 0.25)),
}
_BILABIAL = {"p": 1.0, "b": 1.0, "m": 1.0}
_LABIODENTAL = {"f": 1.0, "v": 0.85}
#: Spontaneous, speech-independent activity of the minor muscles (std of a slow smooth track).
_SPONTANEOUS = {"upper_lip_raise": 0.25, "lower_lip_evert": 0.25, "lip_corner_depress": 0.3,
                "lip_tension": 0.3, "corner_pull_left": 0.3, "corner_pull_right": 0.3,
                "chin_raise": 0.15, "lip_spread": 0.05}
_PUFF = {"p": 1.0, "b": 0.6, "t": 0.15, "d": 0.1, "k": 0.15, "g": 0.1, "C1": 0.1, "c": 0.1}


@dataclass(frozen=True)
class SpeakerStyle:
    """How one simulated speaker articulates (draw one with :meth:`random`).

    Gains scale the parameter targets (1 = the model's average speaker); times in seconds;
    ``stiffness_per_s`` is the natural frequency of the critically damped articulator dynamics
    (rad/s); ``asymmetry`` scales the face's left side by (1 + a) and its right side by
    (1 - a); ``jaw_lateral_mm`` is the sideways jaw deviation at full opening (mm, +x = left);
    ``noise_mm`` the tissue noise (mm, std); ``nonspeech_per_s`` the rate of smiles, lip presses
    and swallows (events per second); ``inhale_prob`` the chance that a pause shows an inhalation.
    """
    jaw_gain: float = 1.0
    rounding_gain: float = 1.0
    protrusion_gain: float = 1.0
    spread_gain: float = 1.0
    asymmetry: float = 0.0
    jaw_lateral_mm: float = 0.0
    anticipation_s: float = 0.065
    carryover_s: float = 0.04
    stiffness_per_s: float = 42.0
    noise_mm: float = 0.15
    nonspeech_per_s: float = 0.08
    inhale_prob: float = 0.6
    micro_seed: int = 0

    @classmethod
    def random(cls, rng: np.random.Generator) -> SpeakerStyle:
        """A plausible speaker drawn from ``rng``."""
        def g(sd: float) -> float:
            return float(np.exp(rng.normal(0.0, sd)))
        return cls(jaw_gain=g(0.1), rounding_gain=g(0.1), protrusion_gain=g(0.1),
                   spread_gain=g(0.1), asymmetry=float(rng.normal(0.0, 0.06)),
                   jaw_lateral_mm=float(rng.normal(0.0, 0.6)),
                   anticipation_s=float(rng.uniform(0.05, 0.09)),
                   carryover_s=float(rng.uniform(0.03, 0.055)),
                   stiffness_per_s=float(rng.uniform(34.0, 52.0)),
                   noise_mm=float(rng.uniform(0.12, 0.18)),
                   nonspeech_per_s=float(rng.uniform(0.04, 0.12)),
                   inhale_prob=float(rng.uniform(0.4, 0.8)),
                   micro_seed=int(rng.integers(0, 2**31)))


@dataclass(frozen=True)
class Motion:
    """Simulated facial motion of one utterance.

    Attributes
    ----------
    times_s : (T,) sample times, s
    displacement_mm : (T, M, 3) head-frame displacements from the layout's neutral positions,
        mm; rigid markers exactly 0
    params : (T, P) articulatory parameter tracks (dimensionless), columns ``param_names``
    param_names : the P parameter names (:data:`PARAM_NAMES`)
    """
    times_s: np.ndarray
    displacement_mm: np.ndarray
    params: np.ndarray
    param_names: tuple[str, ...]


@dataclass(frozen=True)
class ScriptedPhone:
    """A phone interval made up from text (:func:`phones_from_text`), for tests and benchmarks."""
    label: str
    start_s: float
    end_s: float
    word_index: int


def phones_from_text(text: str, *, rng: np.random.Generator, rate_factor: float = 1.0,
                     lead_s: float = 0.3, pause_s: float = 0.06) -> list[ScriptedPhone]:
    """Made-up tr29 phone timings of ``text``: one phone per letter, 50–150 ms each.

    Words are separated by ``sp`` (``pause_s`` long, sometimes longer); the utterance starts
    and ends with ``lead_s`` of ``sil``. ``rate_factor`` > 1 is faster speech (shorter phones).
    """
    words = [w for w in (("".join(c for c in w if c in LETTER_TO_PHONE))
                         for w in text.replace("İ", "i").replace("I", "ı").lower().split()) if w]
    if not words or rate_factor <= 0:
        raise FacelabError(f"needs at least one Turkish word and rate_factor > 0, got {text!r}, "
                           f"rate_factor={rate_factor!r}")
    out = [ScriptedPhone("sil", 0.0, lead_s, -1)]
    t = lead_s
    for w, word in enumerate(words):
        if w:
            d = pause_s * (1.0 + 4.0 * float(rng.random() < 0.15))
            out.append(ScriptedPhone("sp", t, t + d, -1))
            t += d
        for letter in word:
            label = LETTER_TO_PHONE[letter]
            d = float(rng.uniform(0.05, 0.15)) / rate_factor
            out.append(ScriptedPhone(label, t, t + d, w))
            t += d
    out.append(ScriptedPhone("sil", t, t + lead_s, -1))
    return out


def _check_phones(phones: Sequence, n_words: int | None) -> tuple[np.ndarray, ...]:
    labels = [getattr(p, "label", None) for p in phones]
    bad = sorted({str(lab) for lab in labels if lab not in TR29_LABELS})
    if not phones or bad:
        raise FacelabError(f"phones must be a non-empty sequence of tr29 labels; unknown: {bad}",
                           field="phones")
    start = np.array([p.start_s for p in phones], dtype=float)
    end = np.array([p.end_s for p in phones], dtype=float)
    word = np.array([p.word_index for p in phones], dtype=int)
    if not (np.all(np.isfinite(start)) and np.all(end > start) and np.all(np.diff(start) >= 0)):
        i = int(np.argmax(~(end > start))) if np.any(~(end > start)) else 0
        raise FacelabError(f"phone times must be finite, ordered and end > start; phone {i} is "
                           f"{labels[i]!r} {start[i]}–{end[i]} s", field="phones")
    if n_words is not None and word.max(initial=-1) >= n_words:
        raise FacelabError(f"word_emphasis has {n_words} values but phones use word index "
                           f"{word.max()}", field="word_emphasis")
    return np.array(labels, dtype=object), start, end, word


def _two_pole(x: np.ndarray, omega: float, dt: float, *, lead: bool = True) -> np.ndarray:
    """Critically damped second-order low-pass (two equal real poles), along axis 0.

    With ``lead`` the output is advanced by the filter's low-frequency delay (2 / omega): the
    articulators plan ahead, so the movement is centred on its targets instead of lagging.
    """
    a = np.exp(-omega * dt)
    y = lfilter([1 - a], [1, -a], x, axis=0, zi=x[:1] * a)[0]
    y = lfilter([1 - a], [1, -a], y, axis=0, zi=y[:1] * a)[0]
    if not lead:
        return y
    shift = min(int(round(2.0 / (omega * dt))), len(y) - 1)
    return np.concatenate([y[shift:], np.repeat(y[-1:], shift, axis=0)])


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, ...], *, cutoff_hz: float,
                  dt: float) -> np.ndarray:
    """Unit-variance smooth Gaussian noise, (F, ...) along axis 0."""
    white = rng.standard_normal(shape)
    a = np.exp(-2 * np.pi * cutoff_hz * dt)
    h = lfilter([1 - a], [1, -a], lfilter([1 - a], [1, -a], np.r_[1.0, np.zeros(2000)]))
    y = lfilter([1 - a], [1, -a], lfilter([1 - a], [1, -a], white, axis=0), axis=0)
    return y / np.sqrt(np.sum(h**2))


def _plateau(t: np.ndarray, start: np.ndarray, end: np.ndarray, ramp_s: float) -> np.ndarray:
    """(F, N) raised-cosine plateaus: 1 over each interval's middle half, ramps of ``ramp_s``."""
    core = 0.25 * (end - start)
    lo, hi = start + core, end - core
    d = np.maximum(lo[None] - t[:, None], 0) + np.maximum(t[:, None] - hi[None], 0)
    return np.where(d < ramp_s, 0.5 + 0.5 * np.cos(np.pi * np.minimum(d / ramp_s, 1)), 0.0)


def _resample(grid: np.ndarray, values: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Linear interpolation of (F, ...) values on a uniform grid at ``times`` (held at the ends)."""
    pos = np.clip((times - grid[0]) / (grid[1] - grid[0]), 0, grid.size - 1)
    i = np.minimum(pos.astype(int), grid.size - 2)
    w = (pos - i).reshape((-1,) + (1,) * (values.ndim - 1))
    return values[i] * (1 - w) + values[i + 1] * w


def _bump(t: np.ndarray, centre: float, width_s: float) -> np.ndarray:
    d = np.abs(t - centre) / width_s
    return np.where(d < 1, 0.5 + 0.5 * np.cos(np.pi * np.minimum(d, 1)), 0.0)


def _blended_tracks(t, labels, start, end, gain, sharp, style) -> np.ndarray:
    """(F, 6) dominance-blended targets of the :data:`_BLENDED` parameters."""
    targets = np.array([_TARGETS[lab][0] for lab in labels]) * gain          # (N, 6)
    alpha = np.array([_TARGETS[lab][1] for lab in labels])                   # (N, 6)
    alpha[:, 0] = np.minimum(1.5 * alpha[:, 0], 1.0)
    centre, half = 0.5 * (start + end), 0.3 * (end - start)
    tau = t[:, None] - centre[None]                                          # (F, N)
    outside = np.maximum(np.abs(tau) - half[None], 0.0)
    rate = np.where(tau < 0, 1.0 / style.anticipation_s, 1.0 / style.carryover_s) * sharp[None]
    dom = alpha[None] * np.exp(-outside * rate)[..., None]                   # (F, N, 6)
    return (np.einsum("fnp,np->fp", dom, targets)) / (dom.sum(axis=1) + 1e-3)


def _word_gains(word, word_emphasis, rng, rate_factor, effort) -> tuple[np.ndarray, np.ndarray]:
    """Per-phone target gains (N, 6) and dominance sharpness (N,) from prosody."""
    n_words = int(word.max(initial=-1)) + 1
    emph = np.ones(n_words) if word_emphasis is None else np.asarray(word_emphasis, float)
    emph = emph[:n_words] * np.exp(rng.normal(0.0, 0.05, n_words))
    e = np.where(word >= 0, emph[np.maximum(word, 0)], 1.0)
    under = rate_factor ** -0.3
    jaw = effort * e * under
    lips = (effort * e) ** 0.5 * under
    gain = np.column_stack([jaw, lips, lips, lips, lips, lips])
    return gain, e**1.5


def simulate_articulation(phones: Sequence, *, times_s: np.ndarray, layout: MarkerLayout,
                          word_emphasis: Sequence[float] | None = None, rate_factor: float = 1.0,
                          style: SpeakerStyle | None = None,
                          rng: np.random.Generator) -> Motion:
    """Simulate the marker displacements of one utterance from its phone timings.

    Parameters
    ----------
    phones : sequence of objects with ``label`` (tr29, ``sil``/``sp``), ``start_s``, ``end_s``
        (s) and ``word_index`` (-1 for pauses), in time order
    times_s : (T,) sample times, s (e.g. video frames at 30 fps)
    layout : the marker layout; needs markers with fdp 8.1–8.4 (the outer lip points)
    word_emphasis : one factor per word (1.0 neutral, 0.8–1.4); None = all 1.0
    rate_factor : speaking rate of the utterance, 1 = normal, > 1 = faster (undershoot)
    style : the speaker; None = :class:`SpeakerStyle` defaults
    rng : randomness (prosody jitter, noise, non-speech events)

    Returns
    -------
    Motion
        ``displacement_mm`` (T, M, 3), ``params`` (T, P) with P = len(:data:`PARAM_NAMES`).
    """
    times = np.asarray(times_s, dtype=float)
    if times.ndim != 1 or times.size == 0 or not np.all(np.isfinite(times)):
        raise FacelabError(f"times_s must be a non-empty 1-D finite array, got shape "
                           f"{times.shape}", field="times_s")
    if not np.isfinite(rate_factor) or rate_factor <= 0:
        raise FacelabError(f"rate_factor must be > 0, got {rate_factor!r}", field="rate_factor")
    labels, start, end, word = _check_phones(
        phones, None if word_emphasis is None else len(word_emphasis))
    style = SpeakerStyle() if style is None else style
    geometry = _face_geometry(layout)

    dt = 1.0 / _GRID_HZ
    t0 = min(times.min(), start[0]) - 0.2
    grid = t0 + dt * np.arange(int(np.ceil((max(times.max(), end[-1]) - t0) / dt)) + 2)
    effort = float(np.exp(rng.normal(0.0, 0.1)))
    gain, sharp = _word_gains(word, word_emphasis, rng, rate_factor, effort)
    gain = gain * np.array([style.jaw_gain, style.rounding_gain, style.protrusion_gain,
                            style.spread_gain, 1.0, 1.0])
    blended = _blended_tracks(grid, labels, start, end, gain, sharp, style)
    blended += 0.03 * _smooth_noise(rng, blended.shape, cutoff_hz=1.5, dt=dt)
    blended = _two_pole(blended, style.stiffness_per_s, dt)

    params = np.zeros((grid.size, len(PARAM_NAMES)))
    col = {name: i for i, name in enumerate(PARAM_NAMES)}
    for j, name in enumerate(_BLENDED):
        params[:, col[name]] = blended[:, j]
    w_gain = gain[:, 1]
    bil = np.array([_BILABIAL.get(lab, 0.0) for lab in labels])
    lab_d = np.array([_LABIODENTAL.get(lab, 0.0) for lab in labels])
    puff = np.array([_PUFF.get(lab, 0.0) for lab in labels]) * w_gain
    plateau = _plateau(grid, start, end, ramp_s=0.05)                         # (F, N)
    params[:, col["lip_close"]] = (plateau * bil).max(axis=1)
    params[:, col["labiodental"]] = (plateau * lab_d).max(axis=1)
    params[:, col["chin_raise"]] = 0.6 * _two_pole(params[:, col["lip_close"]], 15.0, dt) \
        * (0.7 + 0.3 * rng.random())
    release = np.exp(-0.5 * ((grid[:, None] - (end[None] - 0.01)) / 0.025) ** 2)
    params[:, col["cheek_puff"]] = (release * puff).sum(axis=1)
    for name, sd in _SPONTANEOUS.items():
        params[:, col[name]] += sd * _smooth_noise(rng, grid.shape, cutoff_hz=1.0, dt=dt)
    _add_pause_events(params, col, grid, labels, start, end, style, rng)

    out = _resample(grid, params, times)
    shape = (times.size, len(layout.markers), 3)
    noise = _resample(grid, style.noise_mm * _smooth_noise(
        rng, (grid.size, shape[1] * 3), cutoff_hz=3.0, dt=dt), times).reshape(shape)
    tissue = _micro_movements(geometry, style, rng, grid, times) \
        + noise * geometry.speech_mask[None, :, None]
    disp = enforce_lip_contact(_displacements(out, geometry, style, tissue), geometry)
    return Motion(times_s=times, displacement_mm=disp, params=out, param_names=PARAM_NAMES)


#: Minor soft-tissue movements: count, rms of the first (mm) and decay of the next ones.
_MICRO = (15, 1.8, 0.9)


def _micro_movements(g: _Geometry, style: SpeakerStyle, rng, grid, times) -> np.ndarray:
    """(T, M, 3) small independent movements with speaker-fixed, spatially smooth patterns.

    They stand for the many minor muscles and tissue effects the parameters leave out (the
    "subtle details" of the paper's higher PCs): each is a smooth random field over the face near
    the mouth (fixed per speaker by ``style.micro_seed``) times a slow smooth random track.
    """
    count, rms, decay = _MICRO
    pattern_rng = np.random.default_rng(style.micro_seed)
    p = g.neutral_mm
    d2 = ((p[:, None, :2] - p[None, :, :2]) ** 2).sum(-1)
    kernel = np.exp(-d2 / (2 * 15.0**2))
    w = np.linalg.cholesky(kernel + 1e-6 * np.eye(len(p)))
    near = np.exp(-0.5 * (g.distance_to_mouth / 35.0) ** 2) * g.speech_mask
    fields = np.einsum("mk,ckd->cmd", w, pattern_rng.standard_normal((count, len(p), 3)))
    fields *= near[None, :, None]
    fields /= np.linalg.norm(fields.reshape(count, -1), axis=1)[:, None, None]
    amp = rms * decay ** np.arange(count)
    dt = grid[1] - grid[0]
    tracks = _resample(grid, _smooth_noise(rng, (grid.size, count), cutoff_hz=2.0, dt=dt), times)
    return np.einsum("tc,cmd->tmd", tracks * amp, fields)


def _add_pause_events(params, col, grid, labels, start, end, style, rng) -> None:
    """Inhalation in some pauses; smiles, lip presses and swallows at random times."""
    for i, lab in enumerate(labels):
        if lab in PAUSES and end[i] - start[i] >= 0.15 and rng.random() < style.inhale_prob:
            amp = rng.uniform(0.08, 0.25)
            width = 0.5 * (end[i] - start[i])
            params[:, col["jaw_open"]] += amp * _bump(grid, 0.5 * (start[i] + end[i]), width)
    span = grid[-1] - grid[0]
    n_events = rng.poisson(style.nonspeech_per_s * span)
    for _ in range(n_events):
        kind = rng.choice(["smile", "lip_press", "swallow"], p=[0.45, 0.4, 0.15])
        centre = rng.uniform(grid[0], grid[-1])
        amp = rng.uniform(0.3, 1.0) if kind != "swallow" else rng.uniform(0.6, 1.0)
        params[:, col[kind]] += amp * _bump(grid, centre, rng.uniform(0.3, 0.8))




# --- parameters -> marker displacements ---------------------------------------------------

#: Jaw rotation at jaw_open = 1 (rad, about 7.5°: about 12 mm at the lower lip).
JAW_RAD_PER_UNIT = 0.13


@dataclass(frozen=True)
class _Geometry:
    neutral_mm: np.ndarray      # (M, 3)
    speech_mask: np.ndarray     # (M,) bool
    pivot_mm: np.ndarray        # (3,) a point on the jaw axis (parallel to x), behind the ear
    jaw_w: np.ndarray           # (M,) share of the jaw rotation each marker follows
    bases: dict                 # parameter name -> (M, 3) mm per unit
    upper: np.ndarray           # (K,) upper-lip marker of each lip pair
    lower: np.ndarray           # (K,) lower-lip marker of each pair
    above_w: np.ndarray         # (M,) how much a marker follows the upper lip's closing movement
    below_w: np.ndarray         # (M,) ... the lower lip's
    side: np.ndarray            # (M,) tanh(dx / 15): -1 right side, +1 left side
    distance_to_mouth: np.ndarray  # (M,) mm, from the mouth centre


def _fdp_position(layout: MarkerLayout, fdp: str) -> np.ndarray:
    marker = layout.by_fdp(fdp)
    if marker is None:
        raise FacelabError(f"the layout has no marker with fdp {fdp!r}; the articulatory model "
                           "needs the outer lip points 8.1–8.4", field="markers")
    return np.asarray(marker.neutral_mm, dtype=float)


def _face_geometry(layout: MarkerLayout) -> _Geometry:
    """Per-marker regions and basis vectors from where each marker sits relative to the mouth."""
    p = layout.neutral_mm
    up, lo, left, right = (_fdp_position(layout, f) for f in ("8.1", "8.2", "8.3", "8.4"))
    mouth = np.array([0.5 * (left[0] + right[0]), 0.5 * (up[1] + lo[1]), 0.5 * (up[2] + lo[2])])
    half_w = 0.5 * abs(left[0] - right[0])
    chin = layout.by_fdp("2.10")
    chin_dy = float(chin.neutral_mm[1] - mouth[1]) if chin is not None else -28.0
    dx, dy = p[:, 0] - mouth[0], p[:, 1] - mouth[1]
    speech = np.array([not m.rigid for m in layout.markers], dtype=bool)
    lip = (np.exp(-(np.maximum(np.abs(dx) - half_w, 0) / 6.0) ** 2)
           * np.exp(-(np.maximum(np.abs(dy) - 9.0, 0) / 5.0) ** 2))
    upper = 1.0 / (1.0 + np.exp(-dy / 1.5))
    lower = 1.0 - upper
    corner = np.clip(np.abs(dx) / half_w, 0, 1) ** 2
    mid = 1.0 - corner
    s = np.tanh(dx / 8.0)
    u = np.clip((10.0 - dy) / 18.0, 0, 1)
    cheek = np.exp(-((np.abs(dx) - 40.0) / 12.0) ** 2) * np.exp(-((dy - 12.0) / 16.0) ** 2)
    chin_w = np.exp(-((dy - chin_dy) / 14.0) ** 2) * np.exp(-(dx / 25.0) ** 2)
    nose = np.exp(-((dy - 24.0) / 8.0) ** 2) * np.exp(-(dx / 22.0) ** 2)
    jaw_w = u * u * (3 - 2 * u) + 0.25 * cheek * (dy > -5)
    _, normal = front_surface(p[:, 0], p[:, 1])
    normal = np.nan_to_num(normal, nan=0.0) * np.array([1.0, 0.0, 1.0])
    z0 = np.zeros_like(dx)

    def v(x, y, z):
        return np.column_stack([x + z0, y + z0, z + z0])

    bases = {
        "lip_round": v(-0.12 * dx * lip, (1.2 * upper - 1.0 * lower) * lip * mid, 1.0 * lip),
        "lip_protrude": v(0, 0.5 * (upper - lower) * lip, 3.5 * lip * (1 - 0.5 * corner)
                          + 1.0 * chin_w),
        "round_protrude": v(-0.04 * dx * lip, 0, 1.0 * lip),
        "lip_spread": v(0.2 * dx * lip + 1.5 * s * cheek, 0.8 * lip * corner + 0.8 * cheek,
                        -(0.5 + 1.5 * corner) * lip),
        "upper_lip_raise": v(0, 3.0 * upper * lip + 1.0 * nose, 0.8 * upper * lip),
        "lower_lip_evert": v(0, -1.5 * lower * lip * mid, 3.0 * lower * lip * mid),
        "labiodental": v(0, 1.0 * upper * lip * mid, -4.0 * lower * lip * mid),
        "lip_close": v(-0.03 * dx * lip, 0, -0.8 * lip * mid),
        "chin_raise": v(0, 2.5 * chin_w + 1.5 * lower * lip * mid, 1.5 * chin_w),
        "cheek_puff": 2.5 * cheek[:, None] * normal + v(0, 0, 0.8 * lip),
        "smile": v(4.0 * s * corner * lip + 1.0 * s * cheek,
                   3.5 * corner * lip + 3.0 * cheek + 1.0 * nose, -1.5 * corner * lip),
        "lip_corner_depress": v(0.5 * s * corner * lip, -3.0 * corner * lip - 1.0 * lower * lip
                                * mid - 0.5 * chin_w, 0),
        "lip_tension": v(0, (-1.0 * upper + 1.0 * lower) * lip * mid, -1.5 * lip),
        "corner_pull_left": v(3.0 * corner * lip, 1.0 * corner * lip, -1.0 * corner * lip)
        * (dx > 0)[:, None],
        "corner_pull_right": v(-3.0 * corner * lip, 1.0 * corner * lip, -1.0 * corner * lip)
        * (dx < 0)[:, None],
        "lip_press": v(-0.08 * dx * lip, (-1.0 * upper + 1.5 * lower) * lip * mid + 1.5 * chin_w,
                       -2.0 * lip + 1.0 * chin_w),
        "swallow": v(0, 2.5 * chin_w + (1.0 * lower - 0.8 * upper) * lip * mid,
                     -2.0 * chin_w - 1.5 * lip),
    }
    in_lip = speech & (lip > 0.9) & (np.abs(dx) < 0.8 * half_w)
    up_idx = np.flatnonzero(in_lip & (dy > 2.0))
    lo_idx = np.flatnonzero(in_lip & (dy < -2.0))
    if up_idx.size == 0 or lo_idx.size == 0:
        raise FacelabError("the layout has no upper or lower lip markers near 8.1/8.2",
                           field="markers")
    partner = up_idx[np.argmin(np.abs(p[lo_idx, None, 0] - p[None, up_idx, 0]), axis=1)]
    paired = np.zeros(len(p), dtype=bool)
    paired[up_idx] = paired[lo_idx] = True
    d_up = np.min(np.linalg.norm(p[:, None] - p[None, up_idx], axis=-1), axis=1)
    d_lo = np.min(np.linalg.norm(p[:, None] - p[None, lo_idx], axis=-1), axis=1)
    above_w = np.where(paired, 0.0, np.exp(-0.5 * (d_up / 10.0) ** 2) * (dy > -2.0) * speech)
    below_w = np.where(paired, 0.0, np.exp(-0.5 * (d_lo / 10.0) ** 2) * (dy < 2.0) * speech)
    pivot = mouth + np.array([0.0, 35.0, -95.0])
    return _Geometry(neutral_mm=p, speech_mask=speech, pivot_mm=pivot, jaw_w=jaw_w * speech,
                     bases={k: b * speech[:, None] for k, b in bases.items()}, upper=partner,
                     lower=lo_idx, above_w=above_w, below_w=below_w, side=np.tanh(dx / 15.0),
                     distance_to_mouth=np.linalg.norm(p - mouth, axis=1))


def _displacements(params: np.ndarray, g: _Geometry, style: SpeakerStyle,
                   tissue: np.ndarray) -> np.ndarray:
    """(T, M, 3) displacements from (T, P) parameter tracks, before lip contact is enforced.

    ``tissue`` (T, M, 3) holds the minor movements and noise, added before the lips close.
    """
    col = {name: i for i, name in enumerate(PARAM_NAMES)}
    theta = JAW_RAD_PER_UNIT * params[:, col["jaw_open"], None]              # (T, 1)
    r = g.neutral_mm - g.pivot_mm                                            # (M, 3)
    cos, sin = np.cos(theta) - 1.0, np.sin(theta)
    disp = np.zeros((params.shape[0],) + r.shape)
    disp[..., 0] = style.jaw_lateral_mm * params[:, col["jaw_open"], None] * g.jaw_w
    disp[..., 1] = (r[:, 1] * cos - r[:, 2] * sin) * g.jaw_w
    disp[..., 2] = (r[:, 1] * sin + r[:, 2] * cos) * g.jaw_w
    amount = {name: params[:, col[name]] for name in PARAM_NAMES if name in g.bases}
    amount["lip_spread"] = np.tanh(1.2 * params[:, col["lip_spread"]]) / np.tanh(1.2)
    amount["round_protrude"] = params[:, col["lip_round"]] * params[:, col["lip_protrude"]]
    for name, a in amount.items():
        disp += a[:, None, None] * g.bases[name][None]
    disp += tissue
    # Labiodental contact: the lower lip rises to the upper teeth, leaving a 2 mm gap.
    gap = disp[:, g.upper, 1] - disp[:, g.lower, 1]                          # (T, K)
    rise = params[:, col["labiodental"], None] * 0.9 * np.maximum(gap - 2.0, 0.0)
    _move_lips(disp, g, np.zeros_like(rise), rise)
    # Bilabial closure: close the gap, the lower lip doing most of the travel.
    gap = disp[:, g.upper, 1] - disp[:, g.lower, 1]
    close = params[:, col["lip_close"], None] * np.maximum(gap, 0.0)
    _move_lips(disp, g, -0.3 * close, 0.7 * close)
    return disp * (1.0 + style.asymmetry * g.side)[None, :, None]


def _move_lips(disp: np.ndarray, g: _Geometry, upper_dy: np.ndarray, lower_dy: np.ndarray):
    """Move paired lip markers by (T, K) y offsets; unpaired neighbours follow by proximity."""
    # numpy's stubs type ufunc.at's indices as integer arrays only, not a (slice, array) tuple
    np.add.at(disp[..., 1], (slice(None), g.lower), lower_dy)  # type: ignore[arg-type]
    np.add.at(disp[..., 1], (slice(None), g.upper), upper_dy / np.bincount(  # type: ignore[arg-type]
        g.upper, minlength=disp.shape[1])[g.upper])
    disp[..., 1] += upper_dy.mean(axis=1, keepdims=True) * g.above_w
    disp[..., 1] += lower_dy.mean(axis=1, keepdims=True) * g.below_w


def enforce_lip_contact(displacement_mm: np.ndarray, geometry: _Geometry) -> np.ndarray:
    """Push apart lip pairs whose gap went below 0, half each way; returns the array."""
    for _ in range(3):
        gap = displacement_mm[:, geometry.upper, 1] - displacement_mm[:, geometry.lower, 1]
        over = np.maximum(-gap, 0.0)
        if not np.any(over > 0):
            break
        # numpy's stubs type ufunc.at's indices as integer arrays only, not a (slice, array) tuple
        np.add.at(displacement_mm[..., 1], (slice(None), geometry.upper), 0.5 * over)  # type: ignore[arg-type]
        np.add.at(displacement_mm[..., 1], (slice(None), geometry.lower), -0.5 * over)  # type: ignore[arg-type]
    return displacement_mm
