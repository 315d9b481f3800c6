"""Line spectral frequencies (LSFs) of speech, as in the paper's section 3.2.

Consumes mono audio (an :class:`~pipeline.core.audio.Audio` or a sample array) and produces
:class:`~pipeline.core.audio.Features` of ``kind="lsf"``: per analysis frame the 18 LSFs in
radians, strictly increasing in (0, π), with the frame centre times.

The analysis follows the paper: pre-emphasis ``H(z) = 1 − 0.97 z⁻¹`` of the whole signal,
25 ms Hamming-windowed frames (every 10 ms, or centred on given times such as the video
frame times ``k / 30``), linear prediction of order 18 by the autocorrelation method and the
Levinson–Durbin recursion, and LSFs by the Chebyshev-domain root search of Kabal &
Ramachandran (1986) and Rothweiler (1999), the paper's references [15, 16]:

* ``A(z) = 1 + a₁z⁻¹ + … + a_p z⁻ᵖ`` gives the sum and difference polynomials
  ``P(z) = A(z) + z^-(p+1) A(1/z)`` and ``Q(z) = A(z) − z^-(p+1) A(1/z)``; for even ``p``
  their trivial roots ``z = −1`` (of P) and ``z = +1`` (of Q) are divided out, leaving two
  symmetric polynomials of degree ``p`` whose roots lie on the unit circle and interlace
  when ``A`` is minimum phase.
* On the unit circle each is ``e^{-jωp/2}`` times a real cosine series, i.e. a Chebyshev
  series ``Σ c_k T_k(x)`` in ``x = cos ω``.  Both series are evaluated for all frames of a
  block at once on a grid of 128 intervals uniform in ω (one product with a table of
  ``cos kω``); the sign changes bracket the ``p/2`` roots of each (exactly ``p/2`` changes
  prove one root per bracket, the series having degree ``p/2`` in x), and the brackets are
  refined together by the Illinois variant of regula falsi (a secant step that never
  leaves its bracket) with Clenshaw evaluation, to machine precision: until a bracket is
  4 ulp of 1 wide or the series' value is below its own rounding level
  (``2 (p/2 + 1) ε Σ|c_k|``).  LSF ``k`` is ``arccos`` of the ``k``-th root; the roots of
  P are the odd-numbered LSFs (ω₁, ω₃, …), those of Q the even-numbered ones.
* A frame whose brackets do not number ``p/2`` each (two roots in one grid cell) is
  searched again on a grid 32 times finer; a polynomial that is not minimum phase (only
  possible when ``lpc_to_lsf`` is given one) is bandwidth-expanded (``a_k γᵏ`` with
  γ = 0.995, then 0.995², 0.995³, …) until its LSFs interlace.

Degenerate frames.  The autocorrelation is conditioned before the recursion so that the
predictor is minimum phase and its LSFs stay distinct even for digital silence, DC or a
pure tone: a white-noise floor ``r₀ ← r₀ (1 + noise_floor) + L σ²`` (relative floor 1e-9,
i.e. −90 dB, plus an absolute floor σ = 1e-6 of full scale, −120 dBFS, so that digital
silence gives ``A(z) = 1`` and equally spaced LSFs ``kπ/(p+1)``) and a Gaussian lag window
``exp(−½ (2π f₀ k / f_s)²)`` with ``f₀ = 10 Hz``, which limits how sharp a spectral peak
can get.  Both change ordinary speech frames by far less than the frame-to-frame variation.
"""
from __future__ import annotations

import functools

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from pipeline.core.audio import ANALYSIS_RATE_HZ, Audio, Features, resample
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel

#: Prediction order of the paper.
ORDER = 18
#: Grid intervals over [0, π] of the coarse root search; a miss is searched again 32× finer.
GRID_INTERVALS = 128
#: Frames analysed at once: the working arrays of a block stay in the CPU caches.
BLOCK_FRAMES = 512
_FINER = 32
#: Brackets in x = cos ω are refined to this width: 4 ulp of 1, the series' own rounding level.
_X_TOLERANCE = 4 * np.finfo(np.float64).eps
_EXPANSION = 0.995
_ATTEMPTS = 60
#: Refinement steps taken before convergence is first checked.
_UNCHECKED_STEPS = 3


