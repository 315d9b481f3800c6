"""The parameters of codebook training and synthesis (the paper's sections 3.1 and 3.3–3.6), in
one frozen object, and the paper's constants they default to.

Consumes nothing; produces :class:`CodebookParams`, which training
(:func:`pipeline.codebook.model.train_model`), synthesis
(:func:`pipeline.codebook.synthesis.synthesize_utterance`), the evaluation and the sweep
(:mod:`pipeline.evaluation`) and the live synthesizer take, and which a trained model keeps
(``TrainedModel.settings``, the ``params`` object of the model file:
:meth:`CodebookParams.to_json`, :meth:`CodebookParams.from_json`).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from os import PathLike
from typing import Any

import numpy as np

from pipeline.codebook.context_codebook import MAX_CONTEXT
from pipeline.core.errors import FacelabError

#: The paper's weighting constant w of eq. 3.
W_DEFAULT = 10.0
#: The paper's dynamic-range constant v of eq. 2.
V_DEFAULT = 10.0
#: The paper's range of γ (eq. 6) searched incrementally, and its step.
GAMMA_RANGE = (0.2, 2.0)
GAMMA_STEP = 0.1
#: The paper's knot spacing m (a knot every 3 video frames; eq. 9, section 3.6).
KNOT_FACTOR_M = 3
#: Width of the half-Hamming transitions into silence, s (section 3.6).
TRANSITION_S = 0.2

SPEAKER_MODES = ("all", "av")
#: Keys of the model file's ``params`` object that :meth:`CodebookParams.from_json` reads.
JSON_KEYS = ("context", "top_n", "n_pcs", "w", "v", "gamma_range", "gamma_step", "knot_factor_m",
             "transition_s", "speaker_mode")


def gamma_grid(gamma_range: tuple[float, float], step: float) -> np.ndarray:
    """(G,) the γ values of the incremental search, ``gamma_range[0]`` to ``gamma_range[1]``
    in steps of ``step`` (rounded to 10 decimals, so 0.1 steps give 0.2, 0.3, … exactly)."""
    low, high = gamma_range
    return np.round(np.arange(low, high + 1e-9, step), 10)


#: The paper's γ values, 0.2 to 2 in steps of 0.1.
GAMMAS = gamma_grid(GAMMA_RANGE, GAMMA_STEP)


@dataclass(frozen=True)
class CodebookParams:
    """Every knob of codebook training and synthesis, with the paper's defaults.

    Attributes
    ----------
    context : context level C, phones of context on each side scored by eq. 3 (0–4; section
        3.5; the paper's 3). The codebook keeps 4 either way, so C is a synthesis setting.
    top_n : N, the number of best-scoring context-phones whose acoustic vectors are weighted
        per frame (≥ 1; section 3.5, Figure 9; the paper's 6).
    n_pcs : principal components K of the marker displacements kept (≥ 1; section 3.1; the
        paper's 20). A trained model's settings hold the number actually kept (at most
        3 × the speech markers).
    knot_factor_m : knot spacing m of the least-squares cubic B-spline that smooths the
        synthesized PCs, frames (≥ 1; section 3.6, eq. 9; the paper's 3).
    transition_s : width of the half-Hamming transitions from speech into silence, s (≥ 0;
        section 3.6; the paper's 200 ms).
    w : weighting constant of the context terms of eq. 3, ``w⁻ⁱ`` for the i-th neighbour
        (> 0, no unit; section 3.5; the paper's 10).
    v : dynamic-range constant of the visual phoneme similarity, eq. 2 (> 0, no unit;
        section 3.4; the paper's 10).
    gamma_range : (low, high) of the γ of eq. 6 searched per frame, 1 / LSF-distance units
        (0 < low ≤ high; section 3.5; the paper's [0.2, 2]).
    gamma_step : step of that incremental search (> 0; the paper's 0.1).
    speakers : whose audio makes the codebook's acoustic vectors (section 3.3): ``"all"``
        (every speaker of the corpus: the multi-speaker codebook), ``"av"`` (the audio-visual
        speaker alone) or a tuple of speaker names (a list is taken as a tuple). A trained
        model's settings hold the names used when a list was given.
    """
    context: int = 3
    top_n: int = 6
    n_pcs: int = 20
    knot_factor_m: int = KNOT_FACTOR_M
    transition_s: float = TRANSITION_S
    w: float = W_DEFAULT
    v: float = V_DEFAULT
    gamma_range: tuple[float, float] = GAMMA_RANGE
    gamma_step: float = GAMMA_STEP
    speakers: str | tuple[str, ...] = "all"

    def __post_init__(self) -> None:
        self._set("context", _whole(self.context, "context", 0, MAX_CONTEXT, what="context level C"))
        for name in ("top_n", "n_pcs", "knot_factor_m"):
            self._set(name, _whole(getattr(self, name), name, 1, None))
        self._set("transition_s", _real(self.transition_s, "transition_s", allow_zero=True))
        for name in ("w", "v", "gamma_step"):
            self._set(name, _real(getattr(self, name), name, allow_zero=False))
        self._set("gamma_range", _gamma_range(self.gamma_range))
        self._set("speakers", _speakers(self.speakers))

    def _set(self, name: str, value: object) -> None:
        object.__setattr__(self, name, value)

    @property
    def gammas(self) -> np.ndarray:
        """(G,) the γ values searched (:func:`gamma_grid` of ``gamma_range`` and ``gamma_step``)."""
        return gamma_grid(self.gamma_range, self.gamma_step)

    @property
    def speaker_mode(self) -> str:
        """``"all"``, ``"av"`` or ``"list"`` (a tuple of names)."""
        return self.speakers if isinstance(self.speakers, str) else "list"

    def override(self, **changes: Any) -> CodebookParams:
        """A copy with the fields named in ``changes`` replaced; a None value keeps the field
        as it is (a command-line option left out, a keyword left at None)."""
        return replace(self, **{name: value for name, value in changes.items() if value is not None})

    def to_json(self) -> dict[str, Any]:
        """The JSON object kept as the model file's ``params`` (the keys of :data:`JSON_KEYS`,
        and ``speakers`` when they are a list of names)."""
        out: dict[str, Any] = {"context": self.context, "top_n": self.top_n, "n_pcs": self.n_pcs,
                               "w": self.w, "v": self.v, "gamma_range": list(self.gamma_range),
                               "gamma_step": self.gamma_step, "knot_factor_m": self.knot_factor_m,
                               "transition_s": self.transition_s, "speaker_mode": self.speaker_mode}
        if not isinstance(self.speakers, str):
            out["speakers"] = list(self.speakers)
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any], *, path: str | PathLike | None = None
                  ) -> CodebookParams:
        """The parameters of a model file's ``params`` object (other keys are left alone).

        Raises
        ------
        FacelabError
            A key of :data:`JSON_KEYS` missing, or a value of the wrong type or out of range,
            naming ``path`` and the field (``params.top_n``).
        """
        if not isinstance(data, Mapping):
            raise FacelabError(f"is a JSON {type(data).__name__}; expected an object", path=path,
                               field="params")
        missing = [key for key in JSON_KEYS if key not in data]
        if missing:
            raise FacelabError(f"is missing {', '.join(missing)}", path=path, field="params")
        mode = data["speaker_mode"]
        speakers: str | tuple[str, ...]
        if mode == "list":
            if not isinstance(data["speakers"] if "speakers" in data else None, list):
                raise FacelabError("is missing or not a list; speaker_mode 'list' needs the "
                                   "speaker names", path=path, field="params.speakers")
            speakers = tuple(data["speakers"])
        elif mode in SPEAKER_MODES:
            speakers = mode
        else:
            raise FacelabError(f"is {mode!r}; expected 'all', 'av' or 'list'", path=path,
                               field="params.speaker_mode")
        gamma_range = data["gamma_range"]
        if not isinstance(gamma_range, list):
            raise FacelabError(f"is {gamma_range!r}; expected [low, high]", path=path,
                               field="params.gamma_range")
        values = {f.name: data[f.name] for f in fields(cls) if f.name not in ("gamma_range", "speakers")}
        try:
            return cls(**values, gamma_range=tuple(gamma_range), speakers=speakers)
        except FacelabError as error:
            raise FacelabError(error.message, path=path,
                               field=f"params.{error.field}" if error.field else "params") from None


def _whole(value: object, name: str, low: int, high: int | None, *, what: str | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low \
            or (high is not None and value > high):
        span = f"{low}–{high}" if high is not None else f"≥ {low}"
        raise FacelabError(f"{what or name} is {value!r}; expected a whole number {span}", field=name)
    return int(value)


def _real(value: object, name: str, *, allow_zero: bool) -> float:
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        number = float(value)
        if math.isfinite(number) and (number >= 0 if allow_zero else number > 0):
            return number
    raise FacelabError(f"{name} is {value!r}; expected a finite number "
                       f"{'≥ 0' if allow_zero else '> 0'}", field=name)


def _gamma_range(value: object) -> tuple[float, float]:
    if isinstance(value, (tuple, list)) and len(value) == 2:
        low, high = (_real(v, "gamma_range", allow_zero=False) for v in value)
        if low <= high:
            return low, high
    raise FacelabError(f"gamma_range is {value!r}; expected (low, high) with 0 < low ≤ high",
                       field="gamma_range")


def _speakers(value: object) -> str | tuple[str, ...]:
    if isinstance(value, str):
        if value in SPEAKER_MODES:
            return value
    elif isinstance(value, (tuple, list)) and value and all(isinstance(s, str) and s for s in value):
        return tuple(value)
    raise FacelabError(f"speakers is {value!r}; expected 'all', 'av' or a list of speaker names",
                       field="speakers")
