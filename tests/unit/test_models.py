"""Hybrid state/mode models (paper §3.2.2): conditionals, sampling, Bayes mode model, pairing, serialisation."""

import msgpack
import numpy as np
import pytest
from scipy import stats

from shared.density import cv_kernel_bandwidth
from shared.models import PARAM_NAMES, HybridModel, KernelMixture, ModeModel, StateModel, decode_params, encode_params

SPEED = {1: 0.25, 2: 0.05}  # displacement per step in each mode


def switching_demos(n_demos=6, steps=60, noise=0.002, seed=0, slow_zone=(2.0, 3.0)):
    """1-D robot that the operator slows (mode 2) inside ``slow_zone``; C[t] is decided at Z[t]."""
    rng = np.random.default_rng(seed)
    demos = []
    for _ in range(n_demos):
        x, Z, C = rng.uniform(0, 0.1), [], []
        for _ in range(steps):
            m = 2 if slow_zone[0] <= x <= slow_zone[1] else 1
            Z.append([x])
            C.append(m)
            x += SPEED[m] + rng.normal(0, noise)
        demos.append((np.array(Z), np.array(C)))
    return demos


@pytest.fixture(scope="module")
def model():
    return HybridModel(bandwidth=0.03, nu=0.01).fit(switching_demos())


def test_conditional_density_integrates_to_one_for_each_mode_and_state(model):
    grid = np.linspace(-1.0, 12.0, 26001)[:, None]
    step = grid[1, 0] - grid[0, 0]
    for m in (1, 2):
        for x0 in (0.3, 2.5, 4.0, 20.0):  # 20 is far outside the data: the ratio must stay well defined
            p = model.state.density(grid, np.full_like(grid, x0), m)
            assert np.all(np.isfinite(p)) and np.all(p >= 0)
            if x0 < 12:
                assert p.sum() * step == pytest.approx(1.0, abs=1e-3)


def test_state_model_is_paired_with_the_mode_that_drove_the_move(model):
    """p(x'|x, m) must peak at x + speed(m), including for x where the operator just switched."""
    grid = np.linspace(0, 5, 5001)[:, None]
    Z, C = switching_demos()[0]
    switches = np.flatnonzero(np.diff(C)) + 1  # steps where the command changed
    for t in sorted({1, 5, *switches, *(switches + 1)}):
        x0, m = Z[t, 0], C[t]
        p = model.state.density(grid, np.full_like(grid, x0), m)
        assert grid[np.argmax(p), 0] == pytest.approx(x0 + SPEED[m], abs=0.05)
        # No second bump at the other mode's displacement (what mis-paired switching steps would create).
        other = 1 + (m == 1)
        assert model.state.density(np.array([[x0 + SPEED[other]]]), np.array([[x0]]), m)[0] < 0.05 * p.max()


def test_sampling_matches_the_conditional_density(model):
    rng = np.random.default_rng(1)
    x0 = 1.2
    draws = model.state.sample(np.full((4000, 1), x0), 1, rng)[:, 0]
    grid = np.linspace(0, 3, 30001)
    pdf = model.state.density(grid[:, None], np.full((len(grid), 1), x0), 1)
    cdf = np.cumsum(pdf) * (grid[1] - grid[0])
    result = stats.kstest(draws, lambda v: np.interp(v, grid, cdf))
    assert result.pvalue > 0.01
    # Per-row mode labels sample each row from its own mode.
    mixed = model.state.sample(np.array([[1.2], [2.4]]), np.array([1, 2]), rng)[:, 0] - [1.2, 2.4]
    assert mixed[0] == pytest.approx(SPEED[1], abs=0.1)
    assert mixed[1] == pytest.approx(SPEED[2], abs=0.1)


