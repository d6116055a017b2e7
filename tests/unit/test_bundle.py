"""The model bundle (shared/bundle.py): what travels from the trainer to the policies, and everything a load
must refuse."""

import msgpack
import numpy as np
import pytest

from services.courses import load_course
from services.experiment import offline
from shared import bundle as bundle_module
from shared import training
from shared.baselines import BCPolicy, KNNPolicy
from shared.bundle import MAX_BUNDLE_BYTES, SCHEMA, Lineage, ModelBundle, fit_bundle
from shared.gait import HS, LS
from shared.robot import HEXAPOD, PIPE

IDS = ("demo-a", "demo-b", "demo-c")


@pytest.fixture(scope="module")
def pairs(default_demos):
    return default_demos.pairs


@pytest.fixture(scope="module")
def bundle(pairs):
    return fit_bundle(pairs, training.resolve_params(), IDS, parent="hm-0")


def test_the_bundle_holds_the_model_and_the_baselines_fitted_on_the_same_demonstrations(bundle, pairs):
    n_poses = sum(len(Z) for Z, _ in pairs)
    assert (bundle.model.metadata_["n_observations"] == bundle.knn.n_samples_ == bundle.gmm.n_samples_
            == bundle.bc.n_samples_ == n_poses)
    assert bundle.bc.initial_mode == bundle.initial_mode == HS  # the robot stands high before its first command
    assert bundle.bc.random_state == bundle.gmm.random_state == 0
    assert bundle.params == training.resolve_params()
    assert bundle.lineage == Lineage(IDS, "hm-0")
    with pytest.raises(ValueError, match="one id per demonstration, got 2 ids for 3"):
        fit_bundle(pairs, training.resolve_params(), IDS[:2])


def test_one_demonstration_with_a_mode_commanded_once_trains():
    """A third of single expert demonstrations turn one way only once (25 of 75 on the shipped courses): the
    bundle still fits (``mimic improve --demos 1`` trained nothing on those seeds), the GMM leaving that mode out."""
    Z, C = offline.expert_demonstrations(load_course("mirrored"), n=1, seed=2).pairs[0]
    modes, counts = np.unique(C, return_counts=True)
    once = modes[counts == 1]
    assert once.size  # the case this test is about
    fitted = fit_bundle([(Z, C)], training.resolve_params(), IDS[:1])
    assert fitted.lineage == Lineage(IDS[:1])  # no parent given: a model fitted from scratch
    assert not set(once.tolist()) & set(fitted.gmm.classes_.tolist())
    assert set(once.tolist()) <= set(fitted.knn.classes_.tolist()) and fitted.gmm.n_samples_ == len(Z)
    ModelBundle.from_bytes(fitted.to_bytes())


def test_round_trip_gives_the_same_bundle(bundle, pairs):
    blob = bundle.to_bytes()
    clone = ModelBundle.from_bytes(blob)
    assert clone.to_bytes() == blob
    assert clone.params == bundle.params and clone.lineage == bundle.lineage
    X = np.concatenate([Z for Z, _ in pairs])
    np.testing.assert_array_equal(clone.model.mode.proba(X, 1), bundle.model.mode.proba(X, 1))
    np.testing.assert_array_equal(clone.knn.predict(X), bundle.knn.predict(X))
    np.testing.assert_array_equal(clone.gmm.predict_proba(X), bundle.gmm.predict_proba(X))
    previous = np.resize(bundle.bc.previous_modes_, len(X))
    np.testing.assert_array_equal(clone.bc.predict_proba(X, previous), bundle.bc.predict_proba(X, previous))


def _tampered(blob: bytes, edit) -> bytes:
    payload = msgpack.unpackb(blob, raw=False)
    edit(payload)
    return msgpack.packb(payload, use_bin_type=True)


def _in_model(edit):
    """An edit of the nested model blob."""
    def apply(payload):
        model = msgpack.unpackb(payload["model"], raw=False, strict_map_key=False)
        edit(model)
        payload["model"] = msgpack.packb(model, use_bin_type=True)
    return apply


