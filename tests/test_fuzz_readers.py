"""Fuzzing every reader of ``pipeline.formats`` (issue #16): for any byte string a reader returns
data or raises :class:`~pipeline.core.errors.FacelabError` — never another exception, never a
crash, never a hang.

Each reader starts from valid files written by facelab's own writers (``tests.fixtures.formats``)
and reads seeded mutations of one of them: truncated, bytes flipped, inserted, deleted or
duplicated, binary words set to extreme values, numbers in text replaced by huge or odd ones.
The readers run in a child process (:func:`fuzz`), so a segfault or an abort in a native
library (ezc3d, OpenCV, libsndfile) fails the test instead of killing pytest, and a case that
takes longer than :data:`CASE_TIMEOUT_S` counts as a hang.

``FACELAB_FUZZ_EXAMPLES`` sets the number of mutated inputs per reader (default
:data:`DEFAULT_EXAMPLES`, sized for the normal suite; ``make fuzz`` runs 2000 per reader) and
``FACELAB_FUZZ_SEED`` the seed of the mutations (default 16).
Inputs that once crashed a reader are kept under ``tests/data/fuzz_regressions/<reader>/`` and
read on every run. Run this file as a script for a table of outcomes per reader (``--keep``
saves every input that crashed or hung a reader as a regression file)::

    python -m tests.test_fuzz_readers report 2000 [reader ...] [--keep]
"""
from __future__ import annotations

import json
import os
import random
import re
import selectors
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import soundfile
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.core.audio import load_audio
from pipeline.core.errors import FacelabError
from pipeline.formats.calibration import read_calibration, write_calibration
from pipeline.formats.common import check_audio_file
from pipeline.formats.corpus import check_corpus
from pipeline.formats.evaluation import read_evaluation, write_evaluation
from pipeline.formats.fap import read_fap, write_fap
from pipeline.formats.faps import N_FAPS, FapSequence
from pipeline.formats.markers import read_markers, write_markers
from pipeline.formats.recording import (
    RecordingManifest,
    Utterance,
    check_recording,
    read_frames_csv,
    read_manifest,
    read_utterances_csv,
    write_frames_csv,
    write_manifest,
    write_utterances_csv,
)
from pipeline.formats.textgrid import Alignment, Interval, read_textgrid, write_textgrid
from pipeline.formats.trajectories import (
    Quality,
    Trajectories,
    read_c3d,
    read_quality_csv,
    write_c3d,
    write_quality_csv,
)
from pipeline.formats.versioned import (
    read_json_document,
    read_json_with_arrays,
    write_json_document,
    write_json_with_arrays,
)
from tests.fixtures.formats import (
    make_corpus,
    make_recording,
    sample_calibration,
    sample_layout,
    sample_report,
)

#: Mutated inputs per reader in the normal suite (``FACELAB_FUZZ_EXAMPLES`` overrides it).
DEFAULT_EXAMPLES = 40
#: A case that runs longer than this (s) is a hang.
CASE_TIMEOUT_S = 20.0
REGRESSIONS = Path(__file__).parent / "data" / "fuzz_regressions"
_SEED = 16                                      # issue #16; the valid files derive from it
#: The seed the mutations derive from (``FACELAB_FUZZ_SEED`` picks other inputs than the suite's).
MUTATION_SEED = int(os.environ.get("FACELAB_FUZZ_SEED", _SEED))


def n_examples() -> int:
    """Inputs per reader: ``FACELAB_FUZZ_EXAMPLES``, else :data:`DEFAULT_EXAMPLES`."""
    return int(os.environ.get("FACELAB_FUZZ_EXAMPLES", DEFAULT_EXAMPLES))


# --- the readers and the valid files they start from --------------------------------------

@dataclass(frozen=True)
class Reader:
    """A reader under test: ``build(folder)`` writes valid files and returns the ones to mutate
    (relative to ``folder``); ``read(folder)`` reads them back."""
    build: Callable[[Path], list[str]]
    read: Callable[[Path, str], object]         # (folder, the file mutated) -> what it read


