"""The hexapod's fitted models equal the ones recorded before the density LP was made faster for many dimensions.

tests/data/fits/hexapod.msgpack (written by tests/data/fits/record.py) holds 10 expert demonstrations of the default
course and, for each training setting there, the model blob (fit times taken out) and the coverage fitted from them.
Refitting today must give the same bytes.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import msgpack
import numpy as np
import pytest

FITS = Path(__file__).resolve().parents[1] / "data" / "fits"
_spec = importlib.util.spec_from_file_location("fits_record", FITS / "record.py")
record = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(record)


@pytest.fixture(scope="module")
def reference() -> dict:
    return msgpack.unpackb((FITS / "hexapod.msgpack").read_bytes(), raw=False, strict_map_key=False)


def _pairs(reference: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(np.frombuffer(d["poses"], "<f8").reshape(d["shape"]), np.frombuffer(d["modes"], "<i8"))
            for d in reference["demonstrations"]]


def test_every_setting_is_recorded(reference):
    assert [s["name"] for s in reference["settings"]] == [name for name, *_ in record.SETTINGS]
    assert len(reference["demonstrations"]) == 10


@pytest.mark.parametrize("name", [name for name, *_ in record.SETTINGS])
def test_the_refitted_model_is_the_recorded_one(reference, name):
    setting = next(s for s in reference["settings"] if s["name"] == name)
    got = record.fit(_pairs(reference)[:setting["demonstrations_used"]], setting["preset"], setting["overrides"])
    assert got["model"] == setting["model"]
    # the coverage also keeps, since #28, the longest demonstration's steps (the duration rule's limit, new data)
    coverage = msgpack.unpackb(got["coverage"], raw=False)
    assert coverage.pop("longest") == max(len(Z) for Z, _ in _pairs(reference)[:setting["demonstrations_used"]])
    assert msgpack.packb(coverage, use_bin_type=True) == setting["coverage"]


def test_a_changed_fit_is_noticed(reference):
    """The comparison can fail: the same demonstrations with another ν give other bytes."""
    setting = reference["settings"][0]
    got = record.fit(_pairs(reference), setting["preset"], {**setting["overrides"], "nu": 0.5})
    assert got["model"] != setting["model"]
