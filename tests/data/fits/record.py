"""Writes the hexapod fits that tests/unit/test_fit_reference.py checks: fixed demonstrations and the model fitted
from them with each training setting below, recorded before the density LP was made faster for many dimensions.

    python tests/data/fits/record.py     # rewrite tests/data/fits/hexapod.msgpack (only when fitted models may change)

The demonstrations are 10 expert runs of the default course (``offline.expert_demonstrations``, seed 0), stored so
the test does not depend on the simulator. Each setting's model is stored as its blob (``HybridModel.to_bytes``)
with the fit times taken out, the only part of a blob that differs between two fits of the same data.
"""

from __future__ import annotations

from pathlib import Path

import msgpack
import numpy as np

from services.courses import load_course
from services.experiment import offline
from shared import training
from shared.coverage import DemonstrationCoverage

HERE = Path(__file__).resolve().parent
#: (name, preset, overrides, demonstrations used): the hexapod's default, the paper's settings (LP mode densities),
#: both solvers, and cross-validated widths (on the first 3 demonstrations: on 10 that fit takes over a minute)
SETTINGS = (
    ("hexapod", None, {}, 10),
    ("paper", "paper", {}, 10),
    ("hexapod-dense", None, {"solver": "dense"}, 10),
    ("hexapod-colgen", None, {"solver": "colgen"}, 10),
    ("paper-cv", "paper", {"bandwidth": "cv", "periodic": [{"dim": 2, "low": -np.pi, "high": np.pi}]}, 3),
)


def timeless_blob(model) -> bytes:
    """The model's blob without its fit times (seconds per density), so two fits of the same data compare equal."""
    payload = msgpack.unpackb(model.to_bytes(), raw=False, strict_map_key=False)
    for meta in payload["metadata"]["densities"].values():
        meta.pop("fit_seconds")
    return msgpack.packb(payload, use_bin_type=True)


def fit(pairs, preset, overrides) -> dict:
    """The timeless model blob and the coverage (from the model's mode widths) of one setting."""
    model = training.build_model(training.resolve_params(overrides, preset)).fit(pairs)
    coverage = DemonstrationCoverage(model.metadata_["bandwidth_mode"], model.periodic_).fit(pairs)
    return {"model": timeless_blob(model), "coverage": msgpack.packb(coverage.to_dict(), use_bin_type=True)}


def main() -> int:
    demos = offline.expert_demonstrations(load_course("default"), n=10, seed=0)
    pairs = [(np.ascontiguousarray(Z, dtype="<f8"), np.asarray(C, dtype="<i8")) for Z, C in demos.pairs]
    data = {
        "demonstrations": [{"poses": Z.tobytes(), "shape": list(Z.shape), "modes": C.tobytes()} for Z, C in pairs],
        "settings": [{"name": name, "preset": preset, "overrides": overrides, "demonstrations_used": used,
                      **fit(pairs[:used], preset, overrides)} for name, preset, overrides, used in SETTINGS],
    }
    (HERE / "hexapod.msgpack").write_bytes(msgpack.packb(data, use_bin_type=True))
    print(f"wrote {HERE / 'hexapod.msgpack'}: {len(pairs)} demonstrations, {len(SETTINGS)} settings")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
