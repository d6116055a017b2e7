"""KNN and GMM baseline policies (paper §5.2) on synthetic poses, including their −1 rules, and behaviour cloning
with memory (BC)."""

import copy
import math

import msgpack
import numpy as np
import pytest
from sklearn.ensemble import HistGradientBoostingClassifier
from sklearn.mixture import GaussianMixture
from threadpoolctl import threadpool_limits

from shared.baselines import HEXAPOD_PERIODIC, BCPolicy, GMMPolicy, KNNPolicy, _pairs
from shared.gait import HELP, HF, HR, HS, LF, LS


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
    knn = KNNPolicy(feature_scale=None, max_distance=None, periodic=HEXAPOD_PERIODIC).fit([(Z, np.array([HR, HS]))])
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
    knn = KNNPolicy(periodic=HEXAPOD_PERIODIC).fit(two_regions)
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
        ({}, [(np.zeros((2, 3)), np.array([HS, HS])), (np.zeros((2, 2)), np.array([HS, HS]))], r"\(n, 3\)"),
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
    gmm = GMMPolicy(max_components=1, random_state=0, periodic=HEXAPOD_PERIODIC).fit([_demo((back, LS), (ahead, HS))])
    offset = gmm.heading_offset_[gmm.classes_.tolist().index(LS), 0]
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


def test_gmm_leaves_out_a_mode_commanded_once(two_regions):
    """One demonstration may turn only once: that mode has no covariance to estimate, so it gets no mixture (the
    fit used to fail and with it the whole bundle); the other modes are fitted as before."""
    Z, C = two_regions[0]
    once = (np.array([[1.0, 0.5, 0.3]]), np.array([HR]))
    fitted = GMMPolicy(max_components=2, random_state=0).fit([(np.concatenate([Z, once[0]]), np.concatenate([C, once[1]]))])
    alone = GMMPolicy(max_components=2, random_state=0).fit([(Z, C)])
    assert fitted.classes_.tolist() == [HS, HF] and fitted.n_samples_ == len(Z) + 1
    X = np.random.default_rng(3).uniform([-1, -1, -3], [3, 1, 3], size=(20, 3))
    assert np.array_equal(fitted.predict_proba(X), alone.predict_proba(X))
    with pytest.raises(ValueError, match="commanded at 2 poses or more"):
        GMMPolicy().fit([(np.zeros((2, 3)), np.array([HS, HF]))])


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


# ---------------------------------------------------------------------------------------------- BC


def _previous(demos, initial_mode=HS) -> np.ndarray:
    """C[t-1] of every pose of ``demos``, ``initial_mode`` before each demonstration's first command."""
    return np.concatenate([np.concatenate([[initial_mode], C[:-1]]) for _, C in demos])


@pytest.fixture(scope="module")
def alternating():
    """Poses all in one place; the operator alternates LS and HS: only the previous command tells what comes next."""
    rng = np.random.default_rng(3)
    return [(_blob(rng, (1.0, 0.5, 0.3), 40), np.resize([LS, HS], 40)) for _ in range(3)]


@pytest.fixture(scope="module")
def three_regions():
    rng = np.random.default_rng(4)
    return [_demo((_blob(rng, (0.0, 0.0, 0.0), 30), HS), (_blob(rng, (1.0, 0.0, 0.5), 30), HF),
                  (_blob(rng, (2.0, 0.5, 1.0), 30), LS), (_blob(rng, (2.0, 1.5, 1.5), 30), LF)) for _ in range(2)]


@pytest.fixture(scope="module")
def bc_three_regions(three_regions):
    return BCPolicy(random_state=0, periodic=HEXAPOD_PERIODIC).fit(three_regions)


def test_bc_fits_shapes_and_standardised_features(three_regions, bc_three_regions):
    bc = bc_three_regions
    Z = np.concatenate([Z for Z, _ in three_regions])
    previous = _previous(three_regions)
    assert bc.classes_.tolist() == [HS, HF, LS, LF] and bc.previous_modes_.tolist() == [HS, HF, LS, LF]
    assert bc.n_samples_ == len(Z) == 240
    features = bc.features(Z, previous)
    assert features.shape == (240, 4 + 4)
    np.testing.assert_allclose(features.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(features.std(axis=0), 1.0)
    proba = bc.predict_proba(Z, previous)
    assert proba.shape == (240, 4)
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)
    assert bc.predict(Z, previous).shape == (240,)
    assert bc.predict([2.0, 1.5, 1.5], LF).tolist() == [LF]  # one pose, one previous mode for all
    assert bc.predict(Z[:3], [HS, LS, LF]).shape == (3,)