def _calibration(folder: Path) -> list[str]:
    write_calibration(sample_calibration(), folder / "calibration.yaml")
    return ["calibration.yaml"]


def _c3d(folder: Path) -> list[str]:
    rng = np.random.default_rng(_SEED)
    positions = rng.normal(0, 30, (12, 4, 3))
    positions[3, 1] = np.nan
    write_c3d(Trajectories(sample_layout().names, positions, 30.0), folder / "take.c3d")
    return ["take.c3d"]


def _quality(folder: Path) -> list[str]:
    rng = np.random.default_rng(_SEED)
    source = np.where(rng.random((6, 4)) < 0.2, "manual", "tracked")
    write_quality_csv(Quality(rng.random((6, 4)), rng.random((6, 4)), source, sample_layout().names),
                      folder / "take.quality.csv")
    return ["take.quality.csv"]


def _markers(folder: Path) -> list[str]:
    write_markers(sample_layout(), folder / "markers.toml")
    return ["markers.toml"]


def _manifest(folder: Path) -> list[str]:
    write_manifest(RecordingManifest(speaker="spk01", fps=30.0, text="Çiğ köfte."), folder)
    return ["recording.toml"]


def _frames(folder: Path) -> list[str]:
    write_frames_csv(folder / "frames.csv", np.arange(8)[:, None] / 30.0 + np.array([0.01, 0.0113]))
    return ["frames.csv"]


def _utterances(folder: Path) -> list[str]:
    write_utterances_csv(folder / "utterances.csv", [Utterance("u001", 0.05, 0.45, "Şoför ığdırlı."),
                                                     Utterance("u002", 0.5, 0.95, "İstanbul'da")])
    return ["utterances.csv"]


def _recording(folder: Path) -> list[str]:
    make_recording(folder / "take", n_frames=3, audio_s=1.0)
    return [f"take/{name}" for name in ("recording.toml", "frames.csv", "utterances.csv")]


def _read_recording(folder: Path, target: str) -> object:
    recording, errors = check_recording(folder / "take")
    if errors:
        raise errors[0]
    return recording


def _corpus(folder: Path) -> list[str]:
    make_corpus(folder / "corpus", n_utterances=2)
    (folder / "corpus" / "train.txt").write_text("u001\n", encoding="utf-8")
    (folder / "corpus" / "test.txt").write_text("u002\n", encoding="utf-8")
    return [f"corpus/{name}" for name in ("corpus.toml", "train.txt", "test.txt", "spk01/u001.txt")]


def _read_corpus(folder: Path, target: str) -> object:
    corpus, errors = check_corpus(folder / "corpus")
    if errors:
        raise errors[0]
    return corpus


def _textgrid(folder: Path) -> list[str]:
    phones = (Interval(0.0, 0.1, "sil"), Interval(0.1, 0.25, "C1"), Interval(0.25, 0.4, "i"),
              Interval(0.4, 0.5, "sil"))
    write_textgrid(Alignment(phones, (Interval(0.1, 0.4, "çi"),), 0.5), folder / "u001.TextGrid")
    return ["u001.TextGrid"]


def _fap(folder: Path) -> list[str]:
    rng = np.random.default_rng(_SEED)
    mask = np.zeros(N_FAPS, dtype=bool)
    mask[[2, 3, 4, 47]] = True
    values = np.where(mask, rng.normal(0, 100, (5, N_FAPS)), 0.0)
    write_fap(FapSequence(fps=25.0, values=values, mask=mask), folder / "u001.fap")
    return ["u001.fap"]


def _json_document(folder: Path) -> list[str]:
    write_json_document(folder / "doc.json", "sweep", {"values": [1.0, 2.5], "name": "ş"})
    return ["doc.json"]


