"""ase_granular.io.json_safe: the one sanitiser of the package's JSON (RecordWriter's lines,
the sweep stores' records), and the bytes each of them writes through it."""
import json
import math

import numpy as np
import pytest

from ase_granular.io import RecordWriter, json_safe


def test_numpy_scalars_become_python_numbers_at_any_depth():
    value = {"i": np.int64(3), "f": np.float64(0.1), "g": np.float32(0.5), "b": np.bool_(True),
             "s": np.str_("jam"), "nested": {"list": [np.int32(1), (np.float64(2.5), 4)]}}
    safe = json_safe(value)
    assert safe == {"i": 3, "f": 0.1, "g": 0.5, "b": True, "s": "jam",
                    "nested": {"list": [1, [2.5, 4]]}}
    assert [type(safe[k]) for k in ("i", "f", "g", "b", "s")] == [int, float, float, bool, str]
    assert [type(v) for v in safe["nested"]["list"][1]] == [float, int]
    assert json.dumps(safe) == ('{"i": 3, "f": 0.1, "g": 0.5, "b": true, "s": "jam", '
                                '"nested": {"list": [1, [2.5, 4]]}}')


def test_non_finite_floats_stay_unless_strict():
    value = {"nan": float("nan"), "inf": np.float64("inf"), "ninf": [-math.inf], "x": 1.5}
    assert json.dumps(json_safe(value)) == ('{"nan": NaN, "inf": Infinity, "ninf": [-Infinity], '
                                            '"x": 1.5}')
    strict = json_safe(value, strict=True)
    assert strict == {"nan": None, "inf": None, "ninf": [None], "x": 1.5}
    assert json.dumps(strict, allow_nan=False) == ('{"nan": null, "inf": null, "ninf": [null], '
                                                   '"x": 1.5}')


def test_what_json_writes_as_it_is_is_returned_as_it_is():
    for value in ("text", True, False, None, 7, 2.0, -0.0):
        assert json_safe(value) is value and json_safe(value, strict=True) is value
    array = np.arange(3.0)
    assert json_safe({"a": array})["a"] is array       # json refuses it, as before
    with pytest.raises(TypeError, match="ndarray"):
        json.dumps(json_safe({"a": array}))


def test_record_writer_lines_are_the_records_as_json(tmp_path):
    path = tmp_path / "records.jsonl"
    with RecordWriter(path) as writer:
        writer.write({"step": np.int64(0), "strain": np.float64(0.25), "stress": float("nan"),
                      "method": "fire", "converged": True})
        writer.write({"step": 1, "strain": 0.5, "stress": np.float64("inf"), "method": "fire",
                      "converged": np.bool_(False)})
    assert path.read_text() == (
        '{"step": 0, "strain": 0.25, "stress": NaN, "method": "fire", "converged": true}\n'
        '{"step": 1, "strain": 0.5, "stress": Infinity, "method": "fire", "converged": false}\n')
