"""``facelab synthesize``: a model + speech (+ its alignment or text, or ``--no-transcript``:
recognised phones) → OUT.c3d and OUT.pcs.csv (and OUT.recognised.TextGrid without a transcript)."""
from __future__ import annotations

import argparse
from pathlib import Path

from app.commands import add_knots_option, progress_bar
from app.commands.live import load_aligner, load_or_train_bigram


def _alignment(args: argparse.Namespace, audio):
    """The utterance's phone alignment: --textgrid, or align --text (or the .txt beside it)."""
    from pipeline.core.errors import FacelabError  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.formats.textgrid import (
        read_textgrid,  # deferred: CLI start-up, facelab --help loads no stage
    )

    textgrid = args.textgrid
    if textgrid is None and args.text is None and args.audio.with_suffix(".TextGrid").is_file():
        textgrid = args.audio.with_suffix(".TextGrid")
    if textgrid is not None:
        return read_textgrid(textgrid)
    text = args.text
    if text is None and args.audio.with_suffix(".txt").is_file():
        text = args.audio.with_suffix(".txt").read_text(encoding="utf-8").strip()
    if not text:
        raise FacelabError("has neither a phone alignment (--textgrid, or a .TextGrid beside it) "
                           "nor a transcript (--text, or a .txt beside it); add --no-transcript to "
                           "synthesize from phones recognised in the audio", path=args.audio)
    from pipeline.speech.alignment import (
        align_utterance,  # deferred: CLI start-up, facelab --help loads no stage
    )
    from pipeline.speech.hmm import load_hmm  # deferred: CLI start-up, facelab --help loads no stage

    aligner = args.aligner or Path(args.model).parent / "aligner"
    if not aligner.with_suffix(".json").is_file():
        raise FacelabError("no aligner to align the text with: give --aligner (the demo saves one "
                           "at STUDY/results/model/aligner)", path=aligner.with_suffix(".json"))
    return align_utterance(audio, load_hmm(aligner), transcript=text)


def _write_fap(args: argparse.Namespace, model, result) -> None:
    """--fap: the synthesized positions as MPEG-4 FAPs (FAPU of the model's neutral face)."""
    from pipeline.formats.fap import write_fap  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.formats.markers import read_markers  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.mpeg4.fap_encoder import (  # deferred: CLI start-up, facelab --help loads no stage
        encode_faps,
        trajectories_from_synthesis,
    )
    from resources import resource_path  # deferred: CLI start-up, facelab --help loads no stage

    layout = read_markers(args.markers or resource_path("markers.toml"))
    seq = encode_faps(trajectories_from_synthesis(result, model), model.neutral_mm, layout,
                      fps=args.fap_fps)
    print(f"written {write_fap(seq, args.fap)}: {seq.n_frames} frames, {seq.mask.sum()} FAPs")


def _transcript_free(args: argparse.Namespace, model, audio, out: Path):
    """--no-transcript: phones recognised by the aligner's HMMs (phone loop, optional bigram)."""
    from pipeline.formats.textgrid import (
        write_textgrid,  # deferred: CLI start-up, facelab --help loads no stage
    )
    from pipeline.live.streaming import (
        synthesize_transcript_free,  # deferred: CLI start-up, facelab --help loads no stage
    )

    hmm = load_aligner(args.aligner, args.model)
    bigram = load_or_train_bigram(args.bigram, args.model, hmm)
    with progress_bar("recognising") as progress:
        result = synthesize_transcript_free(model, hmm, audio, bigram=bigram, top_n=args.top,
                                            context=args.context, knot_factor_m=args.knots,
                                            progress=progress)
    grid = out.with_name(out.name + ".recognised.TextGrid")
    write_textgrid(result.alignment, grid)
    n = sum(iv.label not in ("sil", "sp") for iv in result.alignment.phones)
    print(f"recognised {n} phones without a transcript ({'with' if bigram else 'no'} phone "
          f"bigram): written {grid}")
    return result