def test_mode_model_recovers_the_switching_rule(model):
    xs = np.array([[0.5], [1.5], [2.3], [2.7], [3.6], [4.5]])
    truth = np.array([1, 1, 2, 2, 1, 1])
    for previous in (1, 2):
        p = model.mode.proba(xs, previous)
        assert p.shape == (len(xs), 2)
        np.testing.assert_allclose(p.sum(axis=1), 1.0)
        assert np.all(p >= 0)
    # From the slow mode the operator stays slow inside the zone and speeds up after it.
    np.testing.assert_array_equal(model.modes_[np.argmax(model.mode.proba(xs[2:], 2), axis=1)], truth[2:])
    # From the fast mode it stays fast before the zone (it enters mode 2 only at the zone's start).
    np.testing.assert_array_equal(model.modes_[np.argmax(model.mode.proba(xs[:2], 1), axis=1)], truth[:2])
    assert model.mode.proba(np.array([[2.02]]), 1)[0, 1] > 0.5


def test_transition_counts_and_unobserved_pairs_get_zero():
    demos = [(np.array([[0.0], [1.0], [2.0], [3.0]]), np.array([1, 1, 2, 2]))]
    model = HybridModel(bandwidth=0.3).fit(demos, modes=[1, 2, 3])
    # Decisions: (1 -> 1) at Z[1], (1 -> 2) at Z[2], (2 -> 2) at Z[3]: single-sample pairs still work.
    np.testing.assert_allclose(model.mode.transition_, [[0.5, 0.5, 0], [0, 1, 0], [0, 0, 0]])
    p = model.mode.proba(np.array([[1.0], [2.0]]), 1)
    assert p[:, 2].max() == 0.0  # mode 3 is never commanded
    assert p[0, 0] > 0.99 and p[1, 1] > 0.99
    assert np.all(model.mode.proba(np.array([[2.5]]), 2)[:, 1] == 1.0)  # 2 -> 1 never observed
    # Mode 3 was never a previous mode: the pooled state-only rule applies, rows still sum to 1.
    np.testing.assert_allclose(model.mode.proba(np.array([[1.0], [3.0]]), 3).sum(axis=1), 1.0)


def test_periodic_yaw_wraps_in_state_and_mode_models():
    rng = np.random.default_rng(3)
    Z = [[np.pi - 0.3]]
    for _ in range(200):
        Z.append([(Z[-1][0] + 0.1 + rng.normal(0, 0.005) + np.pi) % (2 * np.pi) - np.pi])
    Z = np.array(Z)
    model = HybridModel(bandwidth=0.05, periodic={0: (-np.pi, np.pi)}).fit([(Z, np.ones(len(Z), int))])
    x = np.array([[np.pi - 0.05]])
    assert model.state.density(np.array([[-np.pi + 0.05]]), x, 1)[0] > 3.0  # across the cut
    grid = np.linspace(-np.pi, np.pi, 20001, endpoint=False)[:, None]
    p = model.state.density(grid, np.repeat(x, len(grid), axis=0), 1)
    assert p.sum() * (grid[1, 0] - grid[0, 0]) == pytest.approx(1.0, abs=1e-3)
    draws = model.state.sample(np.repeat(x, 500, axis=0), 1, rng)
    assert np.all((draws >= -np.pi) & (draws < np.pi))


def test_metadata_reports_per_density_sizes(model):
    meta = model.metadata_["densities"]
    assert set(meta) == {"state/1", "state/2", "mode/1->1", "mode/1->2", "mode/2->1", "mode/2->2"}
    for entry in meta.values():
        assert 1 <= entry["components"] <= entry["n_samples"]
        assert entry["sigma"] >= 0 and entry["fit_seconds"] >= 0
    assert meta["state/1"]["n_samples"] + meta["state/2"]["n_samples"] == 6 * 59
    assert meta["state/1"]["components"] < meta["state/1"]["n_samples"]  # the LP gives sparse mixtures


def test_round_trip_gives_identical_predictions(model):
    clone = HybridModel.from_bytes(model.to_bytes())
    xs = np.linspace(0, 5, 50)[:, None]
    np.testing.assert_array_equal(clone.mode.proba(xs, 1), model.mode.proba(xs, 1))
    np.testing.assert_array_equal(clone.state.density(xs + 0.2, xs, 1), model.state.density(xs + 0.2, xs, 1))
    np.testing.assert_array_equal(
        clone.state.sample(xs, 2, np.random.default_rng(5)), model.state.sample(xs, 2, np.random.default_rng(5))
    )
    assert clone.metadata_ == model.metadata_


