"""The Python binding's overhead, each figure measured side by side in one run:

1. ``Model.predict`` on one row, called from Python, against the same work timed inside
   Rust (rows to a tensor, the forward pass, back to the host), and a cold-started
   ``SqpPolicy.decide`` (horizons 1 and 10, a 3 -> 32 -> 32 -> 2 tanh network) against the same
   decision timed inside Rust: the difference per call. Issue #40's bound: at most 20 µs.
2. Training samples/s of ``suffice.train`` against ``suffice train`` (the binary) on the
   same spec, in interleaved rounds (which side runs first alternates by round): the
   ratio per round and its median. The bound: at least 0.97.

Both sides are the builds ``python/test.sh`` makes (the dev profile: dependencies
optimised, the crate's own code at opt-level 1), so the ratio is the binding's cost, not
a profile's. Run (after ``cargo build && bash python/test.sh``):

    target/python/bin/python benches/baseline/python_overhead.py [--rounds 5] [--steps 2000]
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import statistics
import subprocess
import tempfile
import time

import numpy as np

import suffice

ROOT = pathlib.Path(__file__).resolve().parents[2]


def spec_copy(folder: pathlib.Path, steps: int) -> pathlib.Path:
    """constraints/normalized_error.toml (the paper's network, batch 256) with `steps`."""
    text = (ROOT / "constraints" / "normalized_error.toml").read_text()
    lines = [f"steps = {steps}" if line.startswith("steps = ") else line for line in text.splitlines()]
    path = folder / "bench.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def per_call(f, calls: int) -> float:
    start = time.perf_counter()
    for _ in range(calls):
        f()
    return (time.perf_counter() - start) / calls


def median_interval(values, level=0.95):
    """The distribution-free interval for the median: order statistics k and n + 1 − k,
    k the largest with P(Binomial(n, 1/2) < k) ≤ (1 − level)/2; with its exact coverage."""
    x, n = sorted(values), len(values)
    tail = lambda k: sum(math.comb(n, i) for i in range(k)) / 2**n  # noqa: E731
    ks = [k for k in range(1, n // 2 + 1) if tail(k) <= (1 - level) / 2]
    if not ks:
        return None, None, None
    k = max(ks)
    return x[k - 1], x[n - k], 1 - 2 * tail(k)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--calls", type=int, default=20000)
    args = ap.parse_args()
    binary = ROOT / "target" / "debug" / "suffice"
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        spec = spec_copy(tmp, args.steps)
        ratios, py_rates, cli_rates = [], [], []
        run = None
        for r in range(args.rounds):
            cli_out = tmp / f"cli{r}"

            def cli_run():
                subprocess.run([binary, "--quiet", "train", spec, "--out", cli_out], check=False)
                return json.loads((cli_out / "report.json").read_text())["report"]["samples_per_second"]

            # The order alternates by round, so neither side always runs first.
            if r % 2 == 0:
                cli = cli_run()
                run = suffice.train(spec, out=tmp / f"py{r}")
            else:
                run = suffice.train(spec, out=tmp / f"py{r}")
                cli = cli_run()
            py = run.report["samples_per_second"]
            cli_rates.append(cli)
            py_rates.append(py)
            ratios.append(py / cli)
            print(f"round {r + 1}: training samples/s  python {py:,.0f}  cli {cli:,.0f}  ratio {py / cli:.3f}")
        model = run.model
        widths = model.columns
        s = np.zeros((1, len(widths["state"])), dtype=np.float32)
        a = np.zeros((1, len(widths["action"])), dtype=np.float32)
        python, rust = [], []
        for _ in range(args.rounds):
            python.append(per_call(lambda: model.predict(s, a), args.calls))
            rust.append(model._time_predict(s, a, args.calls))
        py_us, rust_us = statistics.median(python) * 1e6, statistics.median(rust) * 1e6
        # A decision: SqpPolicy through a 3 -> 32 -> 32 -> 2 tanh network, cold-started.
        rng = np.random.default_rng(0)
        xs, us = rng.uniform(-1, 1, (2000, 2)), rng.uniform(-1, 1, (2000, 1))
        fs = np.column_stack([0.1 * xs[:, 1], 0.1 * (np.sin(xs[:, 0]) + us[:, 0])])
        small = {
            "name": "bench_decide",
            "data": {"kind": "given"},
            "model": {"hidden": [32, 32], "activation": "tanh"},
            "problem": {"objective": {"function": {"kind": "squared_error"}}},
            "solver": {"primal": {"kind": "adam", "lr": 3e-3}, "batch_size": 128, "steps": 500},
            "outputs": {"plot": False},
        }
        net = suffice.train(small, out=tmp / "decide", state=xs, action=us, target=fs).model
        state = [0.3, 0.0]
        calls = max(args.calls // 100, 50)
        decisions = {}
        for horizon in (1, 10):
            ctrl = suffice.SqpPolicy(
                net, horizon, [-1.0], [1.0], reference=[0.0, 0.0], state_weight=[1.0, 0.1],
                action_weight=[0.01], final_weight=[10.0, 1.0], increment=True,
            )

            def decide():
                ctrl.reset()
                ctrl.decide(state)

            py_d, rust_d = [], []
            for _ in range(args.rounds):
                py_d.append(per_call(decide, calls))
                rust_d.append(ctrl._time_decide(state, calls))
            decisions[horizon] = (statistics.median(py_d) * 1e6, statistics.median(rust_d) * 1e6)
    print(f"training from Python: median ratio {statistics.median(ratios):.3f} of the CLI's samples/s "
          f"(rounds {min(ratios):.3f}-{max(ratios):.3f}; bound >= 0.97)")
    lo, hi, level = median_interval(ratios)
    if lo is not None:
        print(f"training ratio: the median's {level:.1%} sign-test interval {lo:.3f}-{hi:.3f} "
              f"({'meets' if lo >= 0.97 else 'does not establish'} the bound >= 0.97)")
    print(f"predict, one row: {py_us:.2f} us from Python, {rust_us:.2f} us inside Rust, "
          f"overhead {py_us - rust_us:.2f} us per call (medians of {args.rounds} x {args.calls} calls; bound <= 20 us)")
    for horizon, (pyd_us, rustd_us) in decisions.items():
        print(f"decide, cold start, T = {horizon}: {pyd_us:.1f} us from Python, {rustd_us:.1f} us inside Rust, "
              f"overhead {pyd_us - rustd_us:.2f} us per call (medians of {args.rounds} x {calls} calls; bound <= 20 us)")

if __name__ == "__main__":
    main()
