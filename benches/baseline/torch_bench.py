"""The PyTorch side of benches/throughput.rs: the same computations, same sizes.

Prints a JSON object with the same keys as target/suffice/bench.json. Threads come from
torch.set_num_threads(THREADS) (env var, default 1).
"""
import json, math, os, time

import torch

threads = int(os.environ.get("THREADS", "1"))
torch.set_num_threads(threads)
torch.manual_seed(0)


def mlp():
    return torch.nn.Sequential(
        torch.nn.Linear(8, 128), torch.nn.PReLU(128),
        torch.nn.Linear(128, 128), torch.nn.PReLU(128),
        torch.nn.Linear(128, 3),
    )


def train_throughput(batch, steps):
    net = mlp()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    x = torch.rand(16384, 8) * 2 - 1
    y = torch.rand(16384, 3) * 2 - 1
    lam, eps, dual_lr = 0.0, 0.1, 0.01
    perm = torch.randperm(16384)

    def step(i):
        nonlocal lam
        idx = perm[(i * batch) % 16384:(i * batch) % 16384 + batch]
        if len(idx) < batch:
            idx = perm[:batch]
        pred = net(x[idx])
        err = pred - y[idx]
        objective = (err ** 2).sum(1).mean()
        constraint = (err.pow(2).sum(1) + 1e-12).sqrt().mean()
        loss = objective + lam * (constraint - eps)
        opt.zero_grad()
        loss.backward()
        opt.step()
        lam = max(0.0, lam + dual_lr * (constraint.item() - eps))

    for i in range(10):
        step(i)
    # The best of 5 rounds, as the Rust bench and compiled.py time theirs.
    best = 0.0
    for r in range(5):
        t = time.perf_counter()
        for i in range(steps):
            step(10 + r * steps + i)
        best = max(best, steps * batch / (time.perf_counter() - t))
    return best


def input_gradient_rate(calls):
    net = mlp()
    for p in net.parameters():
        p.requires_grad_(False)
    x0 = torch.rand(64, 8)
    for _ in range(20):
        x = x0.clone().requires_grad_(True)
        net(x).sum().backward()
    t = time.perf_counter()
    for _ in range(calls):
        x = x0.clone().requires_grad_(True)
        net(x).sum().backward()
        _ = x.grad
    return calls / (time.perf_counter() - t)


