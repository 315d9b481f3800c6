"""Turkish voices for the demo lab: libespeak-ng (from ``espeakng-loader``) through ctypes.

Consumes a list of words and a :class:`VoiceSpec` (one simulated speaker); produces a
:class:`Speech`: mono float32 audio at 22050 Hz with tr29 phone timings (FORMATS.md §7)
that tile the whole utterance, and word timings.

How espeak's phoneme events become tr29 (measured with libespeak-ng 1.52, voice ``tr``):

===========  =====  =========================================================
espeak       tr29   seen for
===========  =====  =========================================================
a            a      a
e E &        e      e (``&`` = stressed open e, ``E`` = unstressed)
i I          i      i (``I`` = lax i)
@            I1     ı
o O          o      o
u U          u      u
y Y          U1     ü
W            O1     ö
b d f h      same   b d f h, and m n p s t v z likewise
k c          k      k (``c`` = palatal k, e.g. "iki")
g J          g      g (``J`` = palatal g before front vowels: "göl", "güzel")
l L          l      l (``L`` = velarised l: "bol", "lale")
R *          r      r (``*`` = tap between vowels, ``R`` elsewhere)
S            S1     ş
tS           C1     ç
dZ           c      c
Z            j      j
j            y      y, and ğ where it is realised as a glide ("değil", "eğer")
_ _: _!      sp     pauses (``sil`` at the ends of the utterance)
===========  =====  =========================================================

Stress marks (``'``, ``,``) and the length mark ``:`` are dropped. ğ after a vowel is
mostly not realised as a phone of its own: espeak lengthens the vowel ("dağ", "sığ") or
merges a vowel–ğ–vowel run into one vowel ("ağabey"), or drops it ("soğuk", "öğle").
All espeak phones of the utterance are aligned (edit distance) to all its letters; a
letter that got no espeak phone (a ğ, one half of a geminate "hatta", a merged "ağa")
shares the interval of the neighbouring phone, split evenly, so the sequence is one phone
per letter. A genuine substitution would keep espeak's phone (the audio has it; none was
seen over the sentence list); an espeak phone without a letter is merged into the phone
it touches. Numbers have no letters and keep espeak's phones (it spells them out).

Timing convention: a phone starts at its phoneme event, except that a consonant starts
where its *prepause* starts. libespeak-ng writes the prepause (a stop's closure, 40-60 ms;
the silence before some fricatives) before it sends the consonant's event, so taken
literally the events would give a stop's closure to the vowel before it; the silence before
a consonant's event (below ``PREPAUSE_LEVEL``, or ``PREPAUSE_BELOW_DB`` under the phone
before it, for breathy voices) is therefore moved into the consonant.
Not corrected (no event marks it, and libespeak-ng exports nothing that would): after a liquid
or nasal espeak sends a vowel's event only after the vowel's start frames (``synthesize.c``,
``Generate``: "for vowels following a liquid or nasal, do the phoneme event after the
vowel-start"), so those vowels start 10-20 ms late. The aligner's boundary calibration
(:mod:`pipeline.speech.boundary_calibration`) learns such conventions from labelled utterances.
"""
from __future__ import annotations

import atexit
import ctypes
import functools
import html
import shutil
import sys
import tempfile
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.core.errors import FacelabError
from pipeline.formats.phoneset import SHORT_PAUSE, SILENCE, VOWELS
from pipeline.speech.sentences import letters_to_phones

SAMPLE_RATE = 22050
#: Silence added before and after the speech (s), so every utterance starts and ends silent.
EDGE_SILENCE_S = 0.2
#: espeak's own silence after the speech is cut to this (s); its last ~0.15 s still fade.
MAX_TRAILING_S = 0.3
#: Shorter espeak pauses between words are given to the phone before them (s).
MIN_PAUSE_S = 0.02
#: Phones espeak gives less time (a coda liquid before a consonant) borrow up to this (s).
MIN_PHONE_S = 0.015
#: Silence at least this long (s) just before a consonant's event is its prepause (a stop
#: closure), and part of the consonant.
MIN_PREPAUSE_S = 0.002
#: The level (RMS, of full scale; -50 dBFS) below which audio counts as a pause's silence.
PREPAUSE_LEVEL = 10 ** (-50 / 20)
#: A stop's closure is also a pause when it is this far (dB) below the loudest 10 ms of the
#: phone before it (the breathy variants' closures hold breath noise above -50 dBFS).
PREPAUSE_BELOW_DB = 20.0

ESPEAK_TO_TR29: dict[str, str] = {
    "a": "a", "e": "e", "E": "e", "&": "e", "i": "i", "I": "i", "@": "I1",
    "o": "o", "O": "o", "u": "u", "U": "u", "y": "U1", "Y": "U1", "W": "O1",
    "b": "b", "d": "d", "f": "f", "h": "h", "m": "m", "n": "n", "p": "p", "s": "s",
    "t": "t", "v": "v", "z": "z", "k": "k", "c": "k", "g": "g", "J": "g",
    "l": "l", "L": "l", "R": "r", "*": "r", "r": "r", "S": "S1", "tS": "C1",
    "dZ": "c", "Z": "j", "j": "y",
}
#: Letters an espeak phone may stand for besides its own label.
_ALSO = {"y": {"G1"}}