def run(args: argparse.Namespace) -> int:
    import numpy as np  # deferred: CLI start-up, facelab --help loads no stage

    from pipeline.codebook.model import load_model  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.codebook.synthesis import (
        synthesize_utterance,  # deferred: CLI start-up, facelab --help loads no stage
    )
    from pipeline.core.atomic import (
        write_text_atomic,  # deferred: CLI start-up, facelab --help loads no stage
    )
    from pipeline.core.audio import load_audio  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.formats.trajectories import (  # deferred: CLI start-up, facelab --help loads no stage
        Trajectories,
        write_c3d,
    )

    model = load_model(args.model)
    audio = load_audio(args.audio)
    out = Path(args.out)
    if out.suffix == ".c3d":
        out = out.with_suffix("")
    if args.no_transcript:
        result = _transcript_free(args, model, audio, out)
    else:
        alignment = _alignment(args, audio)
        params = model.settings.override(top_n=args.top, context=args.context,
                                         knot_factor_m=args.knots)
        result = synthesize_utterance(model, audio, alignment, params=params)
    c3d = out.with_name(out.name + ".c3d")
    csv = out.with_name(out.name + ".pcs.csv")
    write_c3d(Trajectories(model.layout_names, result.positions_mm, model.fps), c3d)
    k = result.pcs_raw.shape[1]
    header = ["t_s"] + [f"raw_pc{i + 1}" for i in range(k)] + [f"smoothed_pc{i + 1}" for i in range(k)]
    rows = np.column_stack([result.times_s, result.pcs_raw, result.pcs_smoothed])
    write_text_atomic(csv, ",".join(header) + "\n" + "".join(
        ",".join(f"{v:.6g}" for v in row) + "\n" for row in rows))
    if args.fap is not None:
        _write_fap(args, model, result)
    speech = result.speech.mean() * 100
    print(f"synthesized {result.times_s.shape[0]} frames ({audio.duration_s:.2f} s, {speech:.0f} % "
          f"speech) with {model.codebook.n_entries} codebook entries")
    print(f"written {c3d} and {csv}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("synthesize", help="synthesize face-point trajectories from speech",
                       description="Context-phone codebook synthesis (eq. 3–8) with B-spline "
                                   "smoothing: writes OUT.c3d (head-frame marker positions, every "
                                   "marker of the layout) and OUT.pcs.csv (raw and smoothed PCs).")
    p.add_argument("model", type=Path, metavar="MODEL", help="model from `facelab train`")
    p.add_argument("audio", type=Path, metavar="AUDIO.wav", help="the speech")
    source = p.add_mutually_exclusive_group()
    source.add_argument("--textgrid", type=Path, metavar="T", help="its phone alignment")
    source.add_argument("--text", metavar="TEXT", help="its transcript (aligned first)")
    source.add_argument("--no-transcript", action="store_true",
                        help="no transcript: recognise the phones in the audio with the aligner's "
                             "HMMs (writes OUT.recognised.TextGrid)")
    p.add_argument("--aligner", type=Path, metavar="PATH",
                   help="HMM aligner for --text / --no-transcript (default: 'aligner' beside MODEL)")
    p.add_argument("--bigram", type=Path, default=None, metavar="B",
                   help="with --no-transcript: phone bigram .json, or a corpus to count one from "
                        "(default: phone_bigram.json beside MODEL if it exists)")
    p.add_argument("--out", type=Path, required=True, metavar="OUT", help="output stem")
    p.add_argument("--top", type=int, default=None, help="top N (default: the model's)")
    p.add_argument("--context", type=int, default=None, help="context level (default: the model's)")
    add_knots_option(p)
    p.add_argument("--fap", type=Path, default=None, metavar="X.fap",
                   help="also write the MPEG-4 FAPs of the result")
    p.add_argument("--fap-fps", type=int, default=25, help="frame rate of --fap, Hz (default 25)")
    p.add_argument("--markers", type=Path, default=None, metavar="markers.toml",
                   help="layout with the markers' feature points for --fap (default: shipped)")
    p.set_defaults(func=run)