def decision_latency(decisions):
    """Algorithm 2 on the ball-paddle problem through a residual model, 50 iterations."""
    net = mlp()
    for p in net.parameters():
        p.requires_grad_(False)
    alpha, roll_err, g = 0.85, 0.1, 9.81
    lower = torch.tensor([-1.0, -1.0, -1.0, -0.35, -0.35])
    upper = torch.tensor([1.0, 1.0, 3.0, 0.35, 0.35])

    def model(inp):
        v_in, v_p, roll, pitch = inp[:, 0:3], inp[:, 3:6], inp[:, 6:7] + roll_err, inp[:, 7:8]
        n = torch.cat([pitch.sin() * roll.cos(), -roll.sin(), pitch.cos() * roll.cos()], 1)
        v_rel = v_in - v_p
        base = alpha * (v_rel - 2 * n * (n * v_rel).sum(1, keepdim=True)) + v_p
        return base + net(inp)

    times = []
    gen = torch.Generator().manual_seed(8)
    for _ in range(decisions):
        v_in = torch.tensor([[0.2, -0.1, -4.0]])
        at = torch.rand(1, 2, generator=gen) * 2 - 1
        goal = torch.rand(1, 2, generator=gen) * 2 - 1
        v_min, v_max = 3.5, 5.0
        t = time.perf_counter()
        a = torch.tensor([[0.0, 0.0, 0.5, 0.0, 0.0]], requires_grad=True)
        lam = torch.zeros(1, 6)
        m1 = torch.zeros(1, 5)
        m2 = torch.zeros(1, 5)
        for it in range(50):
            v_out = model(torch.cat([v_in, a], 1))
            tf = v_out[:, 2:3].clamp(min=0.05) * (2 / g)
            p = at + v_out[:, 0:2] * tf
            cost = ((p - goal) ** 2).sum(1).add(1e-9).sqrt()
            speed = ((v_in - a[:, 0:3]) ** 2).sum(1, keepdim=True).add(1e-9).sqrt()
            roll, pitch = a[:, 3:4], a[:, 4:5]
            n = torch.cat([pitch.sin() * roll.cos(), -roll.sin(), pitch.cos() * roll.cos()], 1)
            receding = (n * (v_in - a[:, 0:3])).sum(1, keepdim=True) + 1.0
            cons = torch.cat([speed - v_max, v_min - speed, 2.5 - v_out[:, 2:3], receding,
                              torch.zeros(1, 2) - 1.0], 1)
            lag = cost.sum() + (cons * lam).sum()
            (grad,) = torch.autograd.grad(lag, a)
            with torch.no_grad():
                m1 = 0.9 * m1 + 0.1 * grad
                m2 = 0.999 * m2 + 0.001 * grad * grad
                rate = 0.05 * (1 - 0.9 * it / 50)
                step = rate * (m1 / (1 - 0.9 ** (it + 1))) / ((m2 / (1 - 0.999 ** (it + 1))).sqrt() + 1e-8)
                lam = (lam + 2.0 * cons.detach()).clamp(min=0)
                a.copy_(torch.maximum(torch.minimum(a - step, upper), lower))
        times.append(time.perf_counter() - t)
    times.sort()
    return times[len(times) // 2] * 1e3, 1 / (sum(times) / len(times))


def cooper_solve(A, b, dual_lr, steps):
    """min ‖x‖² s.t. A x ≤ b, Cooper's Lagrangian formulation with simultaneous updates
    (SGD 0.05 on x, gradient ascent at `dual_lr` on λ): µs per step after 50 warm-up
    steps, and x after 2 050 steps from x = 0, λ = 0, as suffice's bench reports it."""
    import cooper

    m = A.shape[0]

    class Problem(cooper.ConstrainedMinimizationProblem):
        def __init__(self):
            super().__init__()
            self.c = cooper.Constraint(
                constraint_type=cooper.ConstraintType.INEQUALITY,
                formulation_type=cooper.formulations.Lagrangian,
                multiplier=cooper.multipliers.DenseMultiplier(num_constraints=m),
            )

        def compute_cmp_state(self, x):
            state = cooper.ConstraintState(violation=A @ x - b)
            return cooper.CMPState(loss=(x ** 2).sum(), observed_constraints={self.c: state})

    def fresh():
        cmp = Problem()
        x = torch.zeros(10, requires_grad=True)
        primal = torch.optim.SGD([x], lr=0.05)
        dual = torch.optim.SGD(cmp.dual_parameters(), lr=dual_lr, maximize=True)
        return x, cooper.optim.SimultaneousOptimizer(
            cmp=cmp, primal_optimizers=primal, dual_optimizers=dual)

    x, opt = fresh()
    for _ in range(50):
        opt.roll(compute_cmp_state_kwargs={"x": x})
    t = time.perf_counter()
    for _ in range(steps):
        opt.roll(compute_cmp_state_kwargs={"x": x})
    micros = (time.perf_counter() - t) / steps * 1e6
    x, opt = fresh()
    for _ in range(2050):
        opt.roll(compute_cmp_state_kwargs={"x": x})
    return micros, x.detach().tolist()


def load_instance(path, m):
    with open(path) as f:
        data = json.load(f)
    A = torch.tensor(data["a"], dtype=torch.float32).reshape(m, 10)
    return A, torch.tensor(data["b"], dtype=torch.float32), data.get("dual_lr", 0.05)


def cooper_small_step(steps):
    """The small problem: 10 variables, 5 linear inequalities."""
    # The instance suffice's bench solved (it writes it first), so that the final iterates
    # can be compared; our own draw when run alone.
    try:
        A, b, dual_lr = load_instance("target/suffice/small_problem.json", 5)
    except FileNotFoundError:
        gen = torch.Generator().manual_seed(5)
        A = torch.rand(5, 10, generator=gen) * 2 - 1
        b = -(torch.rand(5, generator=gen) * 0.4 + 0.1)
        dual_lr = 0.05
    return cooper_solve(A, b, dual_lr, steps)


def horizon_decision_latency(decisions):
    """One receding-horizon decision as examples/pendulum/mpc.rs: T = 20, 30 Adam
    iterations (rate 0.3 decayed to a tenth), dual ascent 0.5, |u| <= 3; the model
    3 -> 64 -> 64 -> 2 (PReLU) predicting increments; one stage constraint per step
    (omega^2 <= 4) and one final (theta^2 <= 0.0025); the last plan shifted as the start."""
    net = torch.nn.Sequential(
        torch.nn.Linear(3, 64), torch.nn.PReLU(64),
        torch.nn.Linear(64, 64), torch.nn.PReLU(64),
        torch.nn.Linear(64, 2),
    )
    for p in net.parameters():
        p.requires_grad_(False)
    T, iters = 20, 30
    gen = torch.Generator().manual_seed(9)
    plan, lam = torch.zeros(T, 1), torch.zeros(T + 1)
    times = []
    for _ in range(decisions):
        s0 = (torch.rand(1, 2, generator=gen) * 2 - 1) * torch.tensor([[0.3, 0.5]])
        t = time.perf_counter()
        a = torch.cat([plan[1:], plan[-1:]]).clone().requires_grad_(True)
        lam = torch.cat([lam[1:T], lam[T - 1:T], lam[T:]])
        m1, m2 = torch.zeros(T, 1), torch.zeros(T, 1)
        for it in range(iters):
            s, cost, gs = s0, 0.0, []
            for k in range(T):
                th, om, u = s[:, 0], s[:, 1], a[k:k + 1]
                cost = cost + th * th + 0.1 * om * om + 0.01 * (u * u).sum()
                gs.append(om * om - 4.0)
                s = s + net(torch.cat([s, u], 1))
            th, om = s[:, 0], s[:, 1]
            cost = cost + 10.0 * (th * th + om * om)
            gs.append(th * th - 0.0025)
            g = torch.cat(gs)
            lag = cost.sum() + (g * lam).sum()
            (grad,) = torch.autograd.grad(lag, a)
            with torch.no_grad():
                m1 = 0.9 * m1 + 0.1 * grad
                m2 = 0.999 * m2 + 0.001 * grad * grad
                rate = 0.3 * (1 - 0.9 * it / iters)
                step = rate * (m1 / (1 - 0.9 ** (it + 1))) / ((m2 / (1 - 0.999 ** (it + 1))).sqrt() + 1e-8)
                lam = (lam + 0.5 * g.detach()).clamp(min=0)
                a.copy_((a - step).clamp(-3.0, 3.0))
        plan = a.detach()
        times.append(time.perf_counter() - t)
    times.sort()
    return times[len(times) // 2] * 1e3, 1 / (sum(times) / len(times))


def cooper_constraint_rows(steps):
    """The same with 5, 50 and 500 linear inequalities (the instances suffice's bench
    wrote)."""
    rows = {}
    for m in (5, 50, 500):
        A, b, dual_lr = load_instance(f"target/suffice/constraints_{m}.json", m)
        rows[f"m{m}_step_us"], rows[f"m{m}_x"] = cooper_solve(A, b, dual_lr, steps)
    return rows


out = {
    "threads": str(threads),
    "train_256_samples_per_s": train_throughput(256, 400),
    "train_4096_samples_per_s": train_throughput(4096, 40),
    "input_gradient_calls_per_s": input_gradient_rate(3000),
}
out["decision_median_ms"], out["decisions_per_s"] = decision_latency(300)
out["horizon_decision_median_ms"], out["horizon_decisions_per_s"] = horizon_decision_latency(50)
try:
    out["small_step_us"], out["small_x"] = cooper_small_step(2000)
except Exception as e:  # Cooper's API moves between versions: say so rather than guess.
    out["small_step_us"] = None
    out["cooper_error"] = repr(e)
try:
    out.update(cooper_constraint_rows(2000))
except Exception as e:
    out["cooper_rows_error"] = repr(e)
print(json.dumps(out))