def _json_arrays(folder: Path) -> list[str]:
    rng = np.random.default_rng(_SEED)
    write_json_with_arrays(folder / "model", "model", {"n_pcs": 2},
                           {"mean": rng.normal(size=(3,)), "pcs": rng.normal(size=(2, 3))})
    return ["model.json", "model.npz"]


def _evaluation(folder: Path) -> list[str]:
    write_evaluation(sample_report(), folder / "eval.json")
    return ["eval.json"]


def _audio(folder: Path) -> list[str]:
    rng = np.random.default_rng(_SEED)
    soundfile.write(folder / "pcm16.wav", rng.normal(0, 0.1, 800), 8000, subtype="PCM_16")
    soundfile.write(folder / "float.wav", rng.normal(0, 0.1, 800), 22050, subtype="FLOAT")
    return ["pcm16.wav", "float.wav"]


def _read_audio(folder: Path, target: str) -> object:
    check_audio_file(folder / target)
    return load_audio(folder / target)


READERS: dict[str, Reader] = {
    "calibration": Reader(_calibration, lambda f, _: read_calibration(f / "calibration.yaml")),
    "c3d": Reader(_c3d, lambda f, _: read_c3d(f / "take.c3d")),
    "quality_csv": Reader(_quality, lambda f, _: read_quality_csv(f / "take.quality.csv")),
    "markers": Reader(_markers, lambda f, _: read_markers(f / "markers.toml")),
    "recording_manifest": Reader(_manifest, lambda f, _: read_manifest(f / "recording.toml")),
    "frames_csv": Reader(_frames, lambda f, _: read_frames_csv(f / "frames.csv")),
    "utterances_csv": Reader(_utterances, lambda f, _: read_utterances_csv(f / "utterances.csv")),
    "recording": Reader(_recording, _read_recording),
    "corpus": Reader(_corpus, _read_corpus),
    "textgrid": Reader(_textgrid, lambda f, _: read_textgrid(f / "u001.TextGrid")),
    "fap": Reader(_fap, lambda f, _: read_fap(f / "u001.fap")),
    "json_document": Reader(_json_document, lambda f, _: read_json_document(f / "doc.json", "sweep")),
    "json_arrays": Reader(_json_arrays, lambda f, _: read_json_with_arrays(f / "model", "model")),
    "evaluation": Reader(_evaluation, lambda f, _: read_evaluation(f / "eval.json")),
    "audio": Reader(_audio, _read_audio),
}


# --- mutations ----------------------------------------------------------------------------

_ODD_NUMBERS = ("99999999999999999999", "4294967296", "2147483647", "65535", "-1", "0", "1e999",
                "-1e308", "nan", "1e-320", "18446744073709551615", "3.5", "00")
_ODD_WORDS = (0, 1, 0x7FFF, 0x8000, 0xFFFF, 0x00FF, 0xFF00)


def mutate(data: bytes, rng: random.Random) -> bytes:
    """One to three random edits of ``data``: the inputs of the fuzz tests."""
    out = bytearray(data)
    for _ in range(rng.choice((1, 1, 1, 2, 3))):
        n = len(out)
        op = rng.randrange(8)
        at = rng.randrange(n + 1)
        if op == 0:                                             # truncate
            del out[at:]
        elif op == 1 and n:                                     # flip bytes
            for _ in range(rng.randint(1, 8)):
                out[rng.randrange(n)] ^= 1 << rng.randrange(8) if rng.random() < 0.5 else rng.randrange(256)
        elif op == 2:                                           # insert bytes
            out[at:at] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
        elif op == 3:                                           # delete a span
            del out[at:at + rng.randint(1, 64)]
        elif op == 4 and n:                                     # duplicate a span
            span = out[at:at + rng.randint(1, 256)]
            out[rng.randrange(n + 1):0] = span
        elif op == 5:                                           # a number in text made odd
            numbers = [m.span() for m in re.finditer(rb"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?", bytes(out))]
            if numbers:
                a, b = rng.choice(numbers)
                out[a:b] = rng.choice(_ODD_NUMBERS).encode()
        elif op == 6 and n >= 2:                                # a binary word made extreme
            limit = min(n - 1, 2048) if rng.random() < 0.8 else n - 1
            word = rng.randrange(limit) & ~1
            value = rng.choice(_ODD_WORDS) if rng.random() < 0.7 else rng.randrange(65536)
            out[word:word + 2] = value.to_bytes(2, "little")
        elif op == 7 and n:                                     # a random byte at a random place
            out[rng.randrange(n)] = rng.choice((0, 0x7F, 0x80, 0xFF, ord("-"), ord(".")))
    return bytes(out)


