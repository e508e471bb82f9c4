"""The one strict-JSON conversion every writer uses."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from rigctl.jsonsafe import dumps_strict, to_jsonable


def test_numpy_and_non_finite_values_become_plain_json():
    obj = {
        1: np.float64(0.1),
        "a": np.array([[1.5, np.nan], [np.inf, -np.inf]]),
        "t": (np.int32(3), True, None),
        "p": Path("/x/y"),
    }
    out = to_jsonable(obj)
    assert out == {"1": 0.1, "a": [[1.5, None], [None, None]], "t": [3, True, None], "p": "/x/y"}
    text = dumps_strict(obj)
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == out


def test_floats_read_back_bit_exact():
    rng = np.random.default_rng(1)
    x = rng.standard_normal(1000) * 10.0 ** rng.uniform(-300, 300, 1000)
    x = np.concatenate([x, [0.0, -0.0, 5e-324, np.finfo(float).max]])
    back = np.array(json.loads(dumps_strict(x)))
    assert np.array_equal(back, x)
    assert all(math.copysign(1, a) == math.copysign(1, b) for a, b in zip(back, x, strict=True))