#: The allowed range of :attr:`VoiceSpec.formant_scale`.
FORMANT_SCALE_RANGE = (0.8, 1.25)
#: The files of libespeak-ng's data folder that a private data folder holds (Turkish, and the
#: English voice espeak_Initialize loads first); see :func:`_private_data`.
_DATA_FILES = ("phondata", "phondata-manifest", "phonindex", "phontab", "intonations",
               "tr_dict", "en_dict", "lang/trk/tr", "lang/gmw/en")
_FORMANTS = 9                     # espeak's formant lines 0..8 (frequency %, height %, width %)


@dataclass(frozen=True)
class VoiceSpec:
    """One simulated speaker: an espeak Turkish variant with rate, pitch and formant settings.

    Attributes
    ----------
    name : the speaker's name.
    variant : an espeak-ng voice variant (``m1`` .. ``m8``, ``f1`` .. ``f5``), "" for none.
    rate_wpm : speaking rate, words per minute (80-450 with the rate factor).
    pitch, pitch_range : espeak's pitch and pitch range, 0-100.
    formant_scale : every formant frequency of the variant times this (0.8-1.25): below 1 a
        longer vocal tract, above 1 a shorter one. 1.0 is the variant as shipped (and the same
        audio as before the setting existed); another value speaks through a variant file
        with scaled ``formant`` lines in a private copy of espeak's data (:func:`_private_data`).
    """

    name: str
    variant: str = ""
    rate_wpm: int = 160
    pitch: int = 50
    pitch_range: int = 50
    formant_scale: float = 1.0


@dataclass(frozen=True)
class PhoneTiming:
    """One tr29 phone interval; ``word_index`` is -1 for ``sil`` and ``sp``."""

    label: str
    start_s: float
    end_s: float
    word_index: int


@dataclass(frozen=True)
class WordTiming:
    """One input word and the interval its phones cover (s)."""

    text: str
    start_s: float
    end_s: float


@dataclass(frozen=True)
class Speech:
    """A synthesized utterance.

    Attributes
    ----------
    audio
        (n,) float32 samples in [-1, 1] at ``sample_rate``.
    sample_rate
        Hz (22050).
    phones
        tr29 labels with ``sil`` first and last and ``sp`` at pauses, tiling
        [0, n / sample_rate] without gaps.
    words
        One per input word, in order.
    espeak_phones
        The raw (mnemonic, start_s) phoneme events, on the same clock as ``audio``.
    """

    audio: np.ndarray
    sample_rate: int
    phones: tuple[PhoneTiming, ...]
    words: tuple[WordTiming, ...]
    espeak_phones: tuple[tuple[str, float], ...]

    @property
    def duration_s(self) -> float:
        """Length of ``audio`` in seconds."""
        return self.audio.shape[0] / self.sample_rate


@dataclass(frozen=True)
class _SynthEvent:
    """A word or phoneme event of libespeak-ng (``espeak_EVENT``, the fields facelab uses)."""

    kind: int                   # _EVENT_WORD or _EVENT_PHONEME
    text_position: int          # 1-based character position in the SSML text
    sample: int                 # audio position (samples)
    name: str                   # the phoneme mnemonic; "" for a word event


@dataclass
class _RawPhone:
    """An espeak phone (or pause) and its interval in samples; mutable while the timeline is
    built (``end`` is set once the next phone's start is known, a short pause moves it)."""

    mnemonic: str
    start: int
    end: int
    word: int                   # from espeak's word events; -1 before the first


@dataclass(frozen=True)
class _Letter:
    """One letter of the words as its tr29 phone."""

    label: str
    word: int


@dataclass(frozen=True)
class _Match:
    """One step of the letter-to-espeak alignment: a letter, an espeak phone, or both."""

    letter: int | None          # index into the letters
    espeak: int | None          # index into espeak's phones


@dataclass(frozen=True)
class _Extra:
    """An espeak phone without a letter; ``label`` is None for a mnemonic outside tr29."""

    label: str | None
    start: int
    end: int
    word: int


@dataclass
class _Phone:
    """A tr29 phone's interval in samples on the timeline; mutable, as merging an extra phone
    and widening short phones move its edges in place."""

    label: str
    start: int
    end: int
    word: int                   # -1 for a pause


def espeak_to_tr29(mnemonic: str) -> str | None:
    """The tr29 label of an espeak Turkish phoneme mnemonic.

    Stress marks (``'`` ``,``) and the length mark ``:`` are ignored; pauses (``_``,
    ``_:``, ``_!``) give ``"sp"``. Returns ``None`` for anything that is not a phone.
    """
    if mnemonic.startswith("_"):
        return SHORT_PAUSE
    core = mnemonic.strip("',:;")
    return ESPEAK_TO_TR29.get(core)


# --- the engine ------------------------------------------------------------------------

class _EventId(ctypes.Union):
    _fields_ = [("number", ctypes.c_int), ("name", ctypes.c_char_p),
                ("string", ctypes.c_char * 8)]


