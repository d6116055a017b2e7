"""KNN and GMM baseline policies (paper §5.2) on synthetic poses, including their −1 rules."""

import copy
import math

import msgpack
import numpy as np
import pytest
from sklearn.mixture import GaussianMixture

from shared.baselines import GMMPolicy, KNNPolicy
from shared.gait import HELP, HF, HR, HS, LS


def _blob(rng, center, n, spread=(0.05, 0.05, 0.05)):
    Z = rng.normal(center, spread, size=(n, 3))
    Z[:, 2] = (Z[:, 2] + math.pi) % (2 * math.pi) - math.pi
    return Z


def _demo(*parts):
    """One demonstration from (poses, mode) parts."""
    Z = np.concatenate([Z for Z, _ in parts])
    C = np.concatenate([np.full(len(Z), mode) for Z, mode in parts])
    return Z, C


@pytest.fixture
def two_regions():
    rng = np.random.default_rng(0)
    return [_demo((_blob(rng, (0.0, 0.0, 0.0), 40), HS), (_blob(rng, (2.0, 0.0, 1.0), 40), HF)) for _ in range(2)]


# ---------------------------------------------------------------------------------------------- KNN


def test_knn_recovers_training_labels_and_regions(two_regions):
    knn = KNNPolicy().fit(two_regions)
    Z = np.concatenate([Z for Z, _ in two_regions])
    C = np.concatenate([C for _, C in two_regions])
    assert np.array_equal(knn.predict(Z), C)
    assert knn.predict([[0.02, -0.01, 0.03], [1.98, 0.02, 0.97]]).tolist() == [HS, HF]
    assert knn.classes_.tolist() == [HS, HF]
    assert knn.n_samples_ == 160


def test_knn_calls_for_help_far_from_every_demonstrated_pose(two_regions):
    knn = KNNPolicy(max_distance=1.0).fit(two_regions)
    far = [[10.0, 10.0, 0.0], [1.0, 0.0, 0.5]]  # well outside; between the two regions (~1 spread from both)
    dist, _ = knn.kneighbors(far)
    assert dist[0, 0] > 1.0
    out = knn.predict(far)
    assert out[0] == HELP
    assert (out[1] == HELP) == (dist[1, 0] > 1.0)
    assert KNNPolicy(max_distance=None).fit(two_regions).predict(far)[0] in (HS, HF)


def test_knn_max_distance_is_a_strict_threshold_on_the_nearest_distance(two_regions):
    query = np.array([[0.6, 0.3, 0.2]])
    dist, _ = KNNPolicy(max_distance=None).fit(two_regions).kneighbors(query)
    d = dist[0, 0]
    assert KNNPolicy(max_distance=d * 1.001).fit(two_regions).predict(query)[0] == HS
    assert KNNPolicy(max_distance=d * 0.999).fit(two_regions).predict(query)[0] == HELP


def test_knn_heading_wraps_around_pi():
    # Same (x, y); headings just below +π (HR) and at 0 (HS). A query just above −π is 0.02 rad from
    # the first by the wrapped difference, but 2π − 0.02 away in raw θ.
    Z = np.array([[0.0, 0.0, math.pi - 0.01], [0.0, 0.0, 0.0]])
    knn = KNNPolicy(feature_scale=None, max_distance=None).fit([(Z, np.array([HR, HS]))])
    assert knn.predict([[0.0, 0.0, -math.pi + 0.01]])[0] == HR
    dist, _ = knn.kneighbors([[0.0, 0.0, -math.pi + 0.01]])
    assert dist[0, 0] == pytest.approx(2 * math.sin(0.01), rel=1e-9)  # chord of the 0.02 rad difference


