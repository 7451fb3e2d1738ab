"""SqpPolicy from Python: a pendulum held upright in a closed loop through a model
learned from NumPy arrays, every decision within its bounds and solved to its KKT
tolerance; refusals by name."""

from __future__ import annotations

import math

import numpy as np
import pytest

import suffice

DT, GRAVITY, FRICTION, TORQUE = 0.05, 9.81, 0.1, 3.0


def pendulum(s, u):
    """One Euler step of θ'' = g sin θ − b ω + u (θ = 0 upright, unstable)."""
    th, om = s
    return np.array([th + DT * om, om + DT * (GRAVITY * math.sin(th) - FRICTION * om + u)])


def learned(tmp_path, standardize=False):
    rng = np.random.default_rng(0)
    s = np.column_stack([rng.uniform(-1, 1, 4000), rng.uniform(-3, 3, 4000)])
    a = rng.uniform(-TORQUE, TORQUE, (4000, 1))
    f = np.array([pendulum(x, u[0]) - x for x, u in zip(s, a)])
    spec = {
        "name": "pendulum",
        "data": {"kind": "given", "held_out": 0.1},
        "model": {"hidden": [32, 32], "activation": "tanh", "standardize": standardize},
        "problem": {"objective": {"function": {"kind": "squared_error"}}},
        "solver": {"primal": {"kind": "adam", "lr": 3e-3}, "batch_size": 128, "steps": 3000, "seed": 1},
        "outputs": {"plot": False},
    }
    return suffice.train(spec, out=tmp_path / "model", state=s, action=a, target=f).model


def policy(model, **extra):
    settings = dict(
        reference=[0.0, 0.0], state_weight=[1.0, 0.1], action_weight=[0.01], final_weight=[10.0, 1.0],
        increment=True,
    )
    settings.update(extra)
    return suffice.SqpPolicy(model, 15, [-TORQUE], [TORQUE], **settings)


@pytest.mark.parametrize("standardize", [False, True])
def test_a_learned_pendulum_is_held_upright_in_a_closed_loop(tmp_path, standardize):
    # Standardised, the controller plans through the network with its statistics folded in.
    model = learned(tmp_path, standardize)
    ctrl = policy(model, state_lower=[-math.inf, -2.5], state_upper=[math.inf, 2.5])
    assert ctrl.horizon == 15
    s, converged, lost = np.array([0.2, 0.0]), 0, np.array([0.2, 0.0])
    for _ in range(60):
        d = ctrl.decide(list(s))
        u = d["action"][0]
        assert -TORQUE <= u <= TORQUE and len(d["plan"]) == 15
        if d["status"]["outcome"] == "converged":
            converged += 1
            kkt = d["status"]["kkt"]
            assert max(kkt.values()) <= 1e-6, kkt
        s = pendulum(s, u)
        lost = pendulum(lost, 0.0)
    assert abs(s[0]) < 0.05 and abs(s[1]) < 0.2, s  # upright and nearly still
    assert abs(lost[0]) > 1.0  # without control it falls
    assert converged >= 50, converged
    # A new episode forgets the warm start: the first decision is the same as before.
    ctrl.reset()
    first = ctrl.decide([0.2, 0.0])
    ctrl.reset()
    assert ctrl.decide([0.2, 0.0])["plan"] == first["plan"]


def test_control_arguments_are_refused_by_name(tmp_path):
    model = learned(tmp_path)
    with pytest.raises(suffice.SufficeError, match=r"state_weight\[1\]`: must be finite and ≥ 0"):
        policy(model, state_weight=[1.0, -1.0])
    with pytest.raises(suffice.SufficeError, match=r"reference: the model's state has 2"):
        policy(model, reference=[0.0])
    with pytest.raises(suffice.SufficeError, match=r"state_lower\[0\]"):
        policy(model, state_lower=[1.0, -1.0], state_upper=[0.0, 1.0])
    with pytest.raises(suffice.SufficeError, match=r"lower: the model's actions have 1"):
        suffice.SqpPolicy(model, 10, [-1.0, -1.0], [1.0, 1.0], reference=[0, 0],
                          state_weight=[1, 1], action_weight=[1], final_weight=[1, 1])
    ctrl = policy(model)
    with pytest.raises(suffice.SufficeError, match=r"state: expected 2 values, got 3"):
        ctrl.decide([0.0, 0.0, 0.0])


def test_algorithm_2_holds_the_learned_pendulum_too(tmp_path):
    """HorizonPolicy (the paper's primal-dual controller) on SqpPolicy's problem: its
    first decision solved to the KKT tolerance at SQP's cost (1.0264 both, measured),
    every action within its bounds, the pendulum upright at the end."""
    model = learned(tmp_path)
    settings = dict(
        reference=[0.0, 0.0], state_weight=[1.0, 0.1], action_weight=[0.01], final_weight=[10.0, 1.0],
        increment=True,
    )
    ctrl = suffice.HorizonPolicy(
        model, 15, [-TORQUE], [TORQUE], lr=0.2, iterations=1000, stop_when_solved=True, **settings
    )
    assert ctrl.horizon == 15
    sqp = suffice.SqpPolicy(model, 15, [-TORQUE], [TORQUE], **settings).decide([0.2, 0.0])
    first = ctrl.decide([0.2, 0.0])
    assert first["status"]["outcome"] == "converged", first["status"]
    assert abs(first["cost"] - sqp["cost"]) <= 1e-6 * sqp["cost"], (first["cost"], sqp["cost"])
    ctrl.reset()
    s = np.array([0.2, 0.0])
    for _ in range(60):
        d = ctrl.decide(list(s))
        u = d["action"][0]
        assert -TORQUE <= u <= TORQUE and len(d["plan"]) == 15
        s = pendulum(s, u)
    assert abs(s[0]) < 0.05 and abs(s[1]) < 0.2, s
    with pytest.raises(suffice.SufficeError, match=r"step: `newton` is neither"):
        suffice.HorizonPolicy(model, 15, [-TORQUE], [TORQUE], step="newton", **settings)