def case_input(name: str, index: int, originals: dict[str, bytes]) -> tuple[str, bytes]:
    """The target file and the mutated bytes of case ``index`` of reader ``name`` (deterministic)."""
    rng = random.Random(f"{name}/{MUTATION_SEED}/{index}")
    target = rng.choice(sorted(originals))
    return target, mutate(originals[target], rng)


# --- the child process that reads -----------------------------------------------------------

def _run_case(reader: Reader, folder: Path, target: str, data: bytes, originals: dict[str, bytes]) -> str:
    """Write ``data`` to ``target``, read, restore; the outcome: ``ok``, ``facelab`` or ``exc …``."""
    (folder / target).write_bytes(data)
    try:
        reader.read(folder, target)
        outcome = "ok"
    except FacelabError:
        outcome = "facelab"
    except BaseException as exc:  # noqa: BLE001 - what a fuzz test is for
        where = traceback.extract_tb(exc.__traceback__)[-1]
        outcome = f"exc {type(exc).__name__}: {str(exc)[:120]!r} at {Path(where.filename).name}:{where.lineno}"
    finally:
        (folder / target).write_bytes(originals[target])
    return outcome


def _prepare(name: str, folder: Path) -> tuple[list[str], dict[str, bytes]]:
    """Build reader ``name``'s valid files in ``folder`` (kept under ``.originals``), or restore
    them after a child that died; return the targets and their valid bytes."""
    built, kept = folder / ".built.json", folder / ".originals"
    if not built.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        targets = READERS[name].build(folder)
        kept.mkdir()
        for target in targets:
            shutil.copyfile(folder / target, kept / target.replace("/", "_"))
        built.write_text(json.dumps(targets))
    targets = json.loads(built.read_text())
    originals = {t: (kept / t.replace("/", "_")).read_bytes() for t in targets}
    for target, data in originals.items():
        (folder / target).write_bytes(data)
    return targets, originals


def _worker(spec_path: str, start: int) -> None:
    """Child: read the cases of the spec from position ``start`` on, printing
    ``begin <position> <file>`` before and ``done <position> <outcome>`` after each (flushed)."""
    spec = json.loads(Path(spec_path).read_text())
    root = Path(spec["folder"])
    prepared: dict[str, tuple[list[str], dict[str, bytes]]] = {}
    for position in range(start, len(spec["cases"])):
        name, key = spec["cases"][position]
        if name not in prepared:
            prepared[name] = _prepare(name, root / name)
        targets, originals = prepared[name]
        if key.isdigit():
            target, data = case_input(name, int(key), originals)
        else:                                   # a kept regression file
            target = next((t for t in targets if key.endswith(_regression_suffix(t))), targets[0])
            data = Path(key).read_bytes()
        print(f"begin {position} {name}/{target}", flush=True)
        print(f"done {position} {_run_case(READERS[name], root / name, target, data, originals)}", flush=True)


def _regression_suffix(target: str) -> str:
    """Regression files keep the name of the file they replace, after a ``__`` prefix."""
    return "__" + target.replace("/", "_")