def test_knn_feature_scale_changes_which_neighbour_is_nearest():
    # A: 0.5 m away in x; B: 0.3 rad away in θ. Raw units: B is nearer. Scaling x by 1 m and θ by 0.1 rad:
    # A is 0.5 away, B about 3 — A is nearer.
    Z = np.array([[0.5, 0.0, 0.0], [0.0, 0.0, 0.3]])
    C = np.array([HS, HF])
    query = [[0.0, 0.0, 0.0]]
    assert KNNPolicy(feature_scale=None, max_distance=None).fit([(Z, C)]).predict(query)[0] == HF
    assert KNNPolicy(feature_scale=(1.0, 1.0, 0.1), max_distance=None).fit([(Z, C)]).predict(query)[0] == HS


def test_knn_std_scale_is_the_data_spread(two_regions):
    knn = KNNPolicy().fit(two_regions)
    Z = np.concatenate([Z for Z, _ in two_regions])
    resultant = np.hypot(np.cos(Z[:, 2]).mean(), np.sin(Z[:, 2]).mean())
    assert knn.scale_ == pytest.approx([Z[:, 0].std(), Z[:, 1].std(), math.sqrt(-2 * math.log(resultant))])


def test_knn_majority_vote_and_proba():
    Z = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [5.0, 0, 0]])
    C = np.array([HS, HF, HF, HS])
    knn = KNNPolicy(n_neighbors=3, feature_scale=None, max_distance=None).fit([(Z, C)])
    assert knn.predict([[0.05, 0, 0]])[0] == HF
    assert knn.predict_proba([[0.05, 0, 0]])[0] == pytest.approx([1 / 3, 2 / 3])


@pytest.mark.parametrize(
    "params, demos, match",
    [
        ({"n_neighbors": 0}, None, "n_neighbors"),
        ({"n_neighbors": 5}, None, "exceeds"),
        ({"feature_scale": "minmax"}, None, "feature_scale"),
        ({"feature_scale": (1.0, -1.0, 1.0)}, None, "feature_scale"),
        ({"max_distance": -1.0}, None, "max_distance"),
        ({}, [(np.zeros((2, 3)), np.array([HS, HELP]))], "call for help"),
        ({}, [(np.zeros((2, 2)), np.array([HS, HS]))], r"\(n, 3\)"),
        ({}, [], "at least one"),
    ],
)
def test_knn_rejects_bad_input(params, demos, match):
    demos = demos if demos is not None else [(np.zeros((3, 3)), np.array([HS, HS, HF]))]
    with pytest.raises(ValueError, match=match):
        KNNPolicy(**params).fit(demos)


def test_knn_rejects_bad_queries(two_regions):
    knn = KNNPolicy().fit(two_regions)
    with pytest.raises(ValueError, match="shape"):
        knn.predict(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="NaN"):
        knn.predict([[np.nan, 0, 0]])


# ---------------------------------------------------------------------------------------------- GMM


@pytest.fixture(scope="module")
def gmm_two_regions():
    rng = np.random.default_rng(0)
    demos = [_demo((_blob(rng, (0.0, 0.0, 0.0), 40), HS), (_blob(rng, (2.0, 0.0, 1.0), 40), HF)) for _ in range(2)]
    return demos, GMMPolicy(max_components=2, random_state=0).fit(demos)


def test_gmm_classifies_regions_with_confident_posteriors(gmm_two_regions):
    _, gmm = gmm_two_regions
    assert gmm.predict([[0.0, 0.0, 0.0], [2.0, 0.0, 1.0]]).tolist() == [HS, HF]
    proba = gmm.predict_proba([[0.0, 0.0, 0.0], [2.0, 0.0, 1.0]])
    assert proba[0, 0] > 0.999 and proba[1, 1] > 0.999
    assert proba.sum(axis=1) == pytest.approx([1.0, 1.0])
    assert gmm.class_prior_ == pytest.approx([0.5, 0.5])