class _Event(ctypes.Structure):
    _fields_ = [("type", ctypes.c_int), ("unique_identifier", ctypes.c_uint),
                ("text_position", ctypes.c_int), ("length", ctypes.c_int),
                ("audio_position", ctypes.c_int), ("sample", ctypes.c_int),
                ("user_data", ctypes.c_void_p), ("id", _EventId)]


_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int,
                             ctypes.POINTER(_Event))
_EVENT_WORD, _EVENT_PHONEME = 1, 7
_AUDIO_OUTPUT_SYNCHRONOUS = 2
_INIT_PHONEME_EVENTS, _INIT_DONT_EXIT = 0x0001, 0x8000
_CHARS_UTF8, _SSML = 0x1, 0x10
_RAND_SEED = 20070
_RATE, _VOLUME, _PITCH, _RANGE, _PUNCTUATION, _CAPITALS, _WORDGAP = 1, 2, 3, 4, 5, 6, 7


class _Engine:
    """libespeak-ng, loaded afresh for each utterance; ``synth`` holds a lock while it runs.

    libespeak-ng keeps wave-generator state in function-local statics that no API call
    resets, not even ``espeak_Terminate`` + ``espeak_Initialize`` (measured, 1.52):
    ``Flutter_ix`` (the pitch-flutter phase, ``AdvanceParameters``) and ``cycle_count``
    (the pitch-cycle counter of the roughness modulation, ``Wavegen``). As a frame ends
    only at a pitch-cycle boundary, a different flutter phase moves phone boundaries by
    up to ~15 ms, not just the samples. So each utterance gets a fresh copy of the
    library's data: load, initialise, speak, terminate and unload (``dlclose``; about
    1.5 ms more per utterance, 5.5 -> 7 ms for a sentence). Each synthesis then equals the
    first one of a fresh process.
    """

    def __init__(self) -> None:
        import espeakng_loader  # deferred: loads libespeak-ng only when speaking

        self.path = espeakng_loader.get_library_path()
        self.shipped_data = espeakng_loader.get_data_path().encode()
        self.data = self.shipped_data               # the data folder _load initialises with
        self._chunks: list[np.ndarray] = []
        self._events: list[_SynthEvent] = []
        self._callback = _CALLBACK(self._on_synth)  # referenced for the process's life
        self.lock = threading.Lock()

    def _load(self) -> ctypes.CDLL:
        """A freshly loaded and initialised libespeak-ng (the caller holds the lock)."""
        lib = ctypes.CDLL(self.path)
        lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p,
                                          ctypes.c_int]
        lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
        lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
        lib.espeak_ng_SetRandSeed.argtypes = [ctypes.c_long]
        lib.espeak_Synth.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint,
                                     ctypes.c_int, ctypes.c_uint, ctypes.c_uint,
                                     ctypes.c_void_p, ctypes.c_void_p]
        rate = lib.espeak_Initialize(_AUDIO_OUTPUT_SYNCHRONOUS, 0, self.data,
                                     _INIT_PHONEME_EVENTS | _INIT_DONT_EXIT)
        if rate != SAMPLE_RATE:
            _unload(lib, initialised=rate > 0)
            raise FacelabError(f"libespeak-ng did not start (espeak_Initialize gave {rate})",
                               path=self.data.decode())
        lib.espeak_SetSynthCallback(self._callback)
        return lib

    def _on_synth(self, wav, n, events) -> int:
        if n > 0:
            self._chunks.append(np.ctypeslib.as_array(wav, (n,)).copy())
        i = 0
        while events[i].type != 0:
            e = events[i]
            if e.type in (_EVENT_WORD, _EVENT_PHONEME):
                name = e.id.string.decode("utf-8", "replace") if e.type == _EVENT_PHONEME else ""
                self._events.append(_SynthEvent(e.type, e.text_position, e.sample, name))
            i += 1
        return 0

    def synth(self, ssml: str, voice: VoiceSpec,
              rate_wpm: int) -> tuple[np.ndarray, list[_SynthEvent]]:
        """Speak ``ssml``; return the int16 samples and the word and phoneme events."""
        name = "tr" + (f"+{voice.variant}" if voice.variant else "")
        with self.lock:
            if voice.formant_scale == 1.0:
                self.data = self.shipped_data
            else:
                self.data, scaled = _private_data(self.shipped_data.decode(), voice.variant,
                                                  voice.formant_scale)
                name = f"tr+{scaled}"
            lib = self._load()
            try:
                if lib.espeak_SetVoiceByName(name.encode()) != 0:
                    raise FacelabError(f"espeak has no voice '{name}' (variants are m1..m8, "
                                       "f1..f5)", field=f"voice '{voice.name}'")
                for parameter, value in ((_RATE, rate_wpm), (_PITCH, voice.pitch),
                                         (_RANGE, voice.pitch_range), (_VOLUME, 100),
                                         (_PUNCTUATION, 0), (_CAPITALS, 0), (_WORDGAP, 0)):
                    lib.espeak_SetParameter(parameter, value, 0)
                lib.espeak_ng_SetRandSeed(_RAND_SEED)   # breathy variants use noise
                self._chunks, self._events = [], []
                data = ssml.encode("utf-8")
                status = lib.espeak_Synth(data, len(data) + 1, 0, 1, 0, _CHARS_UTF8 | _SSML,
                                          None, None)
                lib.espeak_Synchronize()
                chunks, events = self._chunks, self._events
                self._chunks, self._events = [], []
            finally:
                _unload(lib)
        if status != 0:
            raise FacelabError(f"espeak_Synth failed with status {status}", field=ssml[:60])
        audio = np.concatenate(chunks) if chunks else np.zeros(0, np.int16)
        return audio, events