def _tamper(blob, edit):
    payload = msgpack.unpackb(blob, raw=False, strict_map_key=False)
    edit(payload)
    return msgpack.packb(payload, use_bin_type=True)


def _set_weights(payload, values):
    raw = payload["state"][0][1]["weights"]
    raw["data"] = np.asarray(values, dtype="<f8").tobytes()
    raw["shape"] = [len(values)]


@pytest.mark.parametrize(
    "corrupt, message",
    [
        (lambda b: b[: len(b) // 2], "msgpack"),
        (lambda b: b"\x00" + b[1:], "blob"),
        (lambda b: _tamper(b, lambda p: p.update(version=99)), "version"),
        (lambda b: _tamper(b, lambda p: p.update(schema="other")), "blob"),
        (lambda b: _tamper(b, lambda p: p["state"][0][1]["centers"].update(shape=[3, 7])), "shape"),
        (lambda b: _tamper(b, lambda p: p["state"][0][1]["centers"].update(dtype="|O")), "dtype"),
        (lambda b: _tamper(b, lambda p: p["mode"].pop("pairs")), "malformed"),
    ],
)
def test_corrupted_blobs_are_refused(model, corrupt, message):
    with pytest.raises(ValueError, match=message):
        HybridModel.from_bytes(corrupt(model.to_bytes()))


def test_invalid_numbers_in_blob_are_refused(model):
    blob = model.to_bytes()
    n = model.state.mixtures_[1].n_components
    with pytest.raises(ValueError, match="sum to 1"):
        HybridModel.from_bytes(_tamper(blob, lambda p: _set_weights(p, np.full(n, 0.5))))
    with pytest.raises(ValueError, match="NaN"):
        HybridModel.from_bytes(_tamper(blob, lambda p: _set_weights(p, [np.nan] * n)))


def test_oversized_blob_is_refused(model):
    blob = model.to_bytes()
    with pytest.raises(ValueError, match="cap"):
        HybridModel.from_bytes(blob, max_bytes=len(blob) - 1)
    with pytest.raises(ValueError, match="bytes"):
        HybridModel.from_bytes("not bytes")


@pytest.mark.parametrize(
    "demos, kwargs, message",
    [
        ([(np.array([[0.0], [np.inf], [1.0]]), np.array([1, 1, 1]))], {}, "inf"),
        ([(np.array([[0.0, 0.0], [np.nan, 1.0], [1.0, 1.0]]), np.array([1, 1, 1]))], {}, "NaN in every dimension"),
        ([(np.array([[0.0], [np.nan], [np.nan]]), np.array([1, 1, 1]))], {}, "no move"),
        ([(np.zeros((3, 1)), np.ones(3, int)), (np.zeros((3, 2)), np.ones(3, int))], {}, "dimensions"),
        ([(np.zeros((3, 1)), np.array([1, 2, 7]))], {"modes": [1, 2]}, "not in modes"),
        ([(np.zeros((3, 1)), np.array([1, -1, 1]))], {}, "reserved"),
        ([(np.zeros((3, 1)), np.ones(2, int))], {}, "observations must be"),
        ([(np.zeros((1, 1)), np.ones(1, int))], {}, "no move"),
        ([], {}, "at least one"),
        ([(np.zeros((3, 1)), np.array([1.5, 1, 1]))], {}, "integers"),
    ],
)
def test_bad_demonstrations_raise_and_leave_nothing_half_fitted(demos, kwargs, message):
    model = HybridModel(bandwidth=0.1)
    with pytest.raises(ValueError, match=message):
        model.fit(demos, **kwargs)
    assert not hasattr(model, "state") and not hasattr(model, "modes_")


def test_bad_queries_raise(model):
    with pytest.raises(ValueError, match="shape"):
        model.state.density(np.zeros((3, 2)), np.zeros((3, 2)), 1)
    with pytest.raises(ValueError, match="no state model"):
        model.state.density(np.zeros((1, 1)), np.zeros((1, 1)), 5)
    with pytest.raises(ValueError, match="unknown mode"):
        model.mode.proba(np.zeros((1, 1)), 9)
    with pytest.raises(ValueError, match="NaN"):
        model.mode.proba(np.array([[np.inf]]), 1)
    with pytest.raises(ValueError, match="bandwidth"):
        HybridModel(bandwidth=-1).fit(switching_demos(n_demos=1, steps=5))


def test_progress_reports_every_density():
    calls = []
    HybridModel(bandwidth=0.05).fit(switching_demos(n_demos=2, steps=30), progress=lambda d, t: calls.append((d, t)))
    assert calls[-1][0] == calls[-1][1] and [d for d, _ in calls] == list(range(1, len(calls) + 1))


def without_fit_times(model: HybridModel) -> dict:
    """The model's blob as data, less the fit times (which no two fits share)."""
    payload = msgpack.unpackb(model.to_bytes())
    for meta in payload["metadata"]["densities"].values():
        del meta["fit_seconds"]
    return payload


def test_the_density_fits_may_run_through_any_map_with_the_same_model():
    calls = []

    def out_of_order(function, *iterables):  # as a pool would: all at once, finishing in any order
        tasks = list(zip(*iterables))
        calls.append(len(tasks))
        done = {i: function(*task) for i, task in reversed(list(enumerate(tasks)))}
        return [done[i] for i in range(len(tasks))]

    demos = switching_demos(n_demos=2, steps=30)
    plain = HybridModel(bandwidth=0.05).fit(demos)
    mapped = HybridModel(bandwidth=0.05).fit(demos, map_fits=out_of_order)
    assert calls == [len(plain.metadata_["densities"])] and calls[0] > 2
    assert without_fit_times(mapped) == without_fit_times(plain)


def test_cross_validated_bandwidth_is_recorded():
    """Each density big enough gets its own cross-validated width; the small ones take the pooled choice."""
    from shared.models import MIN_CV_SAMPLES

    model = HybridModel(bandwidth="cv").fit(switching_demos(n_demos=3, steps=40))
    pooled = {"state": np.array(model.metadata_["bandwidth_state"]), "mode": np.array(model.metadata_["bandwidth_mode"])}
    assert pooled["state"].shape == (2,) and pooled["mode"].shape == (1,)
    own_widths = []
    for name, meta in model.metadata_["densities"].items():
        kind = name.split("/")[0]
        mixture = model.state.mixtures_[int(name[6:])] if kind == "state" else model.mode.mixtures_[
            tuple(int(v) for v in name[5:].split("->"))
        ]
        np.testing.assert_allclose(mixture.bandwidth, meta["bandwidth"])
        if meta["n_samples"] < MIN_CV_SAMPLES:
            np.testing.assert_allclose(meta["bandwidth"], pooled[kind])
        else:
            own_widths.append(tuple(meta["bandwidth"]))
    assert len(own_widths) >= 3 and len(set(own_widths)) == len(own_widths)  # chosen per density


def test_initial_mode_adds_the_first_decision_of_each_demonstration():
    demos = [(np.array([[0.0], [1.0], [2.0], [3.0]]), np.array([2, 2, 1, 1]))]
    without = HybridModel(bandwidth=0.3).fit(demos)
    with_start = HybridModel(bandwidth=0.3, initial_mode=1).fit(demos)
    assert without.mode.counts_.sum() == 3 and with_start.mode.counts_.sum() == 4
    # The first command (2, issued at x=0 from the resting mode 1) is now a 1 -> 2 decision at x=0.
    assert with_start.mode.proba(np.array([[0.0]]), 1)[0, 1] > 0.99
    with pytest.raises(ValueError, match="initial_mode"):
        HybridModel(bandwidth=0.3, initial_mode=5).fit(demos)
    with pytest.raises(ValueError, match="initial_mode"):
        HybridModel(bandwidth=0.3, initial_mode=True).fit(demos)
    assert HybridModel.from_bytes(with_start.to_bytes()).initial_mode == 1


def test_mode_pooling_mixes_in_the_decision_rule_of_all_previous_modes():
    demos = switching_demos(n_demos=3, steps=40)
    xs = np.linspace(0.5, 4.5, 9)[:, None]
    paper = HybridModel(bandwidth=0.05).fit(demos, modes=[1, 2, 3])
    pooled = HybridModel(bandwidth=0.05, mode_pooling=1.0).fit(demos, modes=[1, 2, 3])
    half = HybridModel(bandwidth=0.05, mode_pooling=0.5).fit(demos, modes=[1, 2, 3])
    # λ = 1 ignores the previous mode: every row equals the rule for a previous mode never seen (3).
    rule = paper.mode.proba(xs, 3)
    for previous in (1, 2, 3):
        np.testing.assert_allclose(pooled.mode.proba(xs, previous), rule, atol=1e-12)
        np.testing.assert_allclose(
            half.mode.proba(xs, previous), 0.5 * paper.mode.proba(xs, previous) + 0.5 * rule, atol=1e-12
        )
    assert not np.allclose(paper.mode.proba(xs, 1), paper.mode.proba(xs, 2))  # λ = 0 keeps the paper's split
    clone = HybridModel.from_bytes(half.to_bytes())
    assert clone.mode.pooling_ == 0.5
    np.testing.assert_array_equal(clone.mode.proba(xs, 1), half.mode.proba(xs, 1))
    with pytest.raises(ValueError, match="mode_pooling"):
        HybridModel.from_bytes(_tamper(half.to_bytes(), lambda p: p["hyper"].update(mode_pooling=2)))
    with pytest.raises(ValueError, match="mode_pooling"):
        HybridModel(bandwidth=0.05, mode_pooling=-0.1).fit(demos)


def test_kernel_mode_density_keeps_every_decision_pose_and_survives_the_blob():
    demos = switching_demos(n_demos=3, steps=40)
    lp = HybridModel(bandwidth=0.05, nu=1.0).fit(demos)
    kernel = HybridModel(bandwidth=0.05, nu=1.0, mode_density="kernel").fit(demos)
    for pair, mix in kernel.mode.mixtures_.items():
        poses = np.concatenate([Z[1:][(C[:-1] == pair[0]) & (C[1:] == pair[1])] for Z, C in demos])
        np.testing.assert_array_equal(np.sort(mix.centers, axis=0), np.sort(poses, axis=0))
        np.testing.assert_allclose(mix.weights, 1.0 / len(poses))
        assert kernel.metadata_["densities"][f"mode/{pair[0]}->{pair[1]}"]["sigma"] is None
    assert sum(m.n_components for m in lp.mode.mixtures_.values()) < sum(
        m.n_components for m in kernel.mode.mixtures_.values())
    for m in lp.state.mixtures_:  # the state model is Eq. 9 either way
        np.testing.assert_array_equal(kernel.state.mixtures_[m].weights, lp.state.mixtures_[m].weights)
    clone = HybridModel.from_bytes(kernel.to_bytes())
    assert clone.mode_density == "kernel"
    xs = np.linspace(0.5, 4.5, 9)[:, None]
    np.testing.assert_array_equal(clone.mode.proba(xs, 1), kernel.mode.proba(xs, 1))
    with pytest.raises(ValueError, match="missing.*mode_density"):
        HybridModel.from_bytes(_tamper(lp.to_bytes(), lambda p: p["hyper"].pop("mode_density")))
    with pytest.raises(ValueError, match="mode_density"):
        HybridModel.from_bytes(_tamper(kernel.to_bytes(), lambda p: p["hyper"].update(mode_density="knn")))
    with pytest.raises(ValueError, match="mode_density"):
        HybridModel(bandwidth=0.05, mode_density="parzen").fit(demos)



def test_kernel_mode_density_with_cv_widths_chooses_them_for_equal_weight_mixtures():
    demos = switching_demos(n_demos=4, steps=50)
    model = HybridModel(bandwidth="cv", nu=1.0, mode_density="kernel").fit(demos)
    pooled = np.concatenate([Z[1:] for Z, _ in demos])
    np.testing.assert_allclose(model.metadata_["bandwidth_mode"], cv_kernel_bandwidth(pooled))
    for name, density in model.metadata_["densities"].items():
        if name.startswith("mode/"):
            assert density["components"] == density["n_samples"]
    xs = np.array([[0.5], [2.5], [4.0]])
    assert np.argmax(model.mode.proba(xs, 1), axis=1).tolist() == [0, 1, 0]  # fast, slow zone, fast


# ---------------------------------------------------------------------------------------------- parameters and parts


def test_parameters_are_the_constructor_keywords_and_fit_only_learns(model):
    fresh = HybridModel(bandwidth=0.03, nu=0.01)
    assert list(fresh.get_params()) == list(PARAM_NAMES)
    assert PARAM_NAMES == ("bandwidth", "nu", "solver", "periodic", "mode_pooling", "mode_density", "initial_mode",
                           "state_moves")
    assert not [name for name in vars(fresh) if name.endswith("_")]  # __init__ only stores
    assert model.get_params() == fresh.get_params()  # fit leaves the parameters as given
    clone = HybridModel(**model.get_params())
    assert clone.get_params() == model.get_params() and not hasattr(clone, "modes_")


def test_encoded_parameters_round_trip_and_name_what_is_wrong():
    params = {**HybridModel().get_params(), "bandwidth": np.array([0.1, 0.2]), "periodic": {1: (0, 2 * np.pi)},
              "initial_mode": np.int64(2)}
    encoded = encode_params(params)
    assert encoded == {"bandwidth": [0.1, 0.2], "nu": 0.01, "solver": "auto",
                       "periodic": [{"dim": 1, "low": 0.0, "high": 2 * np.pi}], "mode_pooling": 0.0,
                       "mode_density": "lp", "initial_mode": 2, "state_moves": "absolute"}
    assert all(type(v) in (float, int) for v in (*encoded["bandwidth"], encoded["initial_mode"]))
    assert encode_params(decode_params(encoded)) == encoded
    assert encode_params(HybridModel().get_params())["periodic"] == []
    assert decode_params(encode_params(HybridModel().get_params())) == HybridModel().get_params()
    for change, message in [
        ({"nu": 0.0}, r"nu must be a number in \(0, 1\], got 0.0"),
        ({"nu": True}, "nu must be a number"),
        ({"mode_pooling": float("nan")}, "mode_pooling must be a number in"),
        ({"bandwidth": "scott"}, "bandwidth must be"),
        ({"bandwidth": [0.1, float("inf")]}, "bandwidth must be"),
        ({"bandwidth": []}, "bandwidth must be"),
        ({"solver": "simplex"}, "solver must be one of"),
        ({"initial_mode": -1}, "initial_mode must be None or a mode code"),
        ({"initial_mode": 1.0}, "initial_mode must be None or a mode code"),
        ({"periodic": {0: (1.0, 1.0)}}, "periodic dimension 0 needs finite bounds low < high"),
        ({"periodic": {-1: (0.0, 1.0)}}, "periodic dimension -1 must be a non-negative integer"),
        ({"periodic": {3: (0.0, 1.0)}}, r"periodic dimension 3 has no bandwidth \(bandwidth has 2 values\)"),
        ({"bandwidth": 7.0, "periodic": {0: (-np.pi, np.pi)}},
         "bandwidth 7.0 of periodic dimension 0 exceeds its period"),
    ]:
        with pytest.raises(ValueError, match=message):
            encode_params({**params, **change})
    with pytest.raises(ValueError, match=r"unknown \['epochs'\], missing \['initial_mode'\]"):
        encode_params({**{k: v for k, v in params.items() if k != "initial_mode"}, "epochs": 3})
    with pytest.raises(ValueError, match="periodic entries must be"):
        decode_params({**encoded, "periodic": [{"dim": 1, "lo": 0.0, "high": 1.0}]})
    with pytest.raises(ValueError, match="names dimension 1 twice"):
        decode_params({**encoded, "periodic": encoded["periodic"] * 2})


def _parts(modes=(1, 2), n_dims=1, periodic=None, pooling=0.0):
    one = np.ones(1)
    state = {m: KernelMixture(np.zeros((1, 2 * n_dims)), one, np.full(2 * n_dims, 0.1), {}) for m in modes}
    pairs = {(l, m): KernelMixture(np.zeros((1, n_dims)), one, np.full(n_dims, 0.1), {}) for l in modes for m in modes}
    counts = np.ones((len(modes), len(modes)))
    return StateModel(state, n_dims, periodic or {}), ModeModel(np.array(modes), counts, pairs, n_dims, pooling=pooling)


def test_from_parts_assembles_a_fitted_model_that_travels():
    state, mode = _parts()
    model = HybridModel.from_parts(state=state, mode=mode, metadata={"note": "hand-made"}, bandwidth=0.1,
                                   initial_mode=2)
    assert model.modes_.tolist() == [1, 2] and model.n_dims_ == 1 and model.periodic_ == {}
    assert model.state is state and model.mode is mode and model.initial_mode == 2
    clone = HybridModel.from_bytes(model.to_bytes())
    assert clone.get_params() == model.get_params() and clone.metadata_ == {"note": "hand-made"}
    xs = np.linspace(-1, 1, 5)[:, None]
    np.testing.assert_array_equal(clone.mode.proba(xs, 1), model.mode.proba(xs, 1))


@pytest.mark.parametrize(
    "parts, params, message",
    [
        (dict(n_dims=2), {"bandwidth": [0.1]}, "bandwidth must be a scalar, 'cv' or an array of 2 values"),
        ({}, {"bandwidth": [0.1, 0.1]}, "array of 1 values"),
        ({}, {"initial_mode": 3}, r"initial_mode 3 is not one of the modes \[1, 2\]"),
        ({}, {"periodic": {0: (0.0, 1.0)}}, "periodic dimensions"),
        (dict(periodic={0: (0.0, 1.0)}), {}, "periodic dimensions"),
        ({}, {"periodic": {1: (0.0, 1.0)}}, "outside the state's 1 dimensions"),
        (dict(pooling=0.5), {}, "pooling 0.5 differs from mode_pooling=0.0"),
        ({}, {"mode_density": "parzen"}, "mode_density"),
        ({}, {"epochs": 3}, "unknown model parameter"),
    ],
)
def test_from_parts_refuses_parts_that_disagree(parts, params, message):
    state, mode = _parts(**parts)
    with pytest.raises(ValueError, match=message):
        HybridModel.from_parts(state=state, mode=mode, **{"bandwidth": 0.1, **params})


def test_from_parts_refuses_parts_of_different_models():
    state, _ = _parts(modes=(1, 2, 3))
    _, mode = _parts(modes=(1, 2))
    with pytest.raises(ValueError, match="not all among the mode model's"):
        HybridModel.from_parts(state=state, mode=mode, bandwidth=0.1)
    state, _ = _parts(n_dims=2)
    with pytest.raises(ValueError, match="the state model has 2 dimensions, the mode model 1"):
        HybridModel.from_parts(state=state, mode=mode, bandwidth=0.1)


def _as_version_1(payload):
    """What ``to_bytes`` wrote before the parameters moved into "hyper": periodic on top, initial_mode (and the
    rest of the parameters) in the metadata, hyper without mode_pooling/mode_density in the oldest blobs."""
    hyper = payload["hyper"]
    payload["version"] = 1
    payload["periodic"] = [[p["dim"], p["low"], p["high"]] for p in hyper.pop("periodic")]
    payload["metadata"].update(initial_mode=hyper.pop("initial_mode"), nu=hyper["nu"], bandwidth=hyper["bandwidth"])
    hyper.pop("mode_pooling"), hyper.pop("mode_density")


def test_version_1_blobs_still_load():
    demos = [(np.array([[0.0], [1.0], [2.0], [3.0]]), np.array([2, 2, 1, 1]))]
    model = HybridModel(bandwidth=0.3, periodic={0: (-4.0, 4.0)}, initial_mode=1).fit(demos)
    old = HybridModel.from_bytes(_tamper(model.to_bytes(), _as_version_1))
    assert old.get_params() == {**model.get_params(), "periodic": {0: (-4.0, 4.0)}}
    assert old.metadata_ == model.metadata_  # the parameters copied into the old metadata are dropped
    xs = np.linspace(-3, 3, 7)[:, None]
    np.testing.assert_array_equal(old.mode.proba(xs, 1), model.mode.proba(xs, 1))
    assert msgpack.unpackb(old.to_bytes())["version"] == 2


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda p: p.update(modes=[1.0, 2]), "modes must be an integer mode code"),
        (lambda p: p.update(modes=[1, 1]), "modes must be distinct"),
        (lambda p: p["state"].append(p["state"][0]), "names mode 1 twice"),
        (lambda p: p["mode"]["pairs"].pop(), "do not match the observed transitions"),
        (lambda p: p["hyper"].update(initial_mode=7), "initial_mode 7 is not one of the modes"),
        (lambda p: p["hyper"].update(nu=float("nan")), "nu must be a number"),
        (lambda p: p["metadata"].update(fit=float("inf")), "metadata.fit contains NaN or inf"),
        (lambda p: p.update(n_dims=True), "n_dims must be a positive integer"),
    ],
)
def test_blob_decoding_is_strict(model, edit, message):
    with pytest.raises(ValueError, match=message):
        HybridModel.from_bytes(_tamper(model.to_bytes(), edit))