@dataclass
class Result:
    """Outcomes of one reader's cases (``ok``, ``facelab``, ``exc``, ``crash``, ``hang``: counts)
    and each failure by case: what happened, and for a crash or hang the file and its bytes."""
    outcomes: Counter = field(default_factory=Counter)
    failures: dict[str, str] = field(default_factory=dict)
    inputs: dict[str, tuple[str, bytes]] = field(default_factory=dict)


def fuzz(cases: list[tuple[str, str]], *, case_timeout_s: float = CASE_TIMEOUT_S) -> dict[str, Result]:
    """Read ``cases`` — (reader, case number or regression file) — in child processes.

    One child reads them in turn. A child that dies (a signal, or an exit in the middle of a
    case) or spends longer than ``case_timeout_s`` on one case is recorded as a ``crash`` /
    ``hang`` of that case, with the bytes it was reading, and a new child goes on with the next.
    """
    results = {name: Result() for name, _ in cases}
    root = Path(tempfile.mkdtemp(prefix="facelab-fuzz-"))
    spec = root / "spec.json"
    spec.write_text(json.dumps({"folder": str(root), "cases": cases}))
    start = 0
    try:
        while start < len(cases):
            args = [sys.executable, "-m", "tests.test_fuzz_readers", "worker", str(spec), str(start)]
            kind, position, target = _supervise(args, case_timeout_s, cases, results)
            if position is None:
                break
            name, key = cases[int(position)]
            results[name].outcomes[kind.split(" ", 1)[0]] += 1
            results[name].failures[key] = kind
            data = (root / target).read_bytes() if (root / target).is_file() else b""
            results[name].inputs[key] = (target.split("/", 1)[1], data)
            start = int(position) + 1
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return results


def _supervise(args: list[str], timeout_s: float, cases: list[tuple[str, str]],
               results: dict[str, Result]) -> tuple[str, str | None, str]:
    """Run one child until it ends, counting the outcomes of ``cases`` into ``results``.

    Returns ``(kind, position, file)``: ``kind`` is ``"crash (…)"`` or ``"hang"`` for the case
    the child was in when it died or hung; ``("", None, "")`` when it finished them all.
    """
    with subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          cwd=Path(__file__).parent.parent) as child:
        assert child.stdout is not None and child.stderr is not None
        position, target, hung = _follow(child, timeout_s, cases, results)
        if hung:
            child.kill()
            child.wait()
            return "hang", position, target
        stderr = child.stderr.read().decode("utf-8", "replace").strip()
        child.wait()
    if position is None and child.returncode == 0:
        return "", None, ""
    code = child.returncode
    reason = f"signal {signal.Signals(-code).name}" if code < 0 else f"exit {code}"
    if position is None:
        raise RuntimeError(f"fuzz worker failed outside a case ({reason}): {stderr[-500:]}")
    return f"crash ({reason}) {stderr[-160:]!r}", position, target


def _follow(child: subprocess.Popen, timeout_s: float, cases: list[tuple[str, str]],
            results: dict[str, Result]) -> tuple[str | None, str, bool]:
    """Read a child's ``begin``/``done`` lines until it closes its output or a case outlasts
    ``timeout_s``; return the unfinished case's position (None if none), its file, and whether
    it hung."""
    assert child.stdout is not None
    position: str | None = None
    target = ""
    deadline = time.monotonic() + timeout_s + 120.0            # the first case also waits for imports
    buffer = b""
    with selectors.DefaultSelector() as selector:
        selector.register(child.stdout, selectors.EVENT_READ)
        while True:
            if not selector.select(timeout=max(0.0, deadline - time.monotonic())):
                return position, target, True
            chunk = os.read(child.stdout.fileno(), 65536)
            if not chunk:
                return position, target, False
            *lines, buffer = (buffer + chunk).split(b"\n")
            for raw in lines:
                words = raw.decode("utf-8", "replace").split(" ", 2)
                if words[0] == "begin":
                    position, target = words[1], words[2]
                    deadline = time.monotonic() + timeout_s
                elif words[0] == "done":
                    name, key = cases[int(words[1])]
                    kind = words[2].split(" ", 1)[0]
                    results[name].outcomes[kind] += 1
                    if kind == "exc":
                        results[name].failures[key] = words[2]
                    position = None


