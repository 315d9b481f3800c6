"""CodebookParams (pipeline.codebook.params): the paper's defaults, refusals naming the field,
the JSON round trip and the ``params`` object of model files saved before it existed."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.codebook.params import GAMMAS, CodebookParams, gamma_grid
from pipeline.core.errors import FacelabError

#: The ``params`` object that ``train_model`` wrote into model files before CodebookParams.
OLD_PARAMS = {"context": 3, "top_n": 6, "n_pcs": 20, "w": 10.0, "v": 10.0,
              "gamma_range": [0.2, 2.0], "gamma_step": 0.1, "locations": 5, "knot_factor_m": 3,
              "transition_s": 0.2, "speakers": ["spk01", "spk02", "spk03"], "speaker_mode": "all",
              "similarity_scale": 12.5, "phones_observed": ["a", "b", "sil"],
              "utterances": ["u001", "u002"], "notes": []}


def test_defaults_are_the_papers():
    p = CodebookParams()
    assert (p.context, p.top_n, p.n_pcs, p.knot_factor_m) == (3, 6, 20, 3)
    assert (p.transition_s, p.w, p.v, p.gamma_range, p.gamma_step) == (0.2, 10.0, 10.0, (0.2, 2.0), 0.1)
    assert p.speakers == "all" and p.speaker_mode == "all"
    # γ from 0.2 to 2 in steps of 0.1, exactly
    np.testing.assert_array_equal(p.gammas, [round(0.2 + 0.1 * k, 10) for k in range(19)])
    np.testing.assert_array_equal(GAMMAS, p.gammas)


@pytest.mark.parametrize("change, field, shown", [
    ({"context": 5}, "context", "5"), ({"context": -1}, "context", "-1"),
    ({"context": 2.0}, "context", "2.0"), ({"top_n": 0}, "top_n", "0"),
    ({"top_n": True}, "top_n", "True"), ({"n_pcs": 0}, "n_pcs", "0"),
    ({"knot_factor_m": 0}, "knot_factor_m", "0"), ({"transition_s": -0.1}, "transition_s", "-0.1"),
    ({"transition_s": float("nan")}, "transition_s", "nan"), ({"w": 0.0}, "w", "0.0"),
    ({"v": -1.0}, "v", "-1.0"), ({"gamma_step": 0}, "gamma_step", "0"),
    ({"gamma_range": (2.0, 0.2)}, "gamma_range", "(2.0, 0.2)"),
    ({"gamma_range": (0.0, 2.0)}, "gamma_range", "0.0"),
    ({"speakers": "some"}, "speakers", "'some'"), ({"speakers": []}, "speakers", "[]"),
])
def test_bad_values_are_refused_naming_the_field_and_value(change, field, shown):
    with pytest.raises(FacelabError) as info:
        CodebookParams(**change)
    assert info.value.field == field
    assert shown in info.value.message


def test_values_are_normalised():
    p = CodebookParams(context=np.int64(2), w=10, gamma_range=[0.5, 1], speakers=["spk01", "spk02"])
    assert type(p.context) is int and type(p.w) is float and p.w == 10.0
    assert p.gamma_range == (0.5, 1.0) and p.speakers == ("spk01", "spk02")
    assert p.speaker_mode == "list"
    np.testing.assert_allclose(p.gammas, [0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
    hash(p)                                                     # frozen and hashable


def test_override_keeps_fields_given_none():
    p = CodebookParams(context=2, top_n=9)
    assert p.override(context=None, top_n=None, knot_factor_m=None) == p
    assert p.override(top_n=3, knot_factor_m=None) == CodebookParams(context=2, top_n=3)
    with pytest.raises(FacelabError, match="context level"):
        p.override(context=7)


@pytest.mark.parametrize("params", [
    CodebookParams(), CodebookParams(context=1, top_n=12, n_pcs=8, knot_factor_m=5, transition_s=0.0,
                                     w=4.5, v=3.0, gamma_range=(0.1, 3.0), gamma_step=0.2,
                                     speakers="av"),
    CodebookParams(speakers=("spk01", "spk03")),
])
def test_json_round_trip(params):
    data = json.loads(json.dumps(params.to_json()))
    assert CodebookParams.from_json(data) == params


def test_old_model_params_still_load():
    p = CodebookParams.from_json(json.loads(json.dumps(OLD_PARAMS)))
    assert p == CodebookParams()           # the speakers list of "all" names the ones used
    listed = OLD_PARAMS | {"speaker_mode": "list", "speakers": ["spk01", "spk03"]}
    assert CodebookParams.from_json(listed).speakers == ("spk01", "spk03")
    # what to_json writes is the part of the old object that holds the settings
    assert {k: v for k, v in OLD_PARAMS.items() if k in CodebookParams().to_json()} == \
        CodebookParams().to_json()


@pytest.mark.parametrize("change, field, message", [
    ({"top_n": 0}, "params.top_n", "top_n is 0"),
    ({"context": "3"}, "params.context", "'3'"),
    ({"speaker_mode": "some"}, "params.speaker_mode", "'some'"),
    ({"speaker_mode": "list", "speakers": "spk01"}, "params.speakers", "not a list"),
    ({"gamma_range": 0.2}, "params.gamma_range", "0.2"),
])
def test_bad_json_names_the_file_and_field(tmp_path, change, field, message):
    with pytest.raises(FacelabError, match=message) as info:
        CodebookParams.from_json(OLD_PARAMS | change, path=tmp_path / "m.json")
    assert (info.value.path, info.value.field) == (str(tmp_path / "m.json"), field)


def test_missing_json_keys_are_named(tmp_path):
    data = {k: v for k, v in OLD_PARAMS.items() if k not in ("w", "knot_factor_m")}
    with pytest.raises(FacelabError, match="missing w, knot_factor_m") as info:
        CodebookParams.from_json(data, path=tmp_path / "m.json")
    assert info.value.field == "params"
    with pytest.raises(FacelabError, match="expected an object"):
        CodebookParams.from_json([1, 2], path=tmp_path / "m.json")


def test_gamma_grid_includes_both_ends():
    np.testing.assert_allclose(gamma_grid((0.2, 0.5), 0.1), [0.2, 0.3, 0.4, 0.5])
    np.testing.assert_allclose(gamma_grid((1.0, 1.0), 0.1), [1.0])