def test_bc_probabilities_are_the_boosters(three_regions, bc_three_regions, alternating):
    """The numpy walk of the stored trees gives HistGradientBoostingClassifier's own predict_proba."""
    X = np.random.default_rng(7).uniform([-1, -1, -np.pi], [3, 2, np.pi], size=(300, 3))
    for demos, bc in ((three_regions, bc_three_regions), (alternating, BCPolicy(random_state=0).fit(alternating))):
        # four modes (softmax over four scores) and two (one logit)
        Z, previous = np.concatenate([Z for Z, _ in demos]), _previous(demos)
        y = np.concatenate([C for _, C in demos])
        with threadpool_limits(limits=1, user_api="openmp"):  # one thread, as BCPolicy fits: fast on a busy machine
            booster = HistGradientBoostingClassifier(early_stopping=False, random_state=0).fit(
                bc.features(Z, previous), y)
            for Q, P in ((Z, previous), (X, np.resize(bc.previous_modes_, 300))):
                np.testing.assert_allclose(bc.predict_proba(Q, P), booster.predict_proba(bc.features(Q, P)),
                                           rtol=0, atol=1e-9)
        assert bc.n_iter_ == booster.n_iter_ == 100


def test_bc_the_previous_mode_decides_where_the_pose_cannot(alternating):
    bc = BCPolicy(random_state=0).fit(alternating)
    pose = [1.0, 0.5, 0.3]
    assert bc.predict([pose, pose], [HS, LS]).tolist() == [LS, HS]
    knn = KNNPolicy(max_distance=None).fit(alternating)
    assert knn.predict([pose]).tolist() in ([LS], [HS])  # a pose-only classifier gives one answer for both


def test_bc_heading_is_periodic():
    """Turning left (HF) is demonstrated facing just below +π, walking straight facing 0: θ = −π is the same
    heading as +π, though in raw radians it lies beyond the straight-walking poses."""
    rng = np.random.default_rng(5)
    facing_back = _blob(rng, (0.0, 0.0, 0.0), 60, spread=(0.1, 0.1, 0.01))
    facing_back[:, 2] = rng.uniform(2.6, math.pi - 0.01, 60)
    facing_ahead = _blob(rng, (0.0, 0.0, 0.0), 60, spread=(0.1, 0.1, 0.5))
    bc = BCPolicy(random_state=0, periodic=HEXAPOD_PERIODIC).fit([_demo((facing_back, HF), (facing_ahead, HS))])
    both = [[0.0, 0.0, math.pi], [0.0, 0.0, -math.pi]]
    assert bc.predict(both, HF).tolist() == [HF, HF]
    np.testing.assert_allclose(*bc.predict_proba(both, HF), atol=1e-12)


def test_bc_one_demonstrated_mode_is_always_commanded():
    bc = BCPolicy()
    assert bc.fit([(np.random.default_rng(6).normal(size=(5, 3)), np.full(5, LS))]) is bc
    assert bc.n_iter_ == 0 and bc.classes_.tolist() == [LS] and bc.previous_modes_.tolist() == [HS, LS]
    assert bc.predict([[9.0, 9.0, 0.0]], HS).tolist() == [LS]
    assert bc.predict_proba([[9.0, 9.0, 0.0]], LS).tolist() == [[1.0]]
    restored = BCPolicy.from_dict(_through_msgpack(bc.to_dict()))
    assert restored.predict_proba([[0.0, 0.0, 0.0]], HS).tolist() == [[1.0]]


def test_bc_never_calls_for_help(bc_three_regions):
    bc = bc_three_regions
    far = [[50.0, -40.0, 2.0], [-30.0, 80.0, -1.0]]
    assert set(bc.predict(far, HS).tolist()) <= set(bc.classes_.tolist())


@pytest.mark.parametrize(
    "params, demos, match",
    [
        ({"max_iter": 0}, None, "max_iter"),
        ({"learning_rate": 0.0}, None, "learning_rate"),
        ({"max_leaf_nodes": 1}, None, "max_leaf_nodes"),
        ({"min_samples_leaf": 0}, None, "min_samples_leaf"),
        ({"l2_regularization": -1.0}, None, "l2_regularization"),
        ({"initial_mode": HELP}, None, "initial_mode"),
        ({"initial_mode": 7}, None, "initial_mode"),
        ({"random_state": 1.5}, None, "random_state"),
        ({}, [(np.zeros((2, 3)), np.array([HS, HELP]))], "call for help"),
        ({}, [(np.zeros((2, 3)), np.array([HS, 7]))], r"walking modes .* command \[7\]"),
        ({}, [], "at least one"),
    ],
)
def test_bc_rejects_bad_input(params, demos, match):
    demos = demos if demos is not None else [(np.zeros((3, 3)), np.array([HS, HS, HF]))]
    with pytest.raises(ValueError, match=match):
        BCPolicy(**params).fit(demos)


