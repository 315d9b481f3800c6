"""Tests of pipeline.speech.textgrid_import: Praat / MFA TextGrids → tr29 alignments.

References: praatio (an independent TextGrid reader and writer) for the long and short formats,
the shipped mapping file for MFA labels, and facelab's own TextGrid reader for what is written.
"""
from __future__ import annotations

import pytest
from praatio import textgrid as praat_textgrid
from praatio.data_classes.interval_tier import IntervalTier

from app.cli import main as cli_main
from pipeline.core.errors import CancelledError, FacelabError
from pipeline.formats.phoneset import TR29_LABELS, TR29_PHONES
from pipeline.formats.textgrid import read_textgrid, write_textgrid
from pipeline.speech.textgrid_import import (
    DEFAULT_MAPPING,
    import_textgrid,
    import_textgrids,
    load_mapping,
    read_praat_textgrid,
)

#: (start, end, label) of a tr29 "phones" tier: "sil ç a y sp d a ğ sil".
TR29_PHONES_TIER = [(0.0, 0.21, "sil"), (0.21, 0.3, "C1"), (0.3, 0.45, "a"), (0.45, 0.52, "y"),
                    (0.52, 0.6, "sp"), (0.6, 0.68, "d"), (0.68, 0.83, "a"), (0.83, 0.9, "G1"),
                    (0.9, 1.25, "sil")]
WORDS_TIER = [(0.0, 0.21, ""), (0.21, 0.52, "çay"), (0.52, 0.6, ""), (0.6, 0.9, "dağ"),
              (0.9, 1.25, "")]


def praat_long(xmax: float, tiers: dict[str, list]) -> str:
    """A TextGrid in Praat's long text format, as Praat writes it (quotes doubled)."""
    def q(s):
        return '"' + s.replace('"', '""') + '"'
    lines = ['File type = "ooTextFile"', 'Object class = "TextGrid"', "", "xmin = 0 ",
             f"xmax = {xmax} ", "tiers? <exists> ", f"size = {len(tiers)} ", "item []: "]
    for k, (name, entries) in enumerate(tiers.items(), start=1):
        lines += [f"    item [{k}]:", '        class = "IntervalTier" ', f"        name = {q(name)} ",
                  "        xmin = 0 ", f"        xmax = {xmax} ",
                  f"        intervals: size = {len(entries)} "]
        for i, (a, b, label) in enumerate(entries, start=1):
            lines += [f"        intervals [{i}]:", f"            xmin = {a} ",
                      f"            xmax = {b} ", f"            text = {q(label)} "]
    return "\n".join(lines) + "\n"


def praatio_save(path, xmax, tiers, fmt):
    tg = praat_textgrid.Textgrid(minTimestamp=0.0, maxTimestamp=xmax)
    for name, entries in tiers.items():
        tg.addTier(IntervalTier(name, [e for e in entries if e[2]], 0.0, xmax))
    tg.save(str(path), format=fmt, includeBlankSpaces=True)


def as_triples(alignment):
    return [(iv.start_s, iv.end_s, iv.label) for iv in alignment.phones]


def assert_same_intervals(got, expected):
    assert [g[2] for g in got] == [e[2] for e in expected]
    for g, e in zip(got, expected):
        assert g[0] == pytest.approx(e[0], abs=1e-9) and g[1] == pytest.approx(e[1], abs=1e-9)


# --- Praat formats -----------------------------------------------------------------------

def test_praat_long_format_matches_praatio(tmp_path):
    path = tmp_path / "long.TextGrid"
    path.write_text(praat_long(1.25, {"phones": TR29_PHONES_TIER, "words": WORDS_TIER}),
                    encoding="utf-8")
    alignment = import_textgrid(path)
    reference = praat_textgrid.openTextgrid(str(path), includeEmptyIntervals=True)
    assert_same_intervals(as_triples(alignment),
                          [(e.start, e.end, e.label) for e in reference.getTier("phones").entries])
    assert [w.label for w in alignment.words] == ["çay", "dağ"]
    assert alignment.duration_s == pytest.approx(1.25)


def test_praat_short_format_written_by_praatio(tmp_path):
    path = tmp_path / "short.TextGrid"
    praatio_save(path, 1.25, {"phones": TR29_PHONES_TIER, "words": WORDS_TIER}, "short_textgrid")
    assert "xmin" not in path.read_text(encoding="utf-8")          # no keys: the short format
    alignment = import_textgrid(path)
    assert_same_intervals(as_triples(alignment), TR29_PHONES_TIER)
    assert [(w.start_s, w.end_s, w.label) for w in alignment.words] == \
        [e for e in WORDS_TIER if e[2]]