def regression_files(name: str) -> tuple[Path, ...]:
    """The kept inputs that once made reader ``name`` fail."""
    folder = REGRESSIONS / name
    return tuple(sorted(p for p in folder.iterdir() if p.is_file())) if folder.is_dir() else ()


def keep_regression(name: str, case: str, kind: str, target: str, data: bytes) -> Path:
    """Save a failing input as ``tests/data/fuzz_regressions/<reader>/case<n>-<kind>__<target>``."""
    folder = REGRESSIONS / name
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"case{case}-{kind}{_regression_suffix(target)}"
    path.write_bytes(data)
    return path


def _describe(result: Result) -> str:
    return "; ".join(f"case {k}: {v}" for k, v in sorted(result.failures.items())[:8])


# --- the tests ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def fuzzed() -> dict[str, Result]:
    """Every reader's :func:`n_examples` mutated inputs and kept regression files, read by one
    child process (and one more after each crash or hang)."""
    cases = [(name, str(i)) for name in sorted(READERS) for i in range(n_examples())]
    cases += [(name, str(path)) for name in sorted(READERS) for path in regression_files(name)]
    return fuzz(cases)


@pytest.mark.parametrize("name", sorted(READERS))
def test_the_files_fuzzing_starts_from_are_valid(tmp_path, name):
    """Mutations of a file its reader refuses anyway would test nothing."""
    reader = READERS[name]
    for target in reader.build(tmp_path):
        assert reader.read(tmp_path, target) is not None


@pytest.mark.parametrize("name", sorted(READERS))
def test_mutated_files_and_kept_crashing_inputs_raise_only_facelab_errors(fuzzed, name):
    result, expected = fuzzed[name], n_examples() + len(regression_files(name))
    assert sum(result.outcomes.values()) == expected
    assert not result.failures, f"{name}: {len(result.failures)} of {expected} inputs failed " \
                                f"otherwise than with FacelabError: {_describe(result)}"


def test_kept_inputs_are_named_for_their_reader_and_file(tmp_path):
    """Each kept input lies in its reader's folder and names the file it replaces."""
    assert {p.name for p in REGRESSIONS.iterdir()} <= set(READERS)
    kept = {name: regression_files(name) for name in READERS if regression_files(name)}
    assert "c3d" in kept, "the C3D files that crashed ezc3d before issue #16 are kept"
    for name, files in kept.items():
        targets = READERS[name].build(tmp_path / name)
        for path in files:
            assert any(path.name.endswith(_regression_suffix(t)) for t in targets), path
            assert path.stat().st_size < 64 * 1024, f"{path} is not a small file"


def test_a_kept_c3d_still_crashes_ezc3d_itself():
    """The kept inputs matter: handed to ezc3d directly (no pre-parser), this one kills the process."""
    crashing = [p for p in regression_files("c3d") if "-crash__" in p.name]
    assert crashing
    child = subprocess.run([sys.executable, "-c", "import sys, ezc3d; ezc3d.c3d(sys.argv[1])", str(crashing[0])],
                           capture_output=True, timeout=120)
    assert child.returncode < 0, f"ezc3d read {crashing[0].name} without dying (exit {child.returncode})"
    assert read_c3d_refuses(crashing[0])


def read_c3d_refuses(path: Path) -> bool:
    """True when :func:`read_c3d` refuses ``path`` with a FacelabError (pre-parser, in process)."""
    try:
        read_c3d(path)
    except FacelabError:
        return True
    return False


