"""Learning laws on the designed model: convergence, safeguards, saturation handling."""

import numpy as np
import pytest

from trms_rt.config import IlcConfig
from trms_rt.control.design import free_response, linear_model
from trms_rt.control.ilc import design_ilc, ilc_update, initial_state, learning_map, model_inverse_feedforward

N = 150


@pytest.fixture(scope="module")
def model():
    return linear_model((2.0, 4.0), (3.0, 4.0), 0.1)


def _reference(n):
    t = np.arange(n + 1) * 0.1
    r = np.where((t > 2.0) & (t < 9.0), 0.3, -0.2)
    return np.column_stack([np.convolve(r, np.ones(15) / 15, "same")] * 2)


def _run_on_model(d, model, state, trials, z0=np.zeros(4)):
    """Trials on the designed model itself (the nominal case): y = free + G μ."""
    r = _reference(d.n)
    out = []
    for _ in range(trials):
        free = free_response(model, z0, d.n)
        y = np.zeros((d.n + 1, 2))
        y[0] = model.C @ z0
        for a in range(2):
            y[1:, a] = free[:, a] + d.lifted[a] @ state.feedforward[:, a]
        e = r - y
        state, res = ilc_update(d, state, e, np.zeros((d.n, 2), bool), True)
        out.append(float(np.sqrt(np.mean(e[1:] ** 2))))
    return out, state


# properties of the laws themselves: every sample weighted, the same Δμ penalty on both axes
# (the shipped tuning ignores the yaw error of the first seconds, see config/trms.yaml)
PLAIN = {"learn_after_s": (0.0, 0.0), "change_weight": (1e-4, 1e-4)}


def test_norm_optimal_decreases_error_monotonically(model):
    d = design_ilc(IlcConfig(law="norm_optimal", q_filter_s=(0.0, 0.0), reject_margin=10.0, **PLAIN), model, N)
    errs, _ = _run_on_model(d, model, initial_state(np.zeros((N, 2))), 12)
    assert all(b < a for a, b in zip(errs, errs[1:])), errs
    assert errs[-1] < 0.05 * errs[0]


def test_p_type_converges_eventually(model):
    d = design_ilc(
        IlcConfig(
            law="p_type",
            learning_gain=(100.0, 100.0),
            q_filter_s=(0.0, 0.0),
            reject_margin=1e9,
            feedforward_limit=(1e6, 1e6),
            **PLAIN,
        ),
        model,
        20,
    )
    errs, _ = _run_on_model(d, model, initial_state(np.zeros((20, 2))), 200)
    assert errs[-1] < 1e-3 * errs[0]


def test_learning_map_contracts_with_q_filter(model):
    d = design_ilc(IlcConfig(q_filter_s=(0.3, 0.3)), model, N)
    for a in range(2):
        assert np.linalg.norm(learning_map(d, a), 2) < 1.0


def test_worse_trial_is_rejected_and_best_kept(model):
    d = design_ilc(IlcConfig(reject_margin=0.05), model, N)
    good = np.full((N + 1, 2), 0.01)
    st, r1 = ilc_update(d, initial_state(np.zeros((N, 2))), good, np.zeros((N, 2), bool), True)
    assert r1.accepted
    best = st.best_feedforward.copy()
    st2, r2 = ilc_update(d, st, good * 3, np.zeros((N, 2), bool), True)
    assert not r2.accepted and "best" in r2.reason
    assert np.array_equal(st2.feedforward, best)
    assert st2.step_scale == pytest.approx(0.5)


def test_unusable_trial_not_learned(model):
    d = design_ilc(IlcConfig(), model, N)
    st0 = initial_state(np.ones((N, 2)))
    st, res = ilc_update(d, st0, np.full((N + 1, 2), 0.2), np.zeros((N, 2), bool), False, "overruns")
    assert not res.accepted and res.reason == "overruns"
    assert np.array_equal(st.feedforward, st0.best_feedforward)


def test_saturated_samples_are_not_updated(model):
    d = design_ilc(IlcConfig(q_filter_s=(0.0, 0.0)), model, N)
    sat = np.zeros((N, 2), bool)
    sat[40:60, 0] = True
    st, _ = ilc_update(d, initial_state(np.zeros((N, 2))), np.full((N + 1, 2), 0.1), sat, True)
    assert np.all(st.feedforward[40:60, 0] == 0.0)
    assert np.any(st.feedforward[40:60, 1] != 0.0)


