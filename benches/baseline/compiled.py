"""The training step of benches/throughput.rs compiled two ways: torch.compile (inductor)
and jax.jit (XLA CPU). The same step as torch_bench.py's train_throughput: an
8 -> 128 -> 128 -> 3 PReLU MLP, the mean squared error as the objective, the mean error
norm <= 0.1 as one constraint, Adam 1e-3 on the weights, projected dual ascent (rate 0.01)
on the multiplier, batches taken in order from a shuffled 16 384-row set.

Prints a JSON object: {"torch_compile_256": samples/s, "torch_compile_4096": ...,
"jax_jit_256": ..., "jax_jit_4096": ...}. Threads: THREADS (env var, default 1), through
torch.set_num_threads and XLA's CPU flags (set before jax is imported).
Run through benches/baseline/run.sh; `--scaling`: the widths, batches and constraint
counts of benches/baseline/scaling.sh.
"""
import json
import os
import sys
import time

threads = int(os.environ.get("THREADS", "1"))
os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "")
    + f" --xla_cpu_multi_thread_eigen={'true' if threads > 1 else 'false'}"
    + f" intra_op_parallelism_threads={threads}"
)
ROWS, EPS, DUAL_LR, LR = 16384, 0.1, 0.01, 1e-3


def timed(step, batch, steps, rounds=1):
    """Samples/s: the best of `rounds` rounds of `steps` steps (the machine's slow spells
    only ever lower a round; the Rust bench and torch_bench.py time theirs the same way)."""
    for i in range(20):  # compiles, then warms up
        step(i)
    best = 0.0
    for r in range(rounds):
        t = time.perf_counter()
        for i in range(steps):
            step(20 + r * steps + i)
        step.sync()
        best = max(best, steps * batch / (time.perf_counter() - t))
    return best


def torch_compile(batch, steps, rounds=1):
    import torch

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Linear(8, 128), torch.nn.PReLU(128),
        torch.nn.Linear(128, 128), torch.nn.PReLU(128),
        torch.nn.Linear(128, 3),
    )
    opt = torch.optim.Adam(net.parameters(), lr=LR)
    x = torch.rand(ROWS, 8) * 2 - 1
    y = torch.rand(ROWS, 3) * 2 - 1
    perm = torch.randperm(ROWS)
    lam = torch.zeros(())

    @torch.compile
    def loss_of(xb, yb, lam):
        err = net(xb) - yb
        objective = (err ** 2).sum(1).mean()
        constraint = (err.pow(2).sum(1) + 1e-12).sqrt().mean()
        return objective + lam * (constraint - EPS), constraint.detach()

    @torch.compile
    def opt_step():
        opt.step()

    def step(i):
        nonlocal lam
        start = (i * batch) % ROWS
        idx = perm[start:start + batch]
        loss, constraint = loss_of(x[idx], y[idx], lam)
        opt.zero_grad(set_to_none=False)
        loss.backward()
        opt_step()
        # The multiplier stays a tensor: no read back per step.
        lam = torch.clamp(lam + DUAL_LR * (constraint - EPS), min=0.0)

    step.sync = lambda: float(lam)
    return timed(step, batch, steps, rounds)


def jax_jit(batch, steps, width=128, k=1, rounds=1):
    import jax
    import jax.numpy as jnp

    key = jax.random.PRNGKey(0)
    keys = jax.random.split(key, 6)
    # k constraints: the same error norm under tolerances 0.1, 0.11, ... (as the Rust bench).
    eps = EPS + 0.01 * jnp.arange(k)

    def linear(kk, n_in, n_out):
        bound = 1.0 / n_in ** 0.5
        kw, kb = jax.random.split(kk)
        return (jax.random.uniform(kw, (n_in, n_out), minval=-bound, maxval=bound),
                jax.random.uniform(kb, (n_out,), minval=-bound, maxval=bound))

    params = {
        "l1": linear(keys[0], 8, width), "a1": jnp.full((width,), 0.25),
        "l2": linear(keys[1], width, width), "a2": jnp.full((width,), 0.25),
        "l3": linear(keys[2], width, 3),
    }
    x = jax.random.uniform(keys[3], (ROWS, 8), minval=-1.0, maxval=1.0)
    y = jax.random.uniform(keys[4], (ROWS, 3), minval=-1.0, maxval=1.0)
    perm = jax.random.permutation(keys[5], ROWS)

    def forward(p, xb):
        prelu = lambda h, a: jnp.where(h > 0, h, a * h)
        h = prelu(xb @ p["l1"][0] + p["l1"][1], p["a1"])
        h = prelu(h @ p["l2"][0] + p["l2"][1], p["a2"])
        return h @ p["l3"][0] + p["l3"][1]

    def loss_fn(p, xb, yb, lam):
        err = forward(p, xb) - yb
        objective = jnp.mean(jnp.sum(err ** 2, 1))
        constraint = jnp.mean(jnp.sqrt(jnp.sum(err ** 2, 1) + 1e-12))
        return objective + jnp.sum(lam * (constraint - eps)), constraint

    zeros = jax.tree_util.tree_map(jnp.zeros_like, params)
    state = (params, zeros, zeros, jnp.zeros(()), jnp.zeros((k,)))

    @jax.jit
    def step_fn(state, i):
        p, m, v, t, lam = state
        start = (i * batch) % ROWS
        idx = jax.lax.dynamic_slice(perm, (start,), (batch,))
        (_, constraint), g = jax.value_and_grad(loss_fn, has_aux=True)(p, x[idx], y[idx], lam)
        t = t + 1
        b1, b2 = 0.9, 0.999
        m = jax.tree_util.tree_map(lambda m, g: b1 * m + (1 - b1) * g, m, g)
        v = jax.tree_util.tree_map(lambda v, g: b2 * v + (1 - b2) * g * g, v, g)
        c1, c2 = 1 - b1 ** t, 1 - b2 ** t
        p = jax.tree_util.tree_map(
            lambda p, m, v: p - LR * (m / c1) / (jnp.sqrt(v / c2) + 1e-8), p, m, v)
        lam = jnp.maximum(0.0, lam + DUAL_LR * (constraint - eps))
        return (p, m, v, t, lam)

    def step(i):
        nonlocal state
        state = step_fn(state, i)

    step.sync = lambda: jax.block_until_ready(state)
    return timed(step, batch, steps, rounds)


def scaling():
    """jax.jit over widths and batches, and with 1, 10, 100 constraints: the keys of the
    Rust bench's target/suffice/scaling.json."""
    out = {}
    for batch in (64, 256, 1024, 4096, 16384):
        for width in (64, 128, 256):
            steps = min(400, max(20, 200_000 // max(1, batch * width // 64)))
            out[f"w{width}_b{batch}"] = jax_jit(batch, steps, width)
    for k in (1, 10, 100):
        out[f"k{k}_step_us"] = 256 / jax_jit(256, 400, 128, k) * 1e6
    print(json.dumps(out))


def main():
    if "--scaling" in sys.argv:
        return scaling()
    out = {}
    for name, run in (("torch_compile", torch_compile), ("jax_jit", jax_jit)):
        # The Rust bench's rounds: 5 of 400 steps at batch 256, 5 of 40 at 4096.
        for batch, steps in ((256, 400), (4096, 40)):
            try:
                out[f"{name}_{batch}"] = run(batch, steps, rounds=5)
            except Exception as e:  # a missing package or compiler: say so, go on
                print(f"{name} at batch {batch}: {e}", file=sys.stderr)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