def preemphasize(samples: np.ndarray, *, coefficient: float = 0.97) -> np.ndarray:
    """Filter ``samples`` (n,) with ``1 − coefficient · z⁻¹`` (``y[0] = x[0]``)."""
    x = np.asarray(samples, dtype=np.float64)
    y = x.copy()
    y[1:] -= coefficient * x[:-1]
    return y


def autocorrelation(frames: np.ndarray, *, max_lag: int) -> np.ndarray:
    """``r[f, k] = Σ_n x[f, n] x[f, n + k]`` for ``k = 0 … max_lag``.

    (F, L) frames → (F, max_lag + 1) autocorrelation.
    """
    length = frames.shape[1]
    r = np.zeros((frames.shape[0], max_lag + 1))
    for k in range(min(max_lag, length - 1) + 1):
        r[:, k] = np.einsum("ij,ij->i", frames[:, :length - k], frames[:, k:])
    return r


def lpc(frames: np.ndarray, order: int = ORDER, *, rate_hz: int = ANALYSIS_RATE_HZ,
        noise_floor: float = 1e-9, floor_rms: float = 1e-6,
        lag_window_hz: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """Linear prediction by the autocorrelation method and the Levinson–Durbin recursion.

    Parameters
    ----------
    frames : (F, L) or (L,)
        Frames as they are to be analysed (already pre-emphasised and windowed).
    order
        Prediction order ``p``.
    rate_hz
        Sample rate, Hz (sets the lag window's width).
    noise_floor, floor_rms, lag_window_hz
        Conditioning of the autocorrelation (module docstring); 0, 0, 0 is the plain method.

    Returns
    -------
    a : (F, p + 1)
        ``A(z) = a₀ + a₁z⁻¹ + … + a_p z⁻ᵖ`` with ``a₀ = 1``; the predictor is
        ``x̂[n] = −Σ a_k x[n − k]``.
    gain : (F,)
        ``√E_p``, the root of the final prediction-error energy (summed over the frame),
        so that ``gain² / |A(e^{jω})|²`` models the frame's power spectrum.
    """
    frames = np.asarray(frames, dtype=np.float64)
    single = frames.ndim == 1
    frames = np.atleast_2d(frames)
    if frames.ndim != 2 or frames.shape[1] < 1:
        raise FacelabError(f"lpc: frames must be (F, L), got shape {frames.shape}")
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 1:
        raise FacelabError(f"lpc: order must be a positive whole number, got {order!r}")
    if not np.all(np.isfinite(frames)):
        raise FacelabError("lpc: frames hold NaN or infinite samples")
    r = autocorrelation(frames, max_lag=order)
    if lag_window_hz > 0:
        lags = np.arange(order + 1)
        r *= np.exp(-0.5 * (2 * np.pi * lag_window_hz * lags / rate_hz) ** 2)
    r[:, 0] = r[:, 0] * (1.0 + noise_floor) + frames.shape[1] * floor_rms ** 2
    a, error = levinson(r)
    gain = np.sqrt(np.maximum(error, 0.0))
    return (a[0], gain[0]) if single else (a, gain)


def levinson(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Levinson–Durbin recursion over frames: r (F, p + 1) → (a (F, p + 1), error (F,)).

    Frames with ``r₀ = 0`` give ``A(z) = 1`` and error 0.
    """
    n_frames, order = r.shape[0], r.shape[1] - 1
    a = np.zeros((n_frames, order + 1))
    a[:, 0] = 1.0
    error = r[:, 0].copy()
    safe = np.where(error > 0, error, 1.0)
    for i in range(1, order + 1):
        acc = r[:, i] + np.einsum("ij,ij->i", a[:, 1:i], r[:, i - 1:0:-1])
        k = np.where(error > 0, -acc / safe, 0.0)
        a[:, 1:i] += k[:, None] * a[:, i - 1:0:-1]
        a[:, i] = k
        error = error * (1.0 - k * k)
        safe = np.where(error > 0, error, 1.0)
    return a, error


def _chebyshev_coefficients(a: np.ndarray) -> np.ndarray:
    """a (F, p + 1), p even → (2F, p/2 + 1) Chebyshev coefficients of P' (rows :F), Q' (F:)."""
    n_frames, half = a.shape[0], (a.shape[1] - 1) // 2
    ext = np.concatenate([a, np.zeros((n_frames, 1))], axis=1)
    total, diff = ext + ext[:, ::-1], ext - ext[:, ::-1]
    sign = (-1.0) ** np.arange(half + 1)
    p_defl = sign * np.cumsum(sign * total[:, :half + 1], axis=1)   # P / (1 + z⁻¹)
    q_defl = np.cumsum(diff[:, :half + 1], axis=1)                   # Q / (1 − z⁻¹)
    series = np.concatenate([p_defl, q_defl], axis=0)[:, ::-1].copy()
    series[:, 1:] *= 2.0
    return series


def _clenshaw(c: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Σ_k c[k, j] T_k(x[j]) for c (n + 1, N) and x (N,), by Clenshaw's recurrence."""
    two_x = 2.0 * x
    b1 = c[-1].copy()
    b2 = np.zeros_like(x)
    for k in range(c.shape[0] - 2, 0, -1):
        b0 = two_x * b1
        b0 -= b2
        b0 += c[k]
        b1, b2 = b0, b1
    b1 *= x
    b1 -= b2
    b1 += c[0]
    return b1


@functools.lru_cache(maxsize=8)
def _grid(intervals: int, half: int) -> tuple[np.ndarray, np.ndarray]:
    """x = cos ω (G + 1,) on a grid uniform in ω over [0, π]; T_k(x) = cos kω (half + 1, G + 1)."""
    omega = np.linspace(0.0, np.pi, intervals + 1)
    return np.cos(omega), np.cos(np.outer(np.arange(half + 1), omega))


def _bracket(series: np.ndarray, intervals: int):
    """Grid search over rows of Chebyshev series (R, half + 1).

    Returns ``ok`` (R,), True where a row has exactly ``half`` sign changes (then each grid
    cell with one holds exactly one root, since the series has degree ``half``), and for
    those rows the brackets ``(x0, f0, x1, f1)``, each (count of ok, half).
    """
    half = series.shape[1] - 1
    x, chebyshev = _grid(intervals, half)
    values = np.einsum("rk,kg->rg", series, chebyshev)   # not BLAS: its threads thrash here
    negative = values < 0
    rows, cols = np.nonzero(negative[:, 1:] ^ negative[:, :-1])
    ok = np.bincount(rows, minlength=series.shape[0]) == half
    if not ok.all():
        keep = ok[rows]
        rows, cols = rows[keep], cols[keep]
    flat = rows * values.shape[1] + cols
    values = values.ravel()
    return ok, tuple(v.reshape(-1, half) for v in (x[cols], values[flat], x[cols + 1],
                                                   values[flat + 1]))


def _illinois(series, x0, f0, x1, f1) -> np.ndarray:
    """Refine brackets [x0, x1] (R, m) of the roots of ``series`` (R, n + 1) rows.

    The values at the ends differ in sign (``f < 0`` at exactly one end), which every step
    keeps, so each new point is a convex combination of the ends and stays in the bracket.
    A root is done when its bracket is ``_X_TOLERANCE`` wide or a value is below the
    rounding level of the series (any such point is as good a root as another); done roots
    leave the working set.
    """
    shape = x0.shape
    coeffs = np.repeat(series, shape[1], axis=0)
    noise = 2 * coeffs.shape[1] * np.finfo(np.float64).eps * np.abs(coeffs).sum(axis=1)
    coeffs = np.ascontiguousarray(coeffs.T)
    x0, f0, x1, f1 = (v.ravel() for v in (x0, f0, x1, f1))
    roots = np.empty(x0.shape[0])
    active = np.arange(x0.shape[0])
    for iteration in range(100):
        if iteration >= _UNCHECKED_STEPS:     # none of the coarse brackets is done sooner
            done = (np.abs(x1 - x0) <= _X_TOLERANCE) | (np.minimum(abs(f0), abs(f1)) <= noise)
            n_done = int(np.count_nonzero(done))
            if n_done == active.size:
                break
            if 4 * n_done >= active.size:     # set the done roots aside
                roots[active[done]] = np.where(np.abs(f1) <= np.abs(f0), x1, x0)[done]
                keep = ~done
                active, coeffs, noise = active[keep], coeffs[:, keep], noise[keep]
                x0, f0, x1, f1 = x0[keep], f0[keep], x1[keep], f1[keep]
        x2 = (x0 * f1 - x1 * f0) / (f1 - f0)
        f2 = _clenshaw(coeffs, x2)
        crossed = (f2 < 0) != (f1 < 0)
        # the Illinois rule: the new point and the end it brackets with; an end kept twice
        # in a row has its value halved
        x0 = np.where(crossed, x1, x0)
        f0 = np.where(crossed, f1, 0.5 * f0)
        x1, f1 = x2, f2
    roots[active] = np.where(np.abs(f1) <= np.abs(f0), x1, x0)
    return roots.reshape(shape)


def _search(a: np.ndarray, intervals: int) -> tuple[np.ndarray, np.ndarray]:
    """LSFs of the rows of ``a`` whose roots the grid brackets and interlace.

    Returns ``ok`` (F,) and the LSFs (count of ok, p) of those rows.
    """
    n_frames = a.shape[0]
    series = _chebyshev_coefficients(a)
    ok2, brackets = _bracket(series, intervals)
    ok = ok2[:n_frames] & ok2[n_frames:]
    keep = np.concatenate([ok[ok2[:n_frames]], ok[ok2[n_frames:]]])
    roots = _illinois(series[np.concatenate([ok, ok])], *(b[keep] for b in brackets))
    omega = np.arccos(np.clip(roots, -1.0, 1.0))        # ascending: the grid runs 0 → π
    n_ok = int(np.count_nonzero(ok))
    p_roots, q_roots = omega[:n_ok], omega[n_ok:]
    interlaced = (np.all(p_roots > 0, axis=1) & np.all(p_roots < q_roots, axis=1)
                  & np.all(q_roots[:, :-1] < p_roots[:, 1:], axis=1)
                  & (q_roots[:, -1] < np.pi))
    ok[np.flatnonzero(ok)[~interlaced]] = False
    lsf = np.empty((int(np.count_nonzero(interlaced)), a.shape[1] - 1))
    lsf[:, 0::2], lsf[:, 1::2] = p_roots[interlaced], q_roots[interlaced]
    return ok, lsf


def lpc_to_lsf(a: np.ndarray) -> np.ndarray:
    """LSFs of prediction polynomials by the Chebyshev-domain root search.

    Parameters
    ----------
    a : (F, p + 1) or (p + 1,)
        ``A(z)`` coefficients with ``a₀ ≠ 0`` (normalised to 1), ``p`` even.

    Returns
    -------
    lsf : (F, p) or (p,)
        Radians, strictly increasing in (0, π); odd-numbered from P, even-numbered from Q.
        A polynomial that is not minimum phase is bandwidth-expanded until it is (module
        docstring), so its LSFs describe the expanded polynomial.
    """
    a = np.asarray(a, dtype=np.float64)
    single = a.ndim == 1
    a = np.atleast_2d(a)
    if a.ndim != 2 or a.shape[1] < 3 or (a.shape[1] - 1) % 2:
        raise FacelabError(f"lpc_to_lsf: a must be (F, p + 1) with p even, got shape {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(a[:, 0] == 0):
        raise FacelabError("lpc_to_lsf: coefficients must be finite with a₀ ≠ 0")
    a = a / a[:, :1]
    lsf = np.empty((a.shape[0], a.shape[1] - 1))
    pending = np.arange(a.shape[0])
    work = a
    for attempt in range(_ATTEMPTS):
        intervals = GRID_INTERVALS if attempt == 0 else GRID_INTERVALS * _FINER
        ok, found = _search(work, intervals)
        lsf[pending[ok]] = found
        pending, work = pending[~ok], work[~ok]
        if pending.size == 0:
            return lsf[0] if single else lsf
        if attempt > 0:     # not minimum phase: move the roots of A inwards, ever faster
            work = work * (_EXPANSION ** attempt) ** np.arange(work.shape[1])
    raise FacelabError("lpc_to_lsf: no line spectral frequencies found for "
                       f"{pending.size} polynomial(s)")


def lsf_to_lpc(lsf: np.ndarray) -> np.ndarray:
    """Prediction polynomials from LSFs: the inverse of :func:`lpc_to_lsf`.

    Parameters
    ----------
    lsf : (F, p) or (p,)
        Radians, strictly increasing in (0, π), ``p`` even.

    Returns
    -------
    a : (F, p + 1) or (p + 1,)
        ``A(z) = (P(z) + Q(z)) / 2`` with ``P = (1 + z⁻¹) Π (1 − 2 cos ω_odd z⁻¹ + z⁻²)`` and
        ``Q = (1 − z⁻¹) Π (1 − 2 cos ω_even z⁻¹ + z⁻²)``; ``a₀ = 1``.
    """
    lsf = np.asarray(lsf, dtype=np.float64)
    single = lsf.ndim == 1
    lsf = np.atleast_2d(lsf)
    if lsf.ndim != 2 or lsf.shape[1] < 2 or lsf.shape[1] % 2:
        raise FacelabError(f"lsf_to_lpc: lsf must be (F, p) with p even, got shape {lsf.shape}")
    if not (np.all(np.isfinite(lsf)) and np.all(lsf > 0) and np.all(lsf < np.pi)
            and np.all(np.diff(lsf, axis=1) > 0)):
        raise FacelabError("lsf_to_lpc: LSFs must be strictly increasing in (0, π) rad")
    p_poly = _from_roots(np.cos(lsf[:, 0::2]), trivial=+1.0)
    q_poly = _from_roots(np.cos(lsf[:, 1::2]), trivial=-1.0)
    a = 0.5 * (p_poly + q_poly)[:, :-1]
    return a[0] if single else a


def _from_roots(cosines: np.ndarray, *, trivial: float) -> np.ndarray:
    """(1 + trivial z⁻¹) Π_k (1 − 2 c_k z⁻¹ + z⁻²) over frames: (F, m) → (F, 2m + 2)."""
    n_frames, m = cosines.shape
    poly = np.zeros((n_frames, 2 * m + 2))
    poly[:, 0] = 1.0
    poly[:, 1] = trivial
    for k in range(m):
        c = -2.0 * cosines[:, k:k + 1]
        poly[:, 2:] = poly[:, 2:] + c * poly[:, 1:-1] + poly[:, :-2]
        poly[:, 1] = poly[:, 1] + c[:, 0] * poly[:, 0]
    return poly


def frame_starts(n_samples: int, *, rate_hz: int, frame_s: float, hop_s: float,
                 frame_times_s: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, int]:
    """First samples of the frames and their centre times: (starts (F,), times_s (F,), L).

    Without ``frame_times_s`` frame ``k`` starts at sample ``k · hop`` and is centred at
    ``(k · hop + L / 2) / rate_hz``; only whole frames inside the signal are used. With
    them, each frame is centred on its time to the nearest sample (zeros outside the signal).
    """
    length = int(round(frame_s * rate_hz))
    if length < 2:
        raise FacelabError(f"frame_s = {frame_s!r} s gives fewer than 2 samples at "
                           f"{rate_hz} Hz")
    if frame_times_s is None:
        hop = int(round(hop_s * rate_hz))
        if hop < 1:
            raise FacelabError(f"hop_s = {hop_s!r} s gives less than one sample at "
                               f"{rate_hz} Hz")
        count = 0 if n_samples < length else 1 + (n_samples - length) // hop
        starts = np.arange(count) * hop
        return starts, (starts + length / 2) / rate_hz, length
    times = np.asarray(frame_times_s, dtype=np.float64)
    if times.ndim != 1 or not np.all(np.isfinite(times)):
        raise FacelabError("frame_times_s must be a 1-D array of finite times in seconds")
    starts = np.round(times * rate_hz - length / 2).astype(np.int64)
    return starts, times.copy(), length


def _block_frames(windows: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Rows ``starts`` of the frame view: a strided view when they are evenly spaced."""
    step = starts[1] - starts[0] if starts.shape[0] > 1 else 1
    if step > 0 and np.all(np.diff(starts) == step):
        return windows[starts[0]:starts[-1] + 1:step]
    return windows[starts]


def lsf_features(audio: Audio | np.ndarray, *, rate_hz: int = ANALYSIS_RATE_HZ,
                 order: int = ORDER, frame_s: float = 0.025, hop_s: float = 0.010,
                 frame_times_s: np.ndarray | None = None, preemphasis: float = 0.97,
                 progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> Features:
    """LSF features of speech (paper section 3.2).

    Parameters
    ----------
    audio
        An :class:`Audio` (resampled to ``rate_hz`` if it has another rate) or samples (n,)
        at ``rate_hz``.
    rate_hz
        Analysis sample rate, Hz (16 kHz).
    order
        LPC order (18); even.
    frame_s, hop_s
        Hamming frame length and hop, s (25 ms, 10 ms).
    frame_times_s : (F,), optional
        Frame centre times, s (for example the video frame times ``k / 30``); replaces the hop.
    preemphasis
        Coefficient α of ``1 − α z⁻¹`` (0.97).
    progress, cancel
        ``progress(fraction, message)`` and ``cancel() -> bool``, checked every block.

    Returns
    -------
    Features
        ``times_s`` (F,) frame centres, ``values`` (F, order) LSFs in radians, ``kind="lsf"``.
    """
    if isinstance(audio, Audio):
        samples = resample(audio.samples, from_hz=audio.rate_hz, to_hz=rate_hz)
    else:
        samples = np.asarray(audio, dtype=np.float64)
        if samples.ndim != 1:
            raise FacelabError(f"audio samples must be 1-D (mono), got shape {samples.shape}")
    if not np.all(np.isfinite(samples)):
        raise FacelabError("audio holds NaN or infinite samples")
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 2 \
            or order % 2:
        raise FacelabError(f"order must be an even whole number ≥ 2, got {order!r}")
    starts, times, length = frame_starts(samples.shape[0], rate_hz=rate_hz, frame_s=frame_s,
                                         hop_s=hop_s, frame_times_s=frame_times_s)
    emphasised = preemphasize(samples, coefficient=preemphasis)
    padded = np.concatenate([np.zeros(length), emphasised, np.zeros(length)])
    starts = np.clip(starts, -length, samples.shape[0]) + length
    windows = sliding_window_view(padded, length)           # (n + L + 1, L), a view
    hamming = np.hamming(length)
    values = np.empty((starts.shape[0], order))
    for first in range(0, starts.shape[0], BLOCK_FRAMES):
        check_cancel(cancel)
        block = slice(first, first + BLOCK_FRAMES)
        frames = _block_frames(windows, starts[block]) * hamming
        a, _ = lpc(frames, order, rate_hz=rate_hz)
        values[block] = lpc_to_lsf(a)
        if progress is not None:
            progress(min(first + BLOCK_FRAMES, starts.shape[0]) / max(starts.shape[0], 1),
                     "LSF analysis")
    return Features(times_s=times, values=values, kind="lsf")
