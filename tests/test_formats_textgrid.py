"""Praat TextGrids (FORMATS.md §5, §7): round trip checked with praatio, refusals."""
from __future__ import annotations

import pytest
from praatio import textgrid as praat
from praatio.data_classes.interval_tier import IntervalTier

from pipeline.core.errors import FacelabError
from pipeline.formats.phoneset import TR29_LABELS
from pipeline.formats.textgrid import Alignment, Interval, read_textgrid, write_textgrid


def _alignment() -> Alignment:
    phones = (Interval(0.0, 0.25, "sil"), Interval(0.25, 0.31, "C1"), Interval(0.31, 0.4, "i"),
              Interval(0.4, 0.52, "G1"), Interval(0.52, 0.6, "sp"), Interval(0.6, 0.7, "O1"),
              Interval(0.7, 0.78, "S1"), Interval(0.78, 1.2, "sil"))
    words = (Interval(0.25, 0.52, "çiğ"), Interval(0.6, 0.78, "öş"))
    return Alignment(phones=phones, words=words, duration_s=1.2)


def _save_praat(path, tiers, end, *, fmt="long_textgrid", blanks=True):
    tg = praat.Textgrid(minTimestamp=0.0, maxTimestamp=end)
    for name, entries in tiers.items():
        tg.addTier(IntervalTier(name, entries, 0.0, end))
    tg.save(str(path), format=fmt, includeBlankSpaces=blanks, reportingMode="silence")


def test_round_trip_read_by_praatio(tmp_path):
    alignment = _alignment()
    path = tmp_path / "u001.TextGrid"
    write_textgrid(alignment, path)
    assert 'File type = "ooTextFile"' in path.read_text(encoding="utf-8")   # long format
    tg = praat.openTextgrid(str(path), includeEmptyIntervals=False)
    assert tg.tierNames == ("phones", "words") and tg.maxTimestamp == 1.2
    assert [(e.start, e.end, e.label) for e in tg.getTier("phones").entries] == \
        [(i.start_s, i.end_s, i.label) for i in alignment.phones]
    assert [e.label for e in tg.getTier("words").entries] == ["çiğ", "öş"]
    assert read_textgrid(path) == alignment


def test_short_format_and_no_words_tier(tmp_path):
    alignment = _alignment()
    path = tmp_path / "short.TextGrid"
    _save_praat(path, {"phones": [(i.start_s, i.end_s, i.label) for i in alignment.phones]}, 1.2,
                fmt="short_textgrid")
    back = read_textgrid(path)
    assert back.phones == alignment.phones and back.words is None


def test_label_outside_tr29_lists_every_one_with_times(tmp_path):
    path = tmp_path / "bad.TextGrid"
    entries = [(0.0, 0.2, "sil"), (0.2, 0.3, "ch"), (0.3, 0.4, "a"), (0.4, 0.5, "SIL"), (0.5, 0.6, "ch"),
               (0.6, 1.0, "sil")]
    _save_praat(path, {"phones": entries}, 1.0)
    with pytest.raises(FacelabError) as info:
        read_textgrid(path)
    message = info.value.message
    assert info.value.path == str(path) and info.value.field == "tier 'phones'"
    for label, start, end in [("ch", 0.2, 0.3), ("SIL", 0.4, 0.5), ("ch", 0.5, 0.6)]:
        assert label not in TR29_LABELS
        assert f"'{label}' at {start:.3f}–{end:.3f} s" in message
    assert "'a'" not in message
    assert read_textgrid(path, check_labels=False).phones[1].label == "ch"


@pytest.mark.parametrize("blanks", [True, False])
def test_gap_in_phones_names_the_time(tmp_path, blanks):
    path = tmp_path / "gap.TextGrid"
    _save_praat(path, {"phones": [(0.0, 0.3, "sil"), (0.45, 1.0, "a")]}, 1.0, blanks=blanks)
    with pytest.raises(FacelabError, match="gap .*0.300 s to 0.450 s") as info:
        read_textgrid(path)
    assert info.value.field == "tier 'phones'"


def test_phones_must_cover_the_whole_file(tmp_path):
    path = tmp_path / "short.TextGrid"
    _save_praat(path, {"phones": [(0.0, 0.3, "sil"), (0.3, 0.8, "a")]}, 1.0, blanks=False)
    with pytest.raises(FacelabError, match="ends at 0.800 s but the file lasts 1.000 s"):
        read_textgrid(path)


def test_overlap_refused_before_writing(tmp_path):
    bad = Alignment(phones=(Interval(0.0, 0.5, "sil"), Interval(0.4, 1.0, "a")), words=None, duration_s=1.0)
    with pytest.raises(FacelabError, match="overlap at 0.400 s"):
        write_textgrid(bad, tmp_path / "x.TextGrid")
    assert not (tmp_path / "x.TextGrid").exists()


def test_missing_phones_tier_and_missing_file(tmp_path):
    path = tmp_path / "words.TextGrid"
    _save_praat(path, {"words": [(0.1, 0.5, "ağaç")]}, 1.0)
    with pytest.raises(FacelabError, match="no 'phones' tier.*words"):
        read_textgrid(path)
    with pytest.raises(FacelabError, match="does not exist"):
        read_textgrid(tmp_path / "none.TextGrid")
    (tmp_path / "junk.TextGrid").write_text("hello", encoding="utf-8")
    with pytest.raises(FacelabError, match="cannot be read as a Praat TextGrid"):
        read_textgrid(tmp_path / "junk.TextGrid")