def test_gmm_aic_picks_the_lowest_criterion_and_finds_the_clusters():
    rng = np.random.default_rng(1)
    centers = [(0.0, 0.0, 0.0), (3.0, 0.0, 0.0), (0.0, 3.0, 0.0)]
    hs = np.concatenate([_blob(rng, c, 40) for c in centers])
    hf = _blob(rng, (6.0, 6.0, 1.0), 30)
    gmm = GMMPolicy(max_components=4, random_state=0).fit([_demo((hs, HS), (hf, HF))])
    assert gmm.n_components_.tolist() == [int(np.argmin(c)) + 1 for c in gmm.criteria_]
    assert gmm.n_components_[0] >= 3  # three separated clusters never fit well with fewer
    # the score is sklearn's AIC of that candidate (HS headings are centred near 0, so no unwrap shift matters)
    reference = GaussianMixture(n_components=3, random_state=0).fit(gmm._unwrap(hs, 0))
    assert gmm.criteria_[0][2] == pytest.approx(reference.aic(gmm._unwrap(hs, 0)))
    assert gmm.class_prior_ == pytest.approx([120 / 150, 30 / 150])


def test_gmm_calls_for_help_when_the_joint_density_is_below_the_floor(gmm_two_regions):
    _, fitted = gmm_two_regions
    gmm = copy.deepcopy(fitted)
    near, far = [0.0, 0.0, 0.0], [8.0, -5.0, 0.0]
    joint = gmm.joint_log_density([near, far])
    assert joint[0].max() > math.log(1e-10) > joint[1].max()
    assert gmm.predict([near, far]).tolist() == [HS, HELP]
    # exactly the rule "best p(x, m) < min_density": move the floor around one query's best joint density
    best = math.exp(joint[0].max())
    gmm.min_density = best * 1.01
    assert gmm.predict([near])[0] == HELP
    gmm.min_density = best * 0.99
    assert gmm.predict([near])[0] == HS
    gmm.min_density = 0.0
    assert gmm.predict([far])[0] in (HS, HF)


def test_gmm_heading_straddling_pi_is_one_mode():
    rng = np.random.default_rng(2)
    back = _blob(rng, (0.0, 0.0, math.pi), 60, spread=(0.05, 0.05, 0.1))  # wraps into both ±π
    assert (back[:, 2] > 3.0).any() and (back[:, 2] < -3.0).any()
    ahead = _blob(rng, (0.0, 0.0, 0.0), 60, spread=(0.05, 0.05, 0.1))
    gmm = GMMPolicy(max_components=1, random_state=0).fit([_demo((back, LS), (ahead, HS))])
    offset = gmm.heading_offset_[gmm.classes_.tolist().index(LS)]
    assert abs(math.remainder(offset - math.pi, 2 * math.pi)) < 0.05  # circular mean at ±π, not near 0
    queries = [[0.0, 0.0, math.pi - 0.05], [0.0, 0.0, -math.pi + 0.05], [0.0, 0.0, 0.05]]
    assert gmm.predict(queries).tolist() == [LS, LS, HS]
    p_plus, p_minus = np.exp(gmm.joint_log_density(queries[:2])[:, gmm.classes_.tolist().index(LS)])
    assert p_plus == pytest.approx(p_minus, rel=0.5)  # one bump across ±π, not two half-bumps


@pytest.mark.parametrize(
    "params, match",
    [({"criterion": "likelihood"}, "criterion"), ({"max_components": 0}, "max_components"), ({"min_density": -1.0}, "min_density")],
)
def test_gmm_rejects_bad_hyper_parameters(params, match):
    with pytest.raises(ValueError, match=match):
        GMMPolicy(**params).fit([(np.zeros((3, 3)), np.array([HS, HS, HF]))])


def test_gmm_is_reproducible_with_a_seed(gmm_two_regions):
    demos, fitted = gmm_two_regions
    X = np.random.default_rng(5).uniform([-1, -1, -3], [3, 1, 3], size=(50, 3))
    again = GMMPolicy(max_components=2, random_state=0).fit(demos)
    assert np.array_equal(fitted.predict_proba(X), again.predict_proba(X))