def test_bc_rejects_bad_queries(bc_three_regions):
    bc = bc_three_regions
    with pytest.raises(ValueError, match=r"previous modes \[6\] are none the policy can be in"):
        bc.predict([[0.0, 0.0, 0.0]], 6)
    with pytest.raises(ValueError, match="one integer mode code or 2"):
        bc.predict([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], [HS, HS, HS])
    with pytest.raises(ValueError, match="integer mode code"):
        bc.predict([[0.0, 0.0, 0.0]], 1.0)
    with pytest.raises(ValueError, match="NaN"):
        bc.predict([[np.nan, 0.0, 0.0]], HS)


def test_bc_round_trips_through_msgpack(three_regions, alternating):
    X = np.random.default_rng(8).uniform([-1, -1, -np.pi], [3, 2, np.pi], size=(200, 3))
    for demos in (three_regions, alternating):
        bc = BCPolicy(learning_rate=0.2, initial_mode=LS, random_state=3).fit(demos)
        restored = BCPolicy.from_dict(_through_msgpack(bc.to_dict()))
        assert type(restored) is BCPolicy and restored.to_dict() == bc.to_dict()
        previous = np.resize(bc.previous_modes_, len(X))
        assert np.array_equal(restored.predict_proba(X, previous), bc.predict_proba(X, previous))
        assert np.array_equal(restored.predict(X, previous), bc.predict(X, previous))


def _first_split(data: dict) -> int:
    return next(i for i, left in enumerate(data["trees"]["left"]) if left >= 0)


def _in_trees(edit):
    return lambda d: edit(d["trees"], _first_split(d))


@pytest.mark.parametrize(
    "mangle, match",
    [
        (lambda d: d.update(kind="KNNPolicy"), "not a BCPolicy dict"),
        (lambda d: d.update(version=99), "version"),
        (lambda d: d.pop("baseline"), "malformed"),
        (lambda d: d["params"].update(depth=3), "malformed"),
        (lambda d: d["params"].update(learning_rate=-0.1), "learning_rate"),
        (lambda d: d["params"].update(initial_mode=HELP), "initial_mode"),
        (lambda d: d.update(classes=[HS, 7, HF]), "walking mode codes"),
        (lambda d: d.update(classes=[HF, HS, LS, LF]), "increasing order"),
        (lambda d: d.update(classes=[HS, HS, LS, LF]), "distinct"),
        (lambda d: d.update(classes=[HS, 2.0, LS, LF]), "integer mode codes"),
        (lambda d: d.update(feature_mean=d["feature_mean"][:-1]), "feature_mean and feature_scale must be 8"),
        (lambda d: d["feature_scale"].__setitem__(0, 0.0), "scales positive"),
        (lambda d: d["feature_mean"].__setitem__(0, float("nan")), "finite"),
        (lambda d: d.update(n_samples=0), "n_samples"),
        (lambda d: d.update(n_iter=101), "n_iter"),
        (lambda d: d.update(baseline=d["baseline"][:2]), "baseline must hold 4 scores for 4 modes"),
        (lambda d: d["trees"].pop("value"), "trees must hold exactly"),
        (lambda d: d["trees"].update(roots=d["trees"]["roots"][:-1]), "trees need 400 roots"),
        (lambda d: d["trees"]["roots"].__setitem__(1, 0), "increasing"),
        (lambda d: d["trees"]["value"].pop(), "every node array needs"),
        (_in_trees(lambda t, i: t["threshold"].__setitem__(i, float("inf"))), "threshold must hold finite"),
        (_in_trees(lambda t, i: t["left"].__setitem__(i, i)), "children must come after it"),  # a loop
        (_in_trees(lambda t, i: t["right"].__setitem__(i, t["roots"][1] + 1)), "in its own tree"),
        (_in_trees(lambda t, i: t["right"].__setitem__(i, -1)), "-1 for both at a leaf"),
        (_in_trees(lambda t, i: t["feature"].__setitem__(i, 8)), "feature must be one of the 8"),
        (_in_trees(lambda t, i: t["left"].__setitem__(i, 0.5)), "trees left must be a list of integers"),
        (_in_trees(lambda t, i: t["left"].__setitem__(i, 2**64 - 1)), "malformed"),
    ],
)
def test_bc_from_dict_rejects_malformed_data(bc_three_regions, mangle, match):
    data = _through_msgpack(bc_three_regions.to_dict())
    mangle(data)
    with pytest.raises(ValueError, match=match):
        BCPolicy.from_dict(data)