def test_steps_without_measurement_train_nothing_around_them_but_keep_the_mode_sequence():
    rng = np.random.default_rng(0)
    Z = np.cumsum(rng.normal(0.1, 0.01, (40, 1)), axis=0)
    C = np.where(np.arange(40) < 20, 1, 2)
    holes = Z.copy()
    holes[[5, 21, 30]] = np.nan
    full = HybridModel(bandwidth=0.05, initial_mode=1).fit([(Z, C)])
    gappy = HybridModel(bandwidth=0.05, initial_mode=1).fit([(holes, C)])
    assert gappy.metadata_["n_observations"] == 37
    # moves out of and into each hole are lost (2 per hole), decisions at the holes too
    assert gappy.metadata_["densities"]["state/1"]["n_samples"] == full.metadata_["densities"]["state/1"]["n_samples"] - 2
    assert gappy.metadata_["densities"]["state/2"]["n_samples"] == full.metadata_["densities"]["state/2"]["n_samples"] - 4
    assert gappy.mode.counts_.sum() == full.mode.counts_.sum() - 3
    # the switch 1 -> 2 at t = 20 is still a decision (its previous mode is known though pose 21 is missing)
    assert gappy.mode.counts_[0, 1] == full.mode.counts_[0, 1] == 1


def test_displacement_moves_predict_the_demonstrated_move_from_where_the_state_is():
    # one mode moving +0.2 per step; demonstrated on a coarse grid of start points
    rng = np.random.default_rng(1)
    Z = np.concatenate([np.arange(0.0, 4.0, 0.2) + 0.0001 * rng.standard_normal(20)])[:, None]
    demos = [(Z, np.ones(len(Z), int))]
    absolute = HybridModel(bandwidth=0.05, nu=0.01).fit(demos)
    moves = HybridModel(bandwidth=0.05, nu=0.01, state_moves="displacement").fit(demos)
    between = np.full((4000, 1), 1.1)  # halfway between two demonstrated starts
    predicted = {name: m.state.sample(between, 1, np.random.default_rng(0)).mean() for name, m in
                 (("absolute", absolute), ("displacement", moves))}
    assert abs(predicted["displacement"] - 1.3) < 0.01
    assert abs(predicted["absolute"] - 1.3) > 0.03  # snaps to the end poses of the neighbouring starts
    # the density is the same mixture of moves: it integrates to one and peaks at x + 0.2
    grid = np.linspace(0.5, 2.0, 3001)[:, None]
    density = moves.state.density(grid, np.full_like(grid, 1.1), 1)
    assert abs(np.trapezoid(density, grid[:, 0]) - 1.0) < 1e-3 and abs(grid[np.argmax(density), 0] - 1.3) < 0.01
    assert HybridModel.from_bytes(moves.to_bytes()).state.moves_ == "displacement"


def test_displacement_moves_wrap_periodic_dimensions():
    Z = np.array([[3.0], [3.1], [-3.08], [-2.98], [-2.88]])  # crossing ±π by +0.1 per step
    model = HybridModel(bandwidth=0.02, nu=0.01, periodic={0: (-np.pi, np.pi)}, state_moves="displacement")
    model.fit([(Z, np.ones(5, int))])
    sample = model.state.sample(np.full((500, 1), 3.12), 1, np.random.default_rng(0))
    moved = (sample[:, 0] - 3.12 + np.pi) % (2 * np.pi) - np.pi
    assert abs(np.median(moved) - 0.1) < 0.02 and np.all((-np.pi <= sample) & (sample < np.pi))