def test_the_harness_sees_a_crash_a_hang_and_a_stray_exception():
    """The supervisor itself can fail: a reader that segfaults, loops or raises is caught."""
    script = ("import os, signal, sys, time\n"
              "print('begin 0 x', flush=True); print('done 0 facelab', flush=True)\n"
              "print('begin 1 x', flush=True); print('done 1 exc ValueError', flush=True)\n"
              "print('begin 2 x', flush=True)\n"
              "time.sleep(30) if sys.argv[1] == 'hang' else os.kill(os.getpid(), signal.SIGSEGV)\n")
    cases = [("r", "10"), ("r", "11"), ("r", "12")]
    for mode, expected in (("crash", "crash (signal SIGSEGV)"), ("hang", "hang")):
        results = {"r": Result()}
        kind, position, target = _supervise([sys.executable, "-c", script, mode], 2.0, cases, results)
        assert (position, target) == ("2", "x") and kind.startswith(expected)
        assert results["r"].outcomes == Counter({"facelab": 1, "exc": 1}) and "11" in results["r"].failures


def test_mutations_change_the_input_and_are_reproducible():
    data = bytes(range(256)) * 4 + b"rows: 3\ncols: 3\n"
    inputs = [case_input("x", i, {"f": data})[1] for i in range(200)]
    assert inputs == [case_input("x", i, {"f": data})[1] for i in range(200)]
    assert sum(d != data for d in inputs) > 180
    assert any(len(d) < len(data) for d in inputs) and any(len(d) > len(data) for d in inputs)


_TEXT_READERS: dict[str, tuple[str, Callable[[Path], object]]] = {
    "fap": ("x.fap", read_fap),
    "frames_csv": ("frames.csv", read_frames_csv),
    "utterances_csv": ("utterances.csv", read_utterances_csv),
    "quality_csv": ("q.quality.csv", read_quality_csv),
    "recording_manifest": ("recording.toml", read_manifest),
    "markers": ("markers.toml", read_markers),
    "evaluation": ("eval.json", read_evaluation),
    "textgrid": ("x.TextGrid", read_textgrid),
    "calibration": ("calibration.yaml", read_calibration),
}


@settings(max_examples=max(10, n_examples() // 4), deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(reader=st.sampled_from(sorted(_TEXT_READERS)),
       text=st.text(alphabet=st.sampled_from(list("0123456789.-e: ,\n[]{}\"'#=%!_abcfrowsdtx")), max_size=200))
def test_arbitrary_text_raises_only_facelab_errors(tmp_path, reader, text):
    """Any short text in these readers' own alphabet: data or a FacelabError (in process: these
    readers are pure Python, or check the text before a native library sees it)."""
    name, read = _TEXT_READERS[reader]
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    try:
        read(path)
    except FacelabError:
        pass


# --- the script: a table of outcomes, and the worker --------------------------------------

def _report(count: int, names: list[str], keep: bool) -> None:
    """Print a table of outcomes per reader for ``count`` inputs each; with ``keep``, save every
    input that crashed or hung a reader as a regression file."""
    names = names or sorted(READERS)
    began = time.monotonic()
    results = fuzz([(name, str(i)) for name in names for i in range(count)])
    for name in names:
        result = results[name]
        print(f"{name:20s} inputs {sum(result.outcomes.values()):5d}  ok {result.outcomes['ok']:5d}  "
              f"FacelabError {result.outcomes['facelab']:5d}  other exceptions {result.outcomes['exc']:4d}  "
              f"crashes {result.outcomes['crash']:4d}  hangs {result.outcomes['hang']:4d}")
        for key, what in sorted(result.failures.items(), key=lambda kv: int(kv[0])):
            print(f"    case {key}: {what[:200]}")
            if keep and not what.startswith("exc"):
                print(f"    kept {keep_regression(name, key, what.split()[0], *result.inputs[key])}")
    print(f"({time.monotonic() - began:.0f} s)")


if __name__ == "__main__":
    if sys.argv[1] == "worker":
        _worker(sys.argv[2], int(sys.argv[3]))
    elif sys.argv[1] == "report":
        _report(int(sys.argv[2]), [a for a in sys.argv[3:] if a != "--keep"], "--keep" in sys.argv)