def test_unmeasured_rows_train_nothing_but_keep_the_previous_mode_of_the_next_row():
    Z = np.column_stack([np.linspace(0, 1, 8), np.zeros(8), np.zeros(8)])
    C = np.array([HS, HS, LS, LS, HS, HS, LS, LS])
    holed = Z.copy()
    holed[2] = np.nan  # a step without measurement
    assert len(KNNPolicy().fit([(holed, C)]).poses_) == 7
    GMMPolicy(random_state=0).fit([(holed, C)])
    bc = BCPolicy(random_state=0).fit([(holed, C)])
    assert bc.n_samples_ == 7
    X, y, previous = _pairs([(holed, C)])
    np.testing.assert_array_equal(y, np.delete(C, 2))
    np.testing.assert_array_equal(previous, [HS, HS, LS, LS, HS, HS, LS])  # row 3 still follows row 2's LS
    with pytest.raises(ValueError, match="inf"):
        _pairs([(np.where(np.isnan(holed), np.inf, holed), C)])


# ---------------------------------------------------------------- states of any dimension


@pytest.fixture(scope="module")
def eight_dims():
    """Two modes in two regions of an 8-dimensional state (a Gymnasium task's observation), no periodic one."""
    rng = np.random.default_rng(11)
    return [_demo((rng.normal(0.0, 0.1, (40, 8)), HS), (rng.normal(1.0, 0.1, (40, 8)), HF)) for _ in range(2)]


@pytest.mark.parametrize("cls", [KNNPolicy, GMMPolicy, BCPolicy])
def test_a_baseline_reads_the_states_dimension_from_its_data(cls, eight_dims):
    policy = cls(random_state=0) if cls is not KNNPolicy else cls()
    policy.fit(eight_dims)
    assert policy.n_features_in_ == 8 and policy.periodic_ == {}
    queries = np.array([np.full(8, 0.05), np.full(8, 0.95)])
    predict = (lambda p, X: p.predict(X, HS)) if cls is BCPolicy else (lambda p, X: p.predict(X))
    assert predict(policy, queries).tolist() == [HS, HF]
    restored = cls.from_dict(_through_msgpack(policy.to_dict()))
    assert restored.n_features_in_ == 8
    np.testing.assert_array_equal(predict(restored, queries), predict(policy, queries))
    with pytest.raises(ValueError, match=r"\(n, 8\)"):
        predict(policy, [[0.0, 0.0, 0.0]])


@pytest.mark.parametrize("cls", [KNNPolicy, GMMPolicy, BCPolicy])
def test_a_periodic_dimension_must_be_one_of_the_states(cls, eight_dims):
    with pytest.raises(ValueError, match="periodic dimension 8 is no dimension of the 8-dimensional state"):
        cls(periodic={8: (-math.pi, math.pi)}).fit(eight_dims)


def _version_1(data: dict) -> dict:
    """A version-2 dict of a hexapod baseline as version 1 wrote it: no periodic, one heading per GMM mode, BC
    without n_features_in."""
    data = copy.deepcopy(data)
    data["version"] = 1
    del data["params"]["periodic"]
    data.pop("n_features_in", None)
    if "heading_offset" in data:
        data["heading_offset"] = [row[0] for row in data["heading_offset"]]
    return data


@pytest.mark.parametrize("cls", [KNNPolicy, GMMPolicy, BCPolicy])
def test_a_version_1_baseline_loads_as_the_hexapods(cls, three_regions):
    policy = (cls() if cls is KNNPolicy else cls(random_state=0))
    policy.periodic = HEXAPOD_PERIODIC
    policy.fit(three_regions)
    old = cls.from_dict(_through_msgpack(_version_1(policy.to_dict())))
    assert old.periodic_ == HEXAPOD_PERIODIC and old.n_features_in_ == 3
    X = np.random.default_rng(9).uniform([-1, -1, -np.pi], [3, 2, np.pi], size=(100, 3))
    if cls is BCPolicy:
        np.testing.assert_array_equal(old.predict_proba(X, HS), policy.predict_proba(X, HS))
    else:
        np.testing.assert_array_equal(old.predict_proba(X), policy.predict_proba(X))
    with pytest.raises(ValueError, match="version-1 .* has no periodic"):
        cls.from_dict(_through_msgpack({**_version_1(policy.to_dict()), "params": policy.to_dict()["params"]}))
