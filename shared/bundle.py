"""A trained model as it travels: the Bayesian model, the KNN, GMM and behaviour-cloning (BC) baselines fitted on
the same demonstrations, the training parameters and the lineage, in one versioned msgpack blob (no pickle).

    from shared import training
    from shared.bundle import ModelBundle, fit_bundle
    bundle = fit_bundle(pairs, training.resolve_params(), demo_ids)   # pairs [(Z (n, 3), C (n,)), ...]
    blob = bundle.to_bytes()
    bundle = ModelBundle.from_bytes(blob)      # ValueError for anything malformed or over MAX_BUNDLE_BYTES
    bundle.model, bundle.knn, bundle.gmm, bundle.bc, bundle.params, bundle.lineage.demos

A policy process needs nothing but this blob: no demonstration files, no refitting. The training parameters
are the model's own (``encode_params(model.get_params())``, its blob's "hyper" section), so they cannot
disagree with what was fitted. Blob layout::

    {"schema": SCHEMA, "version": SCHEMA_VERSION,
     "model": HybridModel.to_bytes(),
     "baselines": {"knn": KNNPolicy.to_dict(), "gmm": GMMPolicy.to_dict(), "bc": BCPolicy.to_dict()},
     "lineage": {"demos": [demo id, ...], "parent": model id or None},
     "coverage": DemonstrationCoverage.to_dict() or None (assembled without one),
     "robot": RobotSpec.to_dict()}

Version 2 blobs (before the robot description travelled) have no "robot" section and read as the hexapod's.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import msgpack

from shared.baselines import BCPolicy, GMMPolicy, KNNPolicy
from shared.coverage import DemonstrationCoverage
from shared.models import HybridModel, MapFits, encode_params
from shared.robot import HEXAPOD, RobotSpec
from shared.training import build_model

SCHEMA = "mimic.model-bundle"
SCHEMA_VERSION = 3
#: the version before the robot description: its blobs are the hexapod's
HEXAPOD_ONLY_VERSION = 2
#: largest bundle written or read. A bundle grows linearly with the demonstrations (every pose is a KNN sample
#: and, with kernel mode densities, a mode kernel; BC's trees are bounded by its hyper-parameters); this is over
#: nine times what 200 hexapod demonstrations need
MAX_BUNDLE_BYTES = 16 * 1024 * 1024
#: longest id accepted in the lineage
MAX_ID_CHARS = 256

_SECTIONS = {"schema", "version", "model", "baselines", "lineage", "coverage", "robot"}


def _check_id(value, what: str) -> str:
    if not isinstance(value, str) or not 0 < len(value) <= MAX_ID_CHARS:
        raise ValueError(f"{what} must be a non-empty string of at most {MAX_ID_CHARS} characters, got {value!r}")
    return value


@dataclass(frozen=True)
class Lineage:
    """Where a model came from: the demonstrations it was fitted on, and the model it was derived from
    (``parent``; None for a model fitted from scratch)."""

    demos: tuple[str, ...]
    parent: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.demos, tuple) or not self.demos:
            raise ValueError(f"lineage demos must be a non-empty tuple of ids, got {self.demos!r}")
        for demo in self.demos:
            _check_id(demo, "a lineage demonstration id")
        if len(set(self.demos)) != len(self.demos):
            raise ValueError("lineage demos must not repeat an id")
        if self.parent is not None:
            _check_id(self.parent, "the lineage parent id")


@dataclass(frozen=True)
class ModelBundle:
    """A fitted ``HybridModel``, the ``KNNPolicy``, ``GMMPolicy`` and ``BCPolicy`` fitted on the same
    demonstrations, their lineage, the demonstrations' coverage (the Bayesian policy's fail-safe; None: a
    bundle assembled without one, whose policy has only the majority rule) and the description of the robot they
    were recorded on (shared/robot.py); the constructor refuses parts that cannot belong together."""

    model: HybridModel
    knn: KNNPolicy
    gmm: GMMPolicy
    bc: BCPolicy
    lineage: Lineage
    coverage: DemonstrationCoverage | None = None
    robot: RobotSpec = HEXAPOD

    def __post_init__(self) -> None:
        model, modes, robot = self.model, set(self.model.modes_.tolist()), self.robot
        if not isinstance(robot, RobotSpec):
            raise ValueError(f"robot must be a RobotSpec, got {type(robot).__name__}")
        if model.n_dims_ != robot.n_dims:
            raise ValueError(f"the model has {model.n_dims_} state dimensions, the {robot.name}'s state "
                             f"{robot.dim_names} {robot.n_dims}")
        dims = {name: baseline.n_features_in_ for name, baseline in (("knn", self.knn), ("gmm", self.gmm), ("bc", self.bc))}
        if set(dims.values()) != {model.n_dims_}:
            raise ValueError(f"the model has {model.n_dims_} state dimensions, the baselines {dims}")
        if not modes <= set(robot.mode_codes):
            raise ValueError(f"the model knows mode codes {sorted(modes - set(robot.mode_codes))} that are no mode "
                             f"of the {robot.name} {robot.mode_codes}")
        for name, baseline in (("knn", self.knn), ("gmm", self.gmm), ("bc", self.bc)):
            unknown = sorted(set(baseline.classes_.tolist()) - modes)
            if unknown:
                raise ValueError(f"the {name} baseline outputs mode codes {unknown} the model does not know "
                                 f"({sorted(modes)})")
        n_demos, n_poses = model.metadata_.get("n_demonstrations"), model.metadata_.get("n_observations")
        if n_demos != len(self.lineage.demos):
            raise ValueError(f"the model was fitted on {n_demos} demonstrations, the lineage names "
                             f"{len(self.lineage.demos)}")
        if not n_poses == self.knn.n_samples_ == self.gmm.n_samples_ == self.bc.n_samples_:
            raise ValueError(f"the model and the baselines were fitted on different poses: {n_poses}, "
                             f"{self.knn.n_samples_} (knn), {self.gmm.n_samples_} (gmm) and {self.bc.n_samples_} (bc)")
        if self.coverage is not None and len(self.coverage.poses_) != n_poses:
            raise ValueError(f"the coverage holds {len(self.coverage.poses_)} poses, the model was fitted on {n_poses}")
        if self.bc.initial_mode != _initial_mode(model, robot):
            raise ValueError(f"the bc baseline starts from mode {self.bc.initial_mode}, the model's robot stands in "
                             f"{_initial_mode(model, robot)} before its first command")

    @property
    def initial_mode(self) -> int:
        """The mode the robot stands in before its first command (C[-1]): the model's, else the robot's."""
        return _initial_mode(self.model, self.robot)

    @property
    def params(self) -> dict:
        """The training parameters, encoded (what ``shared.training.resolve_params`` gives)."""
        return encode_params(self.model.get_params())

    def to_bytes(self) -> bytes:
        """The versioned msgpack blob; ValueError if it would exceed ``MAX_BUNDLE_BYTES`` (nobody could load it)."""
        blob = msgpack.packb({
            "schema": SCHEMA,
            "version": SCHEMA_VERSION,
            "model": self.model.to_bytes(),
            "baselines": {"knn": self.knn.to_dict(), "gmm": self.gmm.to_dict(), "bc": self.bc.to_dict()},
            "lineage": {"demos": list(self.lineage.demos), "parent": self.lineage.parent},
            "coverage": None if self.coverage is None else self.coverage.to_dict(),
            "robot": self.robot.to_dict(),
        }, use_bin_type=True)
        if len(blob) > MAX_BUNDLE_BYTES:
            raise ValueError(f"the model bundle is {len(blob)} bytes, over the {MAX_BUNDLE_BYTES}-byte cap")
        return blob

    @classmethod
    def from_bytes(cls, blob: bytes, max_bytes: int = MAX_BUNDLE_BYTES) -> ModelBundle:
        """Load and validate a blob from ``to_bytes``: every section, shape, number and mode code; anything
        malformed, of another schema or version, or over ``max_bytes`` raises ValueError. A version 2 blob (no
        robot section) is the hexapod's."""
        if not isinstance(blob, (bytes, bytearray, memoryview)):
            raise ValueError(f"model bundle must be bytes, got {type(blob).__name__}")
        if len(blob) > max_bytes:
            raise ValueError(f"model bundle is {len(blob)} bytes, over the {max_bytes}-byte cap")
        try:
            payload = msgpack.unpackb(bytes(blob), raw=False)
        except Exception as error:  # msgpack raises several types for truncated or corrupt input
            raise ValueError(f"model bundle is not valid msgpack: {error}") from None
        if not isinstance(payload, dict) or payload.get("schema") != SCHEMA:
            raise ValueError(f"not a {SCHEMA} blob")
        version = payload.get("version")
        if version not in (SCHEMA_VERSION, HEXAPOD_ONLY_VERSION) or isinstance(version, bool):
            raise ValueError(f"unsupported {SCHEMA} version {version!r}, expected {SCHEMA_VERSION} (or "
                             f"{HEXAPOD_ONLY_VERSION}, read as the hexapod's)")
        sections = _SECTIONS if version == SCHEMA_VERSION else _SECTIONS - {"robot"}
        if set(payload) != sections:
            raise ValueError(f"model bundle version {version} sections are {sorted(map(str, payload))}, expected "
                             f"{sorted(sections)}")
        robot = _section("robot", RobotSpec.from_dict, payload["robot"]) if version == SCHEMA_VERSION else HEXAPOD
        model = _section("model", lambda raw: HybridModel.from_bytes(raw, max_bytes=max_bytes), payload["model"])
        baselines = payload["baselines"]
        if not isinstance(baselines, dict) or set(baselines) != {"knn", "gmm", "bc"}:
            raise ValueError("model bundle section 'baselines' must hold exactly 'knn', 'gmm' and 'bc'")
        knn = _section("baselines.knn", KNNPolicy.from_dict, baselines["knn"])
        gmm = _section("baselines.gmm", GMMPolicy.from_dict, baselines["gmm"])
        bc = _section("baselines.bc", BCPolicy.from_dict, baselines["bc"])
        lineage = _section("lineage", _lineage, payload["lineage"])
        coverage = None if payload["coverage"] is None else _section("coverage", DemonstrationCoverage.from_dict,
                                                                     payload["coverage"])
        return cls(model, knn, gmm, bc, lineage, coverage, robot)