@pytest.mark.parametrize("encoding, bom", [("utf-16-be", b"\xfe\xff"), ("utf-16-le", b"\xff\xfe"),
                                           ("utf-16-le", b""), ("utf-8", b"\xef\xbb\xbf")])
def test_utf16_and_bom_files(tmp_path, encoding, bom):
    path = tmp_path / "u16.TextGrid"
    text = praat_long(1.25, {"words": WORDS_TIER, "phones": TR29_PHONES_TIER})
    path.write_bytes(bom + text.encode(encoding))
    alignment = import_textgrid(path)
    assert_same_intervals(as_triples(alignment), TR29_PHONES_TIER)
    assert [w.label for w in alignment.words] == ["çay", "dağ"]


def test_quotes_in_labels_and_written_file_reads_back(tmp_path):
    words = [(0.0, 0.6, 'o "dedi"'), (0.6, 1.25, "x")]
    path = tmp_path / "q.TextGrid"
    path.write_text(praat_long(1.25, {"phones": TR29_PHONES_TIER, "words": words}),
                    encoding="utf-8")
    xmin, xmax, tiers = read_praat_textgrid(path)
    assert (xmin, xmax) == (0.0, 1.25) and tiers["words"][1][0][2] == 'o "dedi"'


# --- MFA output --------------------------------------------------------------------------

MFA_PHONES = [(0.31, 0.4, "t͡ʃ"), (0.4, 0.55, "a"), (0.55, 0.6, "j"),         # çay
              (0.7, 0.78, "d̪"), (0.78, 0.98, "aː"),                            # dağ
              (0.98, 1.05, ""), (1.05, 1.1, "h"), (1.1, 1.26, "a"), (1.26, 1.4, "t̪ː"),
              (1.4, 1.5, "a")]                                                  # hatta
MFA_WORDS = [(0.31, 0.6, "çay"), (0.7, 0.98, "dağ"), (1.05, 1.5, "hatta")]


def write_mfa(path, phones=MFA_PHONES, speaker="spk01", xmax=1.8):
    """An MFA-style TextGrid: '<speaker> - words/phones' tiers, silences left out (gaps)."""
    path.write_text(praat_long(xmax, {f"{speaker} - words": MFA_WORDS,
                                      f"{speaker} - phones": phones}), encoding="utf-8")


def test_mfa_ipa_labels_with_empty_silences(tmp_path):
    path = tmp_path / "mfa.TextGrid"
    write_mfa(path)
    alignment = import_textgrid(path)
    labels = [iv.label for iv in alignment.phones]
    assert labels == ["sil", "C1", "a", "y", "sp", "d", "a", "G1", "sp", "h", "a", "t", "t", "a",
                      "sil"]
    mapping = load_mapping(DEFAULT_MAPPING)
    assert mapping["tʃ"] == ("C1",) and mapping["aː"] == ("a", "G1")
    starts = [iv.start_s for iv in alignment.phones]
    assert starts[1] == pytest.approx(0.31) and starts[-1] == pytest.approx(1.5)
    geminate = [iv for iv in alignment.phones if iv.label == "t"]
    assert geminate[0].end_s - geminate[0].start_s == pytest.approx(0.07)   # split evenly
    assert [w.label for w in alignment.words] == ["çay", "dağ", "hatta"]
    out = tmp_path / "out.TextGrid"
    write_textgrid(alignment, out)
    again = read_textgrid(out)
    assert_same_intervals(as_triples(again), as_triples(alignment))


def test_adjacent_silences_merge_and_explicit_sil_kept(tmp_path):
    phones = [(0.0, 0.1, ""), (0.1, 0.3, "sil"), (0.3, 0.4, "a"), (0.4, 0.5, "sp"),
              (0.5, 0.6, ""), (0.6, 0.7, "e"), (0.7, 0.9, "sil"), (0.9, 1.0, "sp"), (1.0, 1.1, "o")]
    path = tmp_path / "m.TextGrid"
    path.write_text(praat_long(1.2, {"phones": phones}), encoding="utf-8")
    alignment = import_textgrid(path)
    assert_same_intervals(as_triples(alignment),
                          [(0.0, 0.3, "sil"), (0.3, 0.4, "a"), (0.4, 0.6, "sp"), (0.6, 0.7, "e"),
                           (0.7, 1.0, "sil"), (1.0, 1.1, "o"), (1.1, 1.2, "sil")])
    assert alignment.words is None


