"""The price of a cost given as a Python callable (``final_cost=`` / ``stage_cost=``)
against the same cost declared by weights, measured side by side in one run: a
cold-started ``SqpPolicy.decide`` (reset, then decide) through a 3 -> 32 -> 32 -> 2 tanh
pendulum model, horizons 1 and 10, the final cost given both ways; and the decisions'
largest difference. Run (after ``cargo build && bash python/test.sh``):

    target/python/bin/python benches/baseline/python_callable_cost.py [--calls 300]
"""

from __future__ import annotations

import argparse
import sys
import pathlib
import tempfile
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "python" / "tests"))
import suffice  # noqa: E402
from test_control import TORQUE, learned  # noqa: E402

W = np.array([10.0, 1.0])


def final(s):
    s = np.asarray(s)
    return float(W @ s**2), list(2 * W * s), np.diag(2 * W).tolist()


def per_call(ctrl, state, calls):
    start = time.perf_counter()
    for _ in range(calls):
        ctrl.reset()
        d = ctrl.decide(state)
    return (time.perf_counter() - start) / calls, d


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--calls", type=int, default=300)
    calls = ap.parse_args().calls
    with tempfile.TemporaryDirectory() as tmp:
        model = learned(pathlib.Path(tmp))
    common = dict(reference=[0.0, 0.0], state_weight=[1.0, 0.1], action_weight=[0.01], increment=True)
    print("| T | declared, µs/decision | callable final cost, µs/decision | ratio | largest plan difference |")
    print("|---|---|---|---|---|")
    for horizon in (1, 10):
        declared = suffice.SqpPolicy(model, horizon, [-TORQUE], [TORQUE], final_weight=list(W), **common)
        given = suffice.SqpPolicy(
            model, horizon, [-TORQUE], [TORQUE], final_weight=[0.0, 0.0], final_cost=final, **common
        )
        state = [0.2, 0.0]
        per_call(declared, state, 10), per_call(given, state, 10)  # warm-up
        a, da = per_call(declared, state, calls)
        b, db = per_call(given, state, calls)
        diff = float(np.max(np.abs(np.asarray(da["plan"]) - np.asarray(db["plan"]))))
        print(f"| {horizon} | {a * 1e6:.1f} | {b * 1e6:.1f} | {b / a:.2f} | {diff:.1e} |")


if __name__ == "__main__":
    main()