def test_feedforward_is_bounded(model):
    d = design_ilc(IlcConfig(feedforward_limit=(0.5, 0.5), q_filter_s=(0.0, 0.0)), model, N)
    st, _ = ilc_update(d, initial_state(np.zeros((N, 2))), np.full((N + 1, 2), 5.0), np.zeros((N, 2), bool), True)
    assert np.max(np.abs(st.feedforward)) <= 0.5


def test_model_inverse_holds_a_constant():
    r = np.full((101, 2), 0.4)
    mu = model_inverse_feedforward(r, 0.01, 10, (2.0, 4.0), (3.0, 4.0))
    assert mu.shape == (10, 2)
    assert np.allclose(mu, [[0.8, 1.6]] * 10)


def test_the_update_history_is_bounded(shipped_config):
    from trms_rt.control.design import linear_model
    from trms_rt.control.ilc import HISTORY_LENGTH, design_ilc, ilc_update, initial_state

    model = linear_model(shipped_config.control.gamma1, shipped_config.control.gamma2, shipped_config.ilc.period_s)
    d = design_ilc(shipped_config.ilc, model, 30)
    state = initial_state(np.zeros((30, 2)))
    err = np.full((30, 2), 0.01)
    for _ in range(HISTORY_LENGTH + 20):
        state, _ = ilc_update(d, state, err, np.zeros((30, 2), dtype=bool), True)
    assert len(state.history) == HISTORY_LENGTH and state.trials_learned >= 1


def test_a_split_q_filter_moves_nothing_of_the_update_across_the_step(model):
    from trms_rt.control.design import q_filter_matrix
    from trms_rt.control.ilc import shifted_error

    split = design_ilc(IlcConfig(q_filter_s=(1.0, 1.0), q_filter_steps="split"), model, N, ((75,), (75,)))
    across = design_ilc(IlcConfig(q_filter_s=(1.0, 1.0)), model, N, ((75,), (75,)))
    err = np.zeros((N + 1, 2))
    err[76:90] = 0.1  # error only after the step at outer sample 75
    mu = {}
    for name, d in (("split", split), ("across", across)):
        st, res = ilc_update(d, initial_state(np.zeros((N, 2))), err, np.zeros((N, 2), bool), True)
        assert res.accepted
        mu[name] = st.feedforward
    for a in range(2):
        delta = split.learning_matrices[a] @ shifted_error(split, err)[:, a]  # the law's own reach, before Q
        assert np.allclose(mu["split"][:75, a], q_filter_matrix(75, 10.0) @ delta[:75])  # filtered on its side only
        assert np.allclose(mu["split"][75:, a], q_filter_matrix(N - 75, 10.0) @ delta[75:])
        assert not np.allclose(mu["across"][:75, a], mu["split"][:75, a])
        assert np.linalg.norm(learning_map(split, a), 2) < 1.0


def test_learning_settings_that_overflow_are_refused_by_name(model, make_config):
    """ilc.error_weight 1e308 passed the schema; the update was 'accepted' and the next trial faulted."""
    import dataclasses

    from trms_rt.config import validate
    from trms_rt.errors import DesignError

    for key, value in (("error_weight", 1e308), ("change_weight", [1e-300, 1e-300]), ("learning_gain", [1e300, 1])):
        _, errors = validate({"ilc": {key: value}})
        assert any(f"ilc.{key}" in e for e in errors), (key, errors)
    with pytest.raises(DesignError, match="ilc.error_weight"):
        design_ilc(dataclasses.replace(IlcConfig(), error_weight=1e308), model, N)
    d = design_ilc(dataclasses.replace(IlcConfig(law="p_type"), learning_gain=(1e308, 1e308)), model, N)
    st0 = initial_state(np.zeros((N, 2)))
    st, res = ilc_update(d, st0, np.full((N + 1, 2), 10.0), np.zeros((N, 2), bool), True)
    assert not res.accepted and "ilc.learning_gain" in res.reason
    assert np.all(np.isfinite(st.feedforward))