def test_the_one_step_controller_solves_the_one_step_problem_sqp_solves(tmp_path):
    """ActionSolver (Algorithm 2) and SqpPolicy at T = 1 on the same problem: the next
    state's cost and a lower bound on its angular velocity (active from the first and
    third states, where full negative torque would break it; the torque bound binds from
    the second)."""
    model = learned(tmp_path)
    common = dict(reference=[0.0, 0.0], action_weight=[0.01], increment=True)
    one = suffice.ActionSolver(
        model, [-TORQUE], [TORQUE], weight=[1.0, 10.0], state_lower=[-math.inf, 0.47],
        lr=0.2, dual_lr=1.0, iterations=3000, stop_when_solved=True, **common,
    )
    sqp = suffice.SqpPolicy(
        model, 1, [-TORQUE], [TORQUE], state_weight=[0.0, 0.0], final_weight=[1.0, 10.0],
        final_lower=[-math.inf, 0.47], final_upper=[math.inf, math.inf], **common,
    )
    active = 0
    for s in ([0.2, 0.5], [0.1, 0.6], [0.0, 0.55]):
        a, b = one.decide(s), sqp.decide(s)
        assert len(a["plan"]) == 1 and a["status"]["outcome"] == "converged", a["status"]
        assert b["status"]["outcome"] == "converged", b["status"]
        assert abs(a["action"][0] - b["action"][0]) < 1e-4, (s, a["action"], b["action"])
        assert abs(a["cost"] - b["cost"]) < 1e-5, (a["cost"], b["cost"])
        # The predicted next angular velocity keeps its bound, which binds where the
        # action is inside its own.
        nxt = np.asarray(s) + model.predict(np.array([s]), np.array([a["action"]]))[0]
        assert nxt[1] >= 0.47 - 1e-4, nxt
        if abs(a["action"][0]) < TORQUE - 1e-3:
            assert abs(nxt[1] - 0.47) < 1e-3, nxt
            active += 1
    assert active == 2, active
    with pytest.raises(suffice.SufficeError, match="reference"):
        suffice.ActionSolver(model, [-TORQUE], [TORQUE], reference=[0.0], weight=[1.0], action_weight=[0.01])


def test_python_callables_add_costs_as_the_declared_ones_do(tmp_path):
    """The slower path: a final cost given as a callable, (value, gradient, Hessian),
    decides as the same cost declared by weights; a stage cost likewise (Algorithm 2
    reads no Hessian, so it may be left out); the callable's own exception reaches the
    caller; a wrong gradient is refused by name."""
    model = learned(tmp_path)
    w = np.array([10.0, 1.0])

    def final(s):
        s = np.asarray(s)
        return float(w @ s**2), list(2 * w * s), np.diag(2 * w).tolist()

    declared = policy(model)
    given = policy(model, final_weight=[0.0, 0.0], final_cost=final)
    for s in ([0.2, 0.0], [-0.3, 0.5]):
        a, b = declared.decide(s), given.decide(s)
        assert b["status"]["outcome"] == "converged", b["status"]
        np.testing.assert_allclose(b["plan"], a["plan"], atol=1e-9)
        assert abs(a["cost"] - b["cost"]) < 1e-9
    calls = []

    def stage(t, s, a):
        calls.append(t)
        s = np.asarray(s)
        q = np.array([1.0, 0.1])
        return float(q @ s**2), list(2 * q * s) + [0.0]

    settings = dict(lr=0.2, iterations=300)
    a = suffice.HorizonPolicy(model, 5, [-TORQUE], [TORQUE], reference=[0.0, 0.0],
                              state_weight=[1.0, 0.1], action_weight=[0.01],
                              final_weight=[10.0, 1.0], increment=True, **settings)
    b = suffice.HorizonPolicy(model, 5, [-TORQUE], [TORQUE], reference=[0.0, 0.0],
                              state_weight=[0.0, 0.0], action_weight=[0.01],
                              final_weight=[10.0, 1.0], increment=True, stage_cost=stage, **settings)
    da, db = a.decide([0.2, 0.0]), b.decide([0.2, 0.0])
    np.testing.assert_allclose(db["plan"], da["plan"], atol=1e-9)
    assert sorted(set(calls)) == [0, 1, 2, 3, 4]

    def broken(s):
        raise ValueError("my cost is broken")

    with pytest.raises(ValueError, match="my cost is broken"):
        policy(model, final_cost=broken).decide([0.2, 0.0])
    with pytest.raises(suffice.SufficeError, match="final_cost.*gradient of 3 values for 2"):
        policy(model, final_cost=lambda s: (0.0, [0.0, 0.0, 0.0])).decide([0.2, 0.0])
    with pytest.raises(suffice.SufficeError, match="final_cost: expected a callable"):
        policy(model, final_cost=3)