# ---------------------------------------------------------------------------------------------- serialisation


def _through_msgpack(data: dict) -> dict:
    return msgpack.unpackb(msgpack.packb(data, use_bin_type=True), raw=False)


def test_policies_round_trip_through_msgpack(two_regions, gmm_two_regions):
    X = np.random.default_rng(6).uniform([-1, -1, -3], [3, 1, 3], size=(200, 3))
    knn = KNNPolicy(n_neighbors=3).fit(two_regions)
    _, gmm = gmm_two_regions
    for policy in (knn, gmm):
        restored = type(policy).from_dict(_through_msgpack(policy.to_dict()))
        assert type(restored) is type(policy)
        assert np.array_equal(restored.predict(X), policy.predict(X))
        assert np.array_equal(restored.predict_proba(X), policy.predict_proba(X))
    assert (knn.predict(X) == HELP).any() and (gmm.predict(X) == HELP).any()  # the −1 rule survives too


@pytest.mark.parametrize(
    "mangle, match",
    [
        (lambda d: d.update(kind="GMMPolicy"), "not a KNNPolicy dict"),
        (lambda d: d.update(version=99), "version"),
        (lambda d: d.pop("labels"), "malformed"),
        (lambda d: d.update(labels=[1, 2]), "labels must match"),
        (lambda d: d.update(labels=[1.5] * len(d["labels"])), "integer mode codes"),
        (lambda d: d.update(scale=[1.0, 0.0, 1.0]), "positive"),
        (lambda d: d.update(scale=[1.0, float("nan"), 1.0]), "finite"),
        (lambda d: d["poses"][0].__setitem__(0, float("inf")), "NaN or inf"),
        (lambda d: d["params"].update(n_neighbors=0), "n_neighbors"),
        (lambda d: d["params"].update(feature_scale="minmax"), "feature_scale"),
        (lambda d: d["params"].update(leaf_size=3), "malformed"),
    ],
)
def test_knn_from_dict_rejects_malformed_data(two_regions, mangle, match):
    data = _through_msgpack(KNNPolicy().fit(two_regions).to_dict())
    mangle(data)
    with pytest.raises(ValueError, match=match):
        KNNPolicy.from_dict(data)


def _first_mixture(edit):
    return lambda d: edit(d["mixtures"][0])


@pytest.mark.parametrize(
    "mangle, match",
    [
        (_first_mixture(lambda m: m.update(means=[[0.0, 0.0]])), "means"),
        (_first_mixture(lambda m: m.update(covariances=m["covariances"][:1] * 5)), "full covariances must be"),
        (_first_mixture(lambda m: m.update(precisions_cholesky=[[1.0, 0.0, 0.0]] * len(m["weights"]))),
         "precisions_cholesky must be"),
        (_first_mixture(lambda m: m.update(weights=[2.0] + m["weights"][1:])), "weights"),
        (_first_mixture(lambda m: m["means"][0].__setitem__(0, float("nan"))), "finite"),
        (_first_mixture(lambda m: m.pop("covariances")), "exactly"),
        (lambda d: d.update(classes=[HS, 2.5]), "integer mode codes"),
        (lambda d: d.update(classes=[HS, HS]), "distinct"),
        (lambda d: d.update(class_prior=[0.9, 0.9]), "sum to 1"),
        (lambda d: d.update(heading_offset=[0.0]), "one entry per mode"),
        (lambda d: d.update(n_samples=True), "n_samples"),
        (lambda d: d["mixtures"].pop(), "one mixture per mode"),
        (lambda d: d["params"].update(covariance_type="banded"), "covariance_type"),
    ],
)
def test_gmm_from_dict_rejects_malformed_data(gmm_two_regions, mangle, match):
    data = _through_msgpack(gmm_two_regions[1].to_dict())
    mangle(data)
    with pytest.raises(ValueError, match=match):
        GMMPolicy.from_dict(data)