def test_unmapped_labels_are_refused_with_their_times(tmp_path):
    path = tmp_path / "spn.TextGrid"
    write_mfa(path, phones=MFA_PHONES[:3] + [(0.7, 0.98, "spn"), (1.05, 1.1, "q")])
    with pytest.raises(FacelabError) as info:
        import_textgrid(path)
    message = str(info.value)
    assert "'spn' at 0.700–0.980 s" in message and "'q' at 1.050–1.100 s" in message
    assert str(path) in message and "spk01 - phones" in message


def test_custom_mapping_and_tier_choice(tmp_path):
    path = tmp_path / "two.TextGrid"
    path.write_text(praat_long(1.0, {"A - phones": [(0.2, 0.5, "AA"), (0.5, 0.8, "K")],
                                     "B - phones": [(0.1, 0.9, "AA")]}), encoding="utf-8")
    with pytest.raises(FacelabError, match="several phone tiers"):
        import_textgrid(path)
    mapping = tmp_path / "map.tsv"
    mapping.write_text("# arpabet-ish\nAA\ta\nK\tk\n", encoding="utf-8")
    alignment = import_textgrid(path, mapping=mapping, phones_tier="A - phones")
    assert [iv.label for iv in alignment.phones] == ["sil", "a", "k", "sil"]
    with pytest.raises(FacelabError, match="has no tier 'C'"):
        import_textgrid(path, mapping=mapping, phones_tier="C")


def test_bad_mapping_file_names_line_and_label(tmp_path):
    mapping = tmp_path / "map.tsv"
    mapping.write_text("a\ta\nʃ\tsh\n", encoding="utf-8")
    with pytest.raises(FacelabError) as info:
        load_mapping(mapping)
    assert "line 2" in str(info.value) and "'sh'" in str(info.value)


def test_shipped_mapping_targets_are_tr29_and_cover_every_phone():
    mapping = load_mapping(DEFAULT_MAPPING)
    targets = {t for labels in mapping.values() for t in labels}
    assert targets <= set(TR29_LABELS)
    assert set(TR29_PHONES) <= targets
    assert "spn" not in mapping


@pytest.mark.parametrize("content", ["", "hello", 'File type = "ooTextFile"\nObject class = '
                                     '"TextGrid"\nxmin = 0\nxmax = 1\ntiers? <exists>\nsize = 1\n'])
def test_malformed_files_are_refused(tmp_path, content):
    path = tmp_path / "bad.TextGrid"
    path.write_text(content, encoding="utf-8")
    with pytest.raises(FacelabError, match="Praat TextGrid"):
        import_textgrid(path)


# --- folders and the command line --------------------------------------------------------

def make_tree(root):
    (root / "spk01").mkdir(parents=True)
    (root / "spk02").mkdir()
    write_mfa(root / "spk01" / "u001.TextGrid")
    praatio_save(root / "spk02" / "u001.TextGrid", 1.25, {"phones": TR29_PHONES_TIER},
                 "short_textgrid")
    write_mfa(root / "spk02" / "u002.TextGrid", phones=[(0.2, 0.4, "spn")])
    (root / "spk02" / "u003.TextGrid").write_text("not a textgrid", encoding="utf-8")


def test_import_tree_mirrors_paths_and_lists_bad_files(tmp_path):
    src, out = tmp_path / "src", tmp_path / "out"
    make_tree(src)
    seen = []
    summary = import_textgrids(src, out, progress=lambda f, m: seen.append(f))
    assert sorted(p.relative_to(out).as_posix() for p in summary.written) == \
        ["spk01/u001.TextGrid", "spk02/u001.TextGrid"]
    assert [p.name for p, _ in summary.failed] == ["u002.TextGrid", "u003.TextGrid"]
    assert "spn" in summary.failed[0][1]
    assert seen[-1] == 1.0 and len(seen) == 4
    assert_same_intervals(as_triples(read_textgrid(out / "spk02" / "u001.TextGrid")),
                          TR29_PHONES_TIER)
    with pytest.raises(CancelledError):
        import_textgrids(src, tmp_path / "out2", cancel=lambda: True)
    with pytest.raises(FacelabError, match="source folder"):
        import_textgrids(src, src)


def test_cli_import_textgrid(tmp_path, capsys):
    src, out = tmp_path / "src", tmp_path / "out"
    make_tree(src)
    assert cli_main(["import-textgrid", str(src), "--out", str(out)]) == 1
    captured = capsys.readouterr()
    assert "2 TextGrid(s) written" in captured.out and "u003.TextGrid" in captured.err
    (src / "spk02" / "u002.TextGrid").unlink()
    (src / "spk02" / "u003.TextGrid").unlink()
    assert cli_main(["import-textgrid", str(src), "--out", str(out), "--tier", "phones"]) == 1
    assert cli_main(["import-textgrid", str(src / "spk01"), "--out", str(out / "a")]) == 0