def _nan_weights(model):
    raw = model["state"][0][1]["weights"]
    raw["data"] = np.full(raw["shape"], np.nan).astype("<f8").tobytes()


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda p: p.update(schema="mimic.hybrid-model"), f"not a {SCHEMA} blob"),
        (lambda p: p.update(version=1), f"unsupported {SCHEMA} version 1, expected 3"),
        (lambda p: p.update(extra=1), "sections are"),
        (lambda p: p.pop("lineage"), "sections are"),
        (lambda p: p.pop("robot"), "version 3 sections are"),
        (lambda p: p["robot"].update(name=""), "section 'robot': the robot's name must be printable text"),
        (lambda p: p["robot"]["modes"].pop(), r"mode codes \[6\] that are no mode of the hexapod"),
        (lambda p: [p["robot"][key].pop() for key in ("dims", "bandwidth", "measurement_std")],
         "the model has 3 state dimensions, the hexapod's state"),
        (lambda p: p.update(model=b"\x00\x01"), "section 'model'"),
        (_in_model(_nan_weights), "section 'model': array contains NaN"),
        (_in_model(lambda m: m.update(modes=[1, 2.5])), "section 'model': modes must be an integer mode code"),
        (lambda p: p["baselines"].pop("gmm"), "exactly 'knn', 'gmm' and 'bc'"),
        (lambda p: p["baselines"].pop("bc"), "exactly 'knn', 'gmm' and 'bc'"),
        (lambda p: p["baselines"]["bc"]["classes"].__setitem__(0, 42), "section 'baselines.bc'.*walking mode codes"),
        (lambda p: p["baselines"]["bc"]["trees"]["value"].__setitem__(3, float("nan")),
         "section 'baselines.bc'.*finite"),
        (lambda p: p["baselines"]["bc"]["params"].update(initial_mode=LS), "bc baseline starts from mode 4"),
        (lambda p: p["baselines"]["knn"]["poses"][0].__setitem__(1, float("nan")), "section 'baselines.knn'.*NaN"),
        (lambda p: p["baselines"]["knn"]["poses"][0].pop(), r"section 'baselines.knn'"),
        (lambda p: p["baselines"]["knn"]["labels"].__setitem__(0, 42), "mode codes \\[42\\] the model does not know"),
        (lambda p: p["baselines"]["knn"]["labels"].__setitem__(0, 1.0), "integer mode codes"),
        (lambda p: p["baselines"]["gmm"]["classes"].__setitem__(0, 42), "mode codes \\[42\\] the model does not know"),
        (lambda p: p["baselines"]["gmm"]["mixtures"][0].update(means=[[0.0, 0.0, 0.0]] * 20),
         "section 'baselines.gmm'.*means"),
        (lambda p: p["lineage"].update(demos=["demo-a", "demo-b"]), "fitted on 3 demonstrations, the lineage names 2"),
        (lambda p: p["lineage"].update(demos=["demo-a", "demo-a", "demo-b"]), "must not repeat"),
        (lambda p: p["lineage"].update(parent=""), "parent id must be a non-empty string"),
        (lambda p: p["lineage"].update(demos="demo-a"), "section 'lineage'"),
    ],
)
def test_a_malformed_bundle_is_refused(bundle, edit, message):
    with pytest.raises(ValueError, match=message):
        ModelBundle.from_bytes(_tampered(bundle.to_bytes(), edit))


@pytest.mark.parametrize("name, baseline", [("knn", KNNPolicy()), ("bc", BCPolicy())])
def test_baselines_of_other_demonstrations_are_refused(bundle, pairs, name, baseline):
    def swap(payload):
        payload["baselines"][name] = baseline.fit(pairs[:2]).to_dict()

    with pytest.raises(ValueError, match="fitted on different poses"):
        ModelBundle.from_bytes(_tampered(bundle.to_bytes(), swap))


def test_truncated_oversize_and_foreign_blobs_are_refused(bundle):
    blob = bundle.to_bytes()
    with pytest.raises(ValueError, match="not valid msgpack"):
        ModelBundle.from_bytes(blob[: len(blob) // 2])
    with pytest.raises(ValueError, match=f"{len(blob)} bytes, over the {len(blob) - 1}-byte cap"):
        ModelBundle.from_bytes(blob, max_bytes=len(blob) - 1)
    with pytest.raises(ValueError, match=f"over the {MAX_BUNDLE_BYTES}-byte cap"):
        ModelBundle.from_bytes(bytes(MAX_BUNDLE_BYTES + 1))
    with pytest.raises(ValueError, match="must be bytes"):
        ModelBundle.from_bytes("not bytes")
    with pytest.raises(ValueError, match=f"not a {SCHEMA} blob"):
        ModelBundle.from_bytes(bundle.model.to_bytes())  # a bare model is not a bundle


def test_a_bundle_nobody_could_load_is_not_written(bundle, monkeypatch):
    monkeypatch.setattr(bundle_module, "MAX_BUNDLE_BYTES", 1000)
    with pytest.raises(ValueError, match="over the 1000-byte cap"):
        bundle.to_bytes()


def test_a_model_of_mode_codes_that_are_no_gait_is_refused(bundle, pairs):
    relabelled = [(Z, np.where(C == LS, 9, C)) for Z, C in pairs]  # a forged or foreign model: mode 9
    model = training.build_model(training.resolve_params()).fit(relabelled)
    with pytest.raises(ValueError, match=r"mode codes \[9\] that are no mode of the hexapod"):
        ModelBundle(model, bundle.knn, bundle.gmm, bundle.bc, bundle.lineage, bundle.coverage)


def test_the_bundle_names_its_robot_and_a_version_2_blob_reads_as_the_hexapods(bundle):
    """A bundle carries the robot description it was fitted for; a blob written before it did (version 2, no
    robot section) is the hexapod's, the only robot there was."""
    assert ModelBundle.from_bytes(bundle.to_bytes()).robot == bundle.robot == HEXAPOD

    def as_version_2(payload):
        payload.pop("robot")
        payload["version"] = 2

    old = ModelBundle.from_bytes(_tampered(bundle.to_bytes(), as_version_2))
    assert old.robot == HEXAPOD and old.params == bundle.params and old.to_bytes() == bundle.to_bytes()
    with pytest.raises(ValueError, match="version 2 sections are"):  # a v2 blob has no robot section
        ModelBundle.from_bytes(_tampered(bundle.to_bytes(), lambda p: p.update(version=2)))


def test_a_bundle_for_another_robot_must_match_its_model(bundle):
    with pytest.raises(ValueError, match=r"the model has 3 state dimensions, the pipe's state \('x',\) 1"):
        ModelBundle(bundle.model, bundle.knn, bundle.gmm, bundle.bc, bundle.lineage, bundle.coverage, PIPE)