_private_folder: Path | None = None


def _private_data(shipped: str, variant: str, scale: float) -> tuple[bytes, str]:
    """(a data folder for libespeak-ng, the name of a variant in it): ``variant`` (or the
    plain voice for "") with every formant frequency times ``scale``.

    The folder is made once per process (a temporary folder, removed at exit) with copies of
    the Turkish files of the ``shipped`` data folder (:data:`_DATA_FILES`, about 0.9 MB); each
    scaled variant is written to its ``voices/!v`` once, as ``vt_<variant>_<scale × 1000>``.
    The caller holds the engine's lock.
    """
    global _private_folder
    if _private_folder is None:
        folder = Path(tempfile.mkdtemp(prefix="facelab-espeak-"))
        atexit.register(shutil.rmtree, folder, ignore_errors=True)
        for rel in _DATA_FILES:
            (folder / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(Path(shipped) / rel, folder / rel)
        (folder / "voices" / "!v").mkdir(parents=True)
        _private_folder = folder
    name = f"vt_{variant or 'none'}_{round(scale * 1000):04d}"
    target = _private_folder / "voices" / "!v" / name
    if not target.is_file():
        base = (Path(shipped) / "voices" / "!v" / variant).read_text(encoding="utf-8") \
            if variant else "language variant\n"
        target.write_text(scale_formants(base, scale), encoding="utf-8")
    return str(_private_folder).encode(), name


def scale_formants(variant_text: str, scale: float) -> str:
    """An espeak-ng variant file with every formant frequency times ``scale``.

    ``formant N FREQ HEIGHT WIDTH`` lines (percent of the default voice's formant N, 0-8) get
    ``round(FREQ × scale)``; formants the file does not set (100 % by default) get a line of
    their own. Other lines are kept.
    """
    lines, seen = [], set()
    for line in variant_text.splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[0] == "formant" and parts[1].isdigit():
            parts[2] = str(round(float(parts[2]) * scale))
            seen.add(int(parts[1]))
            line = " ".join(parts)
        lines.append(line)
    lines += [f"formant {k} {round(100 * scale)} 100 100" for k in range(_FORMANTS) if k not in seen]
    return "\n".join(lines) + "\n"


def _unload(lib: ctypes.CDLL, *, initialised: bool = True) -> None:
    """Terminate ``lib`` (joining its threads) and unload it, so that its statics go too."""
    import _ctypes  # deferred: platform-specific (dlclose or FreeLibrary)

    if initialised:
        lib.espeak_Terminate()
    if sys.platform == "win32":
        _ctypes.FreeLibrary(lib._handle)
    else:
        _ctypes.dlclose(lib._handle)


_engine: _Engine | None = None
_engine_lock = threading.Lock()


def _get_engine() -> _Engine:
    global _engine
    with _engine_lock:
        if _engine is None:
            _engine = _Engine()
        return _engine


# --- text in, events out ---------------------------------------------------------------

def _prosody(factor: float) -> tuple[str, str]:
    """SSML opening and closing tags that realise an emphasis ``factor`` (1.0 = none)."""
    if abs(factor - 1.0) < 1e-3:
        return "", ""
    rate = round(100.0 / factor)                  # 1.4 -> 71 % of the rate: slower
    pitch = round(60.0 * (factor - 1.0))          # 1.4 -> +24 %: higher
    volume = round(120.0 * (factor - 1.0))        # 1.4 -> +48 %: louder
    return (f'<prosody rate="{rate}%" pitch="{pitch:+d}%" volume="{volume:+d}%">',
            "</prosody>")


def _ssml(words: Sequence[str], emphasis: Sequence[float]) -> tuple[str, list[int]]:
    """The SSML text and the character offset (0-based) where each word starts in it.

    Factors are rounded to 0.05 and neighbouring words with the same factor share one
    ``<prosody>`` element, as each element costs room in espeak's clause buffer.
    """
    factors = [round(f * 20) / 20 for f in emphasis]
    text, starts = "<speak>", []
    for i, (word, factor) in enumerate(zip(words, factors)):
        opening, closing = _prosody(factor)
        spoken = html.escape(word.replace("'", "").replace("’", ""), quote=False)
        if i and factors[i - 1] == factor:
            opening = ""
        if i + 1 < len(words) and factors[i + 1] == factor:
            closing = ""
        text += (" " if i else "") + opening
        starts.append(len(text))
        text += spoken + closing
    return text + ".</speak>", starts


def _all_spoken(events: Sequence[_SynthEvent], word_starts: Sequence[int],
                n_letters: int) -> bool:
    """False when espeak skipped words: it drops the start of a clause whose SSML controls
    overflow its clause buffer (seen with ~5 or more ``<prosody>`` elements). A single
    word without its own event (a clitic: "ister misin") is normal."""
    starts = np.array(word_starts)
    seen = {int(np.searchsorted(starts, e.text_position - 1, side="right")) - 1
            for e in events if e.kind == _EVENT_WORD}
    missing = sorted(set(range(len(word_starts))) - seen)
    phones = sum(e.kind == _EVENT_PHONEME and not e.name.startswith("_") for e in events)
    return 0 in seen and not (np.diff(missing) == 1).any() and phones >= 0.7 * n_letters


def _fewer_emphases(emphasis: Sequence[float]):
    """The emphasis patterns to try in turn: as asked, then fewer and fewer marked words."""
    yield list(emphasis)
    order = sorted(range(len(emphasis)), key=lambda i: -abs(emphasis[i] - 1.0))
    for keep in (4, 2, 1, 0):
        if keep < sum(abs(f - 1.0) >= 0.025 for f in emphasis):
            yield [emphasis[i] if i in order[:keep] else 1.0 for i in range(len(emphasis))]


def _prepause_start(samples: np.ndarray, start: int, floor: int) -> int:
    """Where the (near-)silence that ends at sample ``start`` begins, not before ``floor``.

    Walks back from ``start`` in 1 ms blocks while a block's RMS stays below the pause level:
    ``PREPAUSE_LEVEL``, or ``PREPAUSE_BELOW_DB`` under the loudest 10 ms of the phone before,
    whichever is higher — a pause is exact zeros, but the breathy variants fill a stop's
    closure with breath noise at -40 to -55 dBFS, which only a level relative to the vowel
    tells from the vowel itself. Returns ``start`` itself when the silence is shorter than
    ``MIN_PREPAUSE_S``.
    """
    block = SAMPLE_RATE // 1000
    before = samples[max(floor, 0):start].astype(float)
    level = PREPAUSE_LEVEL * 32768.0
    if before.shape[0] >= 10 * block:
        power = np.convolve(before * before, np.ones(10 * block) / (10 * block), mode="valid")
        level = max(level, float(np.sqrt(power.max())) * 10 ** (-PREPAUSE_BELOW_DB / 20))
    first = start
    while first - block >= floor and first <= samples.shape[0]:
        chunk = samples[first - block:first].astype(float)
        if np.sqrt(np.mean(chunk * chunk)) >= level:
            break
        first -= block
    return first if start - first >= MIN_PREPAUSE_S * SAMPLE_RATE else start


def _espeak_phones(events: Sequence[_SynthEvent], word_starts: Sequence[int],
                   samples: np.ndarray) -> list[_RawPhone]:
    """Raw phones (and pauses), in samples, from the event list.

    A word's first phone starts at the word event (so a stop's closure is its own) unless
    the event comes with the previous word's last phone (espeak syllabifies a coda
    consonant into the next word: "bizim eve"). Inside a word a consonant starts where
    its *prepause* starts: libespeak-ng (synthesize.c, ``Generate``) writes a phone's
    prepause (``DoPause(p->prepause)``: the closure of a stop, 40-60 ms, or the silence
    before some fricatives) *before* it sends the phone's event, so the event marks the
    burst and the closure, exact zeros in the audio, would otherwise count as the end of
    the phone before. Each phone ends where the next starts, and the last ends at the end
    of the audio.
    """
    starts = np.array(word_starts)
    phones: list[_RawPhone] = []
    word, word_start = -1, None
    for event in events:
        name, sample = event.name, event.sample
        if event.kind == _EVENT_WORD:
            index = int(np.searchsorted(starts, event.text_position - 1, side="right")) - 1
            if index > word:                      # one word may give several events
                word, word_start = index, sample
        elif name:
            start = sample
            if word_start is not None and (not phones or word_start > phones[-1].start):
                start = min(sample, word_start)   # else espeak joined a coda to this word
            elif phones and not phones[-1].mnemonic.startswith("_") and not name.startswith("_") \
                    and espeak_to_tr29(name) not in VOWELS:
                start = _prepause_start(samples, sample, phones[-1].start + 1)
            phones.append(_RawPhone(name, start, start, word))   # end: set below
            word_start = None
    for this, following in zip(phones, phones[1:]):
        this.end = following.start
    if phones:
        phones[-1].end = max(samples.shape[0], phones[-1].start)
    return phones


# --- espeak phones -> tr29, one phone per letter ------------------------------------

def _same(letter: str, label: str | None) -> bool:
    return label is not None and (letter == label or letter in _ALSO.get(label, ()))


def _align(letters: Sequence[str], labels: Sequence[str | None]) -> list[_Match]:
    """Edit-distance alignment of letter phones to espeak's labels.

    Returns the matches in order. Leaving out a ğ costs less than leaving out another
    letter, as espeak mostly does not voice it.
    """
    n, m = len(letters), len(labels)
    sub = np.array([[0.0 if _same(x, y) else (9.0 if y is None else 1.0) for y in labels]
                    for x in letters]).reshape(n, m)
    dele = np.array([0.6 if x == "G1" else 1.0 for x in letters])
    cost = np.zeros((n + 1, m + 1))
    cost[1:, 0] = np.cumsum(dele)
    cost[0, 1:] = np.arange(1, m + 1)
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            cost[i, j] = min(cost[i - 1, j - 1] + sub[i - 1, j - 1],
                             cost[i - 1, j] + dele[i - 1], cost[i, j - 1] + 1.0)
    matches, i, j = [], n, m
    while i or j:
        if i and j and cost[i, j] == cost[i - 1, j - 1] + sub[i - 1, j - 1]:
            matches.append(_Match(i - 1, j - 1))
            i, j = i - 1, j - 1
        elif i and cost[i, j] == cost[i - 1, j] + dele[i - 1]:
            matches.append(_Match(i - 1, None))
            i -= 1
        else:
            matches.append(_Match(None, j - 1))
            j -= 1
    return matches[::-1]


def _group_phones(letters: Sequence[_Letter], raw: Sequence[_RawPhone]) -> list[_Phone]:
    """tr29 phones of words from the espeak phones espeak gave for them.

    Parameters
    ----------
    letters
        The letters of the words; empty for a number.
    raw
        The espeak phones, pauses left out; their word index (from espeak's word events)
        is used for phones without a letter.

    Returns
    -------
    list of _Phone
        The tr29 phones in time order.
    """
    labels = [espeak_to_tr29(p.mnemonic) for p in raw]
    matches = _align([x.label for x in letters], labels) if letters else \
        [_Match(None, j) for j in range(len(raw))]
    items: list[_Phone | _Extra | _Letter] = []
    for match in matches:
        i, j = match.letter, match.espeak
        if i is not None and j is not None:
            label = labels[j]
            same = _same(letters[i].label, label)
            # label is never None here: pairing a letter with a non-phone costs more than
            # leaving out both
            items.append(_Phone(letters[i].label if same or label is None else label,
                                raw[j].start, raw[j].end, letters[i].word))
        elif j is not None:
            label = labels[j]
            if not letters and label is not None:
                items.append(_Phone(label, raw[j].start, raw[j].end, max(raw[j].word, 0)))
            else:
                items.append(_Extra(label, raw[j].start, raw[j].end, max(raw[j].word, 0)))
        elif i is not None:
            items.append(letters[i])
    return _split_deletions(_merge_insertions(items))


def _merge_insertions(items: Sequence[_Phone | _Extra | _Letter]) -> list[_Phone | _Letter]:
    """Give each espeak phone without a letter to the phone it touches, before or after.

    Moves the edges of the phones in ``items`` in place.
    """
    out: list[_Phone | _Letter] = []
    pending: list[_Extra] = []
    for item in items:
        last = next((it for it in reversed(out) if isinstance(it, _Phone)), None)
        if isinstance(item, _Extra) and last is not None and last.end == item.start:
            last.end = item.end
        elif isinstance(item, _Extra):
            pending.append(item)
        else:
            if isinstance(item, _Phone):
                alone: list[_Phone] = []
                for extra in reversed(pending):
                    if extra.end == item.start:
                        item.start = extra.start
                    else:                         # touches nothing: keep espeak's label
                        alone.insert(0, _alone(extra))
                out.extend(alone)
                pending = []
            out.append(item)
    return out + [_alone(extra) for extra in pending]


def _alone(extra: _Extra) -> _Phone:
    """An espeak phone without a letter as a phone of its own (a pause if not a tr29 phone)."""
    return _Phone(extra.label, extra.start, extra.end, extra.word) if extra.label else \
        _Phone(SHORT_PAUSE, extra.start, extra.end, -1)


def _fit(letter: _Letter, donor: _Phone | None) -> float:
    """How well a left-out letter fits inside ``donor``'s interval (0: no donor)."""
    if donor is None:
        return 0.0
    if letter.label == donor.label or (letter.label == "G1" and donor.label in VOWELS):
        return 3.0                                # the same sound, or ğ lengthening a vowel
    return 2.0 if letter.word == donor.word else 1.0  # prefer a phone of the same word


def _split_deletions(items: Sequence[_Phone | _Letter]) -> list[_Phone]:
    """Share a neighbour's interval with the letters espeak left out.

    A left-out letter shares the interval of the phone before or after it, preferring one
    with its label (geminates "gitti", merged vowels "ağa"), a vowel for ğ (the
    lengthening), then a phone of its own word. espeak leaves out only those, except that
    after a ``<prosody>`` change it now and then loses a phoneme event (the sound is in the
    audio, inside the next phone). A letter is dropped only when espeak gave no phone.
    """
    phones = [it for it in items if isinstance(it, _Phone)]
    runs: list[list[_Letter]] = [[] for _ in range(len(phones) + 1)]
    k = 0
    for it in items:
        if isinstance(it, _Phone):
            k += 1
        else:
            runs[k].append(it)
    before: list[list[_Letter]] = [[] for _ in phones]    # letters that go before phone k
    after: list[list[_Letter]] = [[] for _ in phones]
    for k, run in enumerate(runs):
        prev = phones[k - 1] if k > 0 else None
        nxt = phones[k] if k < len(phones) else None
        score = [sum(_fit(d, prev) for d in run[:s]) + sum(_fit(d, nxt) for d in run[s:])
                 for s in range(len(run) + 1)]
        s = max(range(len(run) + 1), key=lambda s: (score[s], s))
        if prev is not None:
            after[k - 1] += run[:s]
        if nxt is not None:
            before[k] += run[s:]
    result: list[_Phone] = []
    for phone, first, last in zip(phones, before, after):
        parts: list[_Letter | _Phone] = [*first, phone, *last]
        edges = np.linspace(phone.start, phone.end, len(parts) + 1).round().astype(int)
        result += [_Phone(d.label, int(a), int(b), d.word)
                   for d, a, b in zip(parts, edges, edges[1:])]
    return result


def _widen_short(timeline: list[_Phone], min_samples: int) -> None:
    """Give phones shorter than ``min_samples`` time from their longer neighbour, in place."""
    for k, phone in enumerate(timeline):
        need = min_samples - (phone.end - phone.start)
        if need <= 0:
            continue
        prev = timeline[k - 1] if k > 0 and timeline[k - 1].end == phone.start else None
        nxt = timeline[k + 1] if k + 1 < len(timeline) and timeline[k + 1].start == phone.end \
            else None
        prev_length = prev.end - prev.start if prev is not None else -1
        next_length = nxt.end - nxt.start if nxt is not None else -1
        if max(prev_length, next_length) < 3 * min_samples:
            continue
        if prev is not None and prev_length >= next_length:
            prev.end = phone.start = phone.start - need
        elif nxt is not None:
            nxt.start = phone.end = phone.end + need


# --- the stage -------------------------------------------------------------------------

def _check(words: Sequence[str], voice: VoiceSpec, emphasis, rate_factor: float) -> list[float]:
    if isinstance(words, str) or len(words) == 0:
        raise FacelabError(f"needs a non-empty list of words, got {words!r}", field="words")
    for i, word in enumerate(words):
        if not isinstance(word, str) or not word.strip() or any(c.isspace() for c in word):
            raise FacelabError(f"is {word!r}; a word must be text without spaces",
                               field=f"word {i}")
    emphasis = [1.0] * len(words) if emphasis is None else [float(f) for f in emphasis]
    if len(emphasis) != len(words):
        raise FacelabError(f"has {len(emphasis)} factors for {len(words)} words",
                           field="emphasis")
    bad = [f for f in emphasis if not 0.5 <= f <= 2.0]
    if bad:
        raise FacelabError(f"factor {bad[0]} is outside [0.5, 2.0]", field="emphasis")
    rate = voice.rate_wpm * rate_factor
    if not (np.isfinite(rate) and 80 <= rate <= 450):
        raise FacelabError(f"rate {voice.rate_wpm} wpm x rate_factor {rate_factor} = {rate} "
                           "wpm is outside espeak's 80-450", field=f"voice '{voice.name}'")
    for field in ("pitch", "pitch_range"):
        if not 0 <= getattr(voice, field) <= 100:
            raise FacelabError(f"{field} is {getattr(voice, field)}, outside 0-100",
                               field=f"voice '{voice.name}'")
    low, high = FORMANT_SCALE_RANGE
    if not (np.isfinite(voice.formant_scale) and low <= voice.formant_scale <= high):
        raise FacelabError(f"formant_scale is {voice.formant_scale}, outside {low}-{high}",
                           field=f"voice '{voice.name}'")
    if voice.variant and voice.variant not in available_variants():
        raise FacelabError(f"variant {voice.variant!r} is not an espeak voice variant "
                           "(m1..m8, f1..f5, ...)", field=f"voice '{voice.name}'")
    return emphasis


@functools.cache
def available_variants() -> tuple[str, ...]:
    """Names of the espeak voice variants shipped with ``espeakng-loader`` (``m1``, ``f2``...)."""
    import espeakng_loader  # deferred: loads libespeak-ng only when speaking

    folder = Path(espeakng_loader.get_data_path()) / "voices" / "!v"
    return tuple(sorted(p.name for p in folder.iterdir()
                        if p.is_file() and p.name.replace("_", "").isalnum()))


def synthesize(words: Sequence[str], voice: VoiceSpec, *,
               emphasis: Sequence[float] | None = None, rate_factor: float = 1.0) -> Speech:
    """Speak ``words`` with ``voice`` and return the audio with tr29 phone timings.

    Parameters
    ----------
    words
        The utterance, one Turkish word per item (punctuation already stripped; numbers
        are spelled out by espeak and keep espeak's phones).
    voice
        The simulated speaker.
    emphasis
        One factor per word, 1.0 neutral (typical 0.8-1.4, allowed 0.5-2.0). A factor
        ``f`` wraps the word in SSML ``<prosody>`` with rate ``100/f`` %, pitch
        ``+60(f-1)`` % and volume ``+120(f-1)`` %: emphasised words are slower, higher
        and louder (factors rounded to 0.05). espeak skips words when a clause holds too
        many ``<prosody>`` elements; then only the most emphasised 4, 2 or 1 words (or
        none) keep their factor.
    rate_factor
        Scales the speaking rate of the whole utterance (``voice.rate_wpm * rate_factor``
        must lie in 80-450 wpm).

    Returns
    -------
    Speech
        Audio (n,) float32 at 22050 Hz with ``EDGE_SILENCE_S`` of silence before and
        ``EDGE_SILENCE_S``-``MAX_TRAILING_S`` after the speech; phones tile [0, n / 22050] s.

    Notes
    -----
    The result depends only on the arguments: libespeak-ng keeps wave-generator state
    from one utterance to the next (the pitch-flutter phase), so each call loads the
    library afresh (about 1.5 ms) and gives what the first call of a fresh process
    gives. Calls are serialised by a lock (the library is global).
    """
    emphasis = _check(words, voice, emphasis, rate_factor)
    for pattern in _fewer_emphases(emphasis):
        ssml, word_starts = _ssml(words, pattern)
        samples, events = _get_engine().synth(ssml, voice, round(voice.rate_wpm * rate_factor))
        if _all_spoken(events, word_starts, sum(len(letters_to_phones(w)) for w in words)):
            break
    raw = _espeak_phones(events, word_starts, samples)
    speech_idx = [k for k, p in enumerate(raw) if not p.mnemonic.startswith("_")]
    if not speech_idx:
        raise FacelabError("espeak produced no phones", field=" ".join(words))
    first, last = raw[speech_idx[0]].start, raw[speech_idx[-1]].end
    timeline: list[_Phone] = []
    for k in range(speech_idx[0], speech_idx[-1] + 1):   # pauses between words
        pause = raw[k]
        if not pause.mnemonic.startswith("_") or pause.end <= pause.start:
            continue
        if pause.end - pause.start >= MIN_PAUSE_S * SAMPLE_RATE:
            timeline.append(_Phone(SHORT_PAUSE, pause.start, pause.end, -1))
        else:                                     # too short: the phone before keeps it
            raw[k - 1].end = pause.end
    # espeak's word events are not reliable word boundaries (none for the clitic "mi" in
    # "ister misin", a coda or onset may sit on the wrong side), so all phones are aligned
    # to all letters at once; only words without letters (numbers) keep espeak's phones.
    spoken = [p for p in raw if not p.mnemonic.startswith("_")]
    letterless = {w for w, word in enumerate(words) if not letters_to_phones(word)}
    for w in letterless:
        timeline += _group_phones([], [p for p in spoken if p.word == w])
    letters = [_Letter(x, w) for w, word in enumerate(words) for x in letters_to_phones(word)]
    timeline += _group_phones(letters, [p for p in spoken if p.word not in letterless])
    timeline.sort(key=lambda t: t.start)
    _widen_short(timeline, round(MIN_PHONE_S * SAMPLE_RATE))
    return _assemble(samples, timeline, first, last, words, events)


def _assemble(samples: np.ndarray, timeline: Sequence[_Phone], first: int, last: int,
              words: Sequence[str], events: Sequence[_SynthEvent]) -> Speech:
    """Pad the audio with silence and turn the sample timeline into a tiling in seconds."""
    lead = round(EDGE_SILENCE_S * SAMPLE_RATE)
    trailing = min(max(samples.shape[0] - last, lead), round(MAX_TRAILING_S * SAMPLE_RATE))
    speech = samples[:last + trailing].astype(np.float32) / 32768.0
    audio = np.concatenate([np.zeros(lead, np.float32), speech,
                            np.zeros(last + trailing - speech.shape[0], np.float32)])
    total = audio.shape[0]
    edges = [lead + first] + [lead + t.end for t in timeline]
    edges[-1] = lead + last
    phones = [PhoneTiming(SILENCE, 0.0, edges[0] / SAMPLE_RATE, -1)]
    for phone, start, end in zip(timeline, edges, edges[1:]):
        if end > start:                           # the tiling closes any gap
            phones.append(PhoneTiming(phone.label, start / SAMPLE_RATE, end / SAMPLE_RATE,
                                      phone.word))
    phones.append(PhoneTiming(SILENCE, edges[-1] / SAMPLE_RATE, total / SAMPLE_RATE, -1))
    word_timings, cursor = [], phones[1].start_s
    for w, word in enumerate(words):
        mine = [p for p in phones if p.word_index == w]
        word_start = mine[0].start_s if mine else cursor
        cursor = mine[-1].end_s if mine else cursor
        word_timings.append(WordTiming(word, word_start, cursor))
    raw = tuple((e.name, (lead + e.sample) / SAMPLE_RATE) for e in events
                if e.kind == _EVENT_PHONEME)
    return Speech(audio, SAMPLE_RATE, tuple(phones), tuple(word_timings), raw)