def _initial_mode(model: HybridModel, robot: RobotSpec) -> int:
    return robot.initial_mode if model.initial_mode is None else int(model.initial_mode)


def _lineage(raw) -> Lineage:
    if not isinstance(raw, dict) or set(raw) != {"demos", "parent"} or not isinstance(raw["demos"], list):
        raise ValueError("expected {'demos': [id, ...], 'parent': id or None}")
    return Lineage(tuple(raw["demos"]), raw["parent"])


def _section(name: str, decode: Callable, raw):
    """``decode(raw)``, any error it raises turned into a ValueError naming the bundle's section."""
    try:
        return decode(raw)
    except (ValueError, KeyError, TypeError, IndexError, AttributeError) as error:
        raise ValueError(f"model bundle section {name!r}: {error}") from None


def fit_bundle(
    pairs: Sequence,
    params: dict,
    demo_ids: Sequence[str],
    parent: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    baseline_seed: int = 0,
    stage: Callable[[str], None] | None = None,
    map_fits: MapFits = map,
    robot: RobotSpec = HEXAPOD,
) -> ModelBundle:
    """Fit the model with ``params`` (``shared.training.resolve_params``) and the baselines on the same
    demonstrations ``pairs`` ``[(Z, C), ...]``, named ``demo_ids`` in the lineage; ``progress(done, total)``
    follows the model's densities, ``stage(name)`` names each part as its fit begins (``FIT_STAGES``: the GMM's
    takes most of the time), ``baseline_seed`` seeds the GMM and BC; ``map_fits`` runs the model's density fits
    (``HybridModel.fit``); ``robot`` is the robot the demonstrations were recorded on."""
    pairs, demo_ids = list(pairs), tuple(demo_ids)
    if len(demo_ids) != len(pairs):
        raise ValueError(f"need one id per demonstration, got {len(demo_ids)} ids for {len(pairs)} demonstrations")
    tell = stage or (lambda name: None)
    tell(FIT_STAGES[0])
    model = build_model(params).fit(pairs, progress=progress, map_fits=map_fits)
    tell(FIT_STAGES[1])
    coverage = DemonstrationCoverage(model.metadata_["bandwidth_mode"], model.periodic_).fit(pairs)
    tell(FIT_STAGES[2])
    periodic = dict(model.periodic_ or {}) or None  # the baselines' periodic dimensions are the model's
    knn = KNNPolicy(periodic=periodic).fit(pairs)
    tell(FIT_STAGES[3])
    gmm = GMMPolicy(random_state=baseline_seed, periodic=periodic).fit(pairs)
    tell(FIT_STAGES[4])
    bc = BCPolicy(initial_mode=_initial_mode(model, robot), random_state=baseline_seed, periodic=periodic).fit(pairs)
    return ModelBundle(model, knn, gmm, bc, Lineage(demo_ids, parent), coverage, robot)


#: the parts of ``fit_bundle`` in the order it fits them
FIT_STAGES = ("model densities", "coverage", "knn baseline", "gmm baseline", "bc baseline")
