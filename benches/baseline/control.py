"""The horizon decisions of `cargo bench --bench control`, solved by the tools a robotics
user would pick instead: CasADi + IPOPT (exact Hessian by CasADi's AD; warm-started from
the plan the crate's second-order solver started from, as users run it; interpreted and
JIT-compiled to C), and Algorithm 2's loop under `jax.jit` (f64, the same Adam, dual step
and stop-when-solved KKT test as the crate's `HorizonPolicy`).

Reads target/suffice/control.json, prints one table, writes target/suffice/control_baseline.json.
Run through benches/baseline/control.sh (which installs casadi and jax into a venv).
The tanh network only, unless CONTROL_ALL=1.
"""
import json
import math
import os
import statistics
import sys
import tempfile
import time

import numpy as np

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
os.environ.setdefault("JAX_PLATFORMS", "cpu")


def load():
    with open("target/suffice/control.json") as f:
        return json.load(f)


def layers_of(run):
    out = []
    for l in run["network"]["layers"]:
        w = np.array(l["weight"], dtype=np.float64).reshape(l["n_out"], l["n_in"])
        b = np.array(l["bias"], dtype=np.float64)
        out.append((w, b))
    slopes = [np.array(s, dtype=np.float64) for s in run["network"]["slopes"]]
    return out, slopes


def act(z, k, kind, slopes, fmax, fmin, tanh):
    if kind == "Tanh":
        return tanh(z)
    if kind == "Prelu":
        return fmax(z, 0) + slopes[k] * fmin(z, 0)
    return fmax(z, 0)


# ---------------------------------------------------------------- CasADi + IPOPT
def ipopt_solvers(run, horizon, u_max):
    import casadi as ca

    layers, slopes = layers_of(run)
    kind = run["activation"]
    # MX: the layers stay dense matrix products (SX would expand every multiply-add of
    # a 64 × 64 layer into scalar nodes, and its C code takes gcc minutes and gigabytes).
    u = ca.MX.sym("u", horizon)

    def net(x):
        h = x
        for k, (w, b) in enumerate(layers):
            h = ca.mtimes(ca.DM(w), h) + ca.DM(b)
            if k < len(layers) - 1:
                h = act(h, k, kind, [ca.DM(s) for s in slopes], ca.fmax, ca.fmin, ca.tanh)
        return h

    s0 = ca.MX.sym("s0", 2)
    s = s0
    cost = 0
    g = []
    for t in range(horizon):
        th, om = s[0], s[1]
        cost += th**2 + 0.1 * om**2 + 0.01 * u[t] ** 2
        g.append(om**2 - 4.0)
        s = s + net(ca.vertcat(s, u[t]))
    cost += 10.0 * (s[0] ** 2 + s[1] ** 2)
    g.append(s[0] ** 2 - 0.0025)
    nlp = {"x": u, "p": s0, "f": cost, "g": ca.vertcat(*g)}
    base = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
            "ipopt.acceptable_iter": 0}
    solvers = {"interpreted": ca.nlpsol("s", "ipopt", nlp, base)}
    # CasADi's shell compiler writes its C and object files into the working folder:
    # compile in a temporary one, not in the checkout.
    here = os.getcwd()
    os.chdir(tempfile.mkdtemp(prefix="suffice-casadi-"))
    try:
        jit = dict(base, jit=True, compiler="shell", jit_options={"flags": ["-O2"], "verbose": False})
        solvers["jit"] = ca.nlpsol("sj", "ipopt", nlp, jit)
    except Exception as e:  # no C compiler: say so, keep the interpreted one
        print(f"  (CasADi JIT unavailable: {e})", file=sys.stderr)
    finally:
        os.chdir(here)
    return solvers


def run_ipopt(run, horizon, u_max):
    solvers = ipopt_solvers(run, horizon, u_max)
    m = horizon + 1
    out = {}
    for name, solver in solvers.items():
        for warm_duals in (False, True):
            times, rel, ok = [], [], 0
            for d in run["decisions"]:
                x0 = d["warm_plan"] or [0.0] * horizon
                args = dict(x0=x0, p=d["state"], lbx=-u_max, ubx=u_max, lbg=-math.inf, ubg=0.0)
                if warm_duals and d["warm_lambda"] is not None:
                    args["lam_g0"] = d["warm_lambda"]
                t = time.perf_counter()
                r = solver(**args)
                times.append((time.perf_counter() - t) * 1e3)
                ok += solver.stats()["success"]
                c = float(r["f"])
                rel.append((c - d["sqp"]["cost"]) / max(abs(d["sqp"]["cost"]), 1e-12))
            key = f"ipopt_{name}" + ("_warm_duals" if warm_duals else "")
            out[key] = {"median_ms": statistics.median(times), "mean_ms": statistics.fmean(times),
                        "succeeded": ok, "n": len(times),
                        "max_rel_cost_vs_sqp": max(rel), "min_rel_cost_vs_sqp": min(rel),
                        "median_rel_cost_vs_sqp": statistics.median(rel)}
    return out


# ---------------------------------------------------------------- Algorithm 2 under jax.jit
def run_jax(run, horizon, u_max, cap):
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    layers, slopes = layers_of(run)
    kind = run["activation"]
    L = [(jnp.array(w), jnp.array(b)) for w, b in layers]
    S = [jnp.array(s) for s in slopes]

    def net(x):
        h = x
        for k, (w, b) in enumerate(L):
            h = w @ h + b
            if k < len(L) - 1:
                h = act(h, k, kind, S, jnp.maximum, jnp.minimum, jnp.tanh)
        return h

    def rollout(u, s0):
        s, cost, g = s0, 0.0, []
        for t in range(horizon):  # unrolled
            th, om = s[0], s[1]
            cost = cost + th**2 + 0.1 * om**2 + 0.01 * u[t] ** 2
            g.append(om**2 - 4.0)
            s = s + net(jnp.stack([s[0], s[1], u[t]]))
        cost = cost + 10.0 * (s[0] ** 2 + s[1] ** 2)
        g.append(s[0] ** 2 - 0.0025)
        return cost, jnp.stack(g)

    def lagrangian(u, lam, s0):
        c, g = rollout(u, s0)
        return c + lam @ g, g

    grad = jax.grad(lagrangian, has_aux=True)
    lr0, dual, tol = 0.3, 0.5, 1e-6
    b1, b2, eps = 0.9, 0.999, 1e-8

    def kkt(u, lam, gr, g):
        st = jnp.max(jnp.abs(u - jnp.clip(u - gr, -u_max, u_max)))
        return jnp.maximum(jnp.maximum(st, jnp.max(jnp.maximum(g, 0.0))), jnp.max(jnp.abs(lam * g)))

    @jax.jit
    def decide(u, lam, s0):
        # The crate's loop: test KKT at (u, λ), then an Adam step (rate decayed linearly to
        # a tenth over the cap), dual ascent, projection.
        def cond(c):
            it, u, lam, m1, m2, res = c
            return (it < cap) & (res > tol)

        def body(c):
            it, u, lam, m1, m2, _ = c
            gr, g = grad(u, lam, s0)
            res = kkt(u, lam, gr, g)
            lr = lr0 * (1.0 - 0.9 * it / cap)
            m1n = b1 * m1 + (1 - b1) * gr
            m2n = b2 * m2 + (1 - b2) * gr**2
            k = it + 1
            step = lr * (m1n / (1 - b1**k)) / (jnp.sqrt(m2n / (1 - b2**k)) + eps)
            done = res <= tol
            un = jnp.where(done, u, jnp.clip(u - step, -u_max, u_max))
            lamn = jnp.where(done, lam, jnp.maximum(lam + dual * g, 0.0))
            return (jnp.where(done, it, it + 1), un, lamn, m1n, m2n, res)

        z = jnp.zeros(horizon)
        init = (0, u, lam, z, z, jnp.inf)
        it, u, lam, _, _, res = jax.lax.while_loop(cond, body, init)
        return it, u, lam, res

    times, its, solved = [], [], 0
    warm = None
    for i, d in enumerate(run["decisions"]):
        if d["warm_plan"] is None:
            warm = None
        u0 = jnp.zeros(horizon) if warm is None else jnp.concatenate([warm[0][1:], warm[0][-1:]])
        l0 = jnp.zeros(horizon + 1) if warm is None else jnp.concatenate([warm[1][1:horizon], warm[1][horizon - 1:horizon], warm[1][horizon:]])
        s0 = jnp.array(d["state"])
        if i == 0:
            jax.block_until_ready(decide(u0, l0, s0))  # compile
        t = time.perf_counter()
        it, u, lam, res = jax.block_until_ready(decide(u0, l0, s0))
        times.append((time.perf_counter() - t) * 1e3)
        its.append(int(it))
        solved += bool(res <= tol)
        warm = (u, lam)
    return {"jax_algorithm2": {"median_ms": statistics.median(times), "mean_ms": statistics.fmean(times),
                               "solved": solved, "n": len(times), "median_iterations": statistics.median(its)}}


def main():
    data = load()
    horizon, u_max, cap = data["horizon"], data["u_max"], data["algorithm2_cap"]
    result = {}
    for run in data["runs"]:
        if run.get("smoothing", 0.0) > 0.0:
            continue  # the crate's own variant; the anchors solve the network as it is
        kind = run["activation"]
        if kind != "Tanh" and not os.environ.get("CONTROL_ALL"):
            # A PReLU network makes the problem non-smooth: neither IPOPT nor the crate's
            # solvers reach a KKT point; CONTROL_ALL=1 runs it anyway (slowly).
            continue
        ds = run["decisions"]
        rows = {
            "suffice_sqp": {"median_ms": statistics.median(d["sqp"]["ms"] for d in ds),
                            "solved": sum(d["sqp"]["outcome"] == "Converged" for d in ds), "n": len(ds)},
            "suffice_algorithm2": {"median_ms": statistics.median(d["algorithm2"]["ms"] for d in ds),
                                   "solved": sum(d["algorithm2"]["outcome"] == "Converged" for d in ds),
                                   "n": len(ds)},
        }
        rows.update(run_ipopt(run, horizon, u_max))
        rows.update(run_jax(run, horizon, u_max, cap))
        result[kind] = rows
        sqp = rows["suffice_sqp"]["median_ms"]
        print(f"{kind}: median ms per decision (KKT 1e-6 for suffice and JAX; IPOPT tol 1e-10)")
        for name, r in rows.items():
            extra = ""
            if "max_rel_cost_vs_sqp" in r:
                extra = (f"  IPOPT cost − SQP cost, relative: median {r['median_rel_cost_vs_sqp']:.1e},"
                         f" range [{r['min_rel_cost_vs_sqp']:.1e}, {r['max_rel_cost_vs_sqp']:.1e}];"
                         f" IPOPT success {r['succeeded']}/{r['n']}")
            elif "solved" in r:
                extra = f"  solved {r['solved']}/{r['n']}"
            print(f"  {name:<28} {r['median_ms']:>9.3f} ms  ({r['median_ms'] / sqp:>6.1f}x SQP's){extra}")
    with open("target/suffice/control_baseline.json", "w") as f:
        json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
