"""The PyTorch side of benches/user_model.rs: the same user model and workloads.

x -> Linear(8, 128) -> tanh -> LayerNorm(128) -> Linear(128, 3), plus Linear(8, 3) skip.
Prints one JSON line. Threads from torch.set_num_threads(THREADS) (default 1).
"""
import json, os, time

import torch

threads = int(os.environ.get("THREADS", "1"))
torch.set_num_threads(threads)
torch.manual_seed(0)


class Net(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.hidden = torch.nn.Linear(8, 128)
        self.norm = torch.nn.LayerNorm(128, eps=1e-5)
        self.out = torch.nn.Linear(128, 3)
        self.skip = torch.nn.Linear(8, 3)

    def forward(self, x):
        return self.out(self.norm(torch.tanh(self.hidden(x)))) + self.skip(x)


def train_rate(steps, batch=256):
    net = Net()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    x = torch.rand(16384, 8) * 2 - 1
    y = torch.rand(16384, 3) * 2 - 1
    lam, eps, dual_lr = 0.0, 0.1, 0.01
    perm = torch.randperm(16384)

    def step(i):
        nonlocal lam
        start = (i * batch) % 16384
        idx = perm[start:start + batch]
        if len(idx) < batch:
            idx = perm[:batch]
        err = net(x[idx]) - y[idx]
        objective = (err ** 2).sum(1).mean()
        constraint = (err.pow(2).sum(1) + 1e-12).sqrt().mean()
        loss = objective + lam * (constraint - eps)
        opt.zero_grad()
        loss.backward()
        opt.step()
        lam = max(0.0, lam + dual_lr * (constraint.item() - eps))

    for i in range(20):
        step(i)
    t = time.perf_counter()
    for i in range(steps):
        step(i)
    return steps * batch / (time.perf_counter() - t)


def decision_ms(decisions):
    """50 iterations of Algorithm 2 (Adam on the action, its rate decayed to a tenth,
    dual step 0.5, the action projected onto [-1, 1]^3)."""
    net = Net()
    for p in net.parameters():
        p.requires_grad_(False)
    gen = torch.Generator().manual_seed(4)
    times = []
    for _ in range(decisions):
        s = torch.rand(1, 5, generator=gen) * 2 - 1
        goal = torch.rand(1, 2, generator=gen) - 0.5
        t = time.perf_counter()
        a = torch.zeros(1, 3, requires_grad=True)
        lam = torch.zeros(1, 1)
        m1 = torch.zeros(1, 3)
        m2 = torch.zeros(1, 3)
        for it in range(50):
            y = net(torch.cat([s, a], 1))
            cost = ((y[:, 0:2] - goal) ** 2).sum(1)
            g = y[:, 2:3] - 0.5
            (grad,) = torch.autograd.grad(cost.sum() + (g * lam).sum(), a)
            with torch.no_grad():
                m1 = 0.9 * m1 + 0.1 * grad
                m2 = 0.999 * m2 + 0.001 * grad * grad
                rate = 0.05 * (1 - 0.9 * it / 50)
                step = rate * (m1 / (1 - 0.9 ** (it + 1))) / ((m2 / (1 - 0.999 ** (it + 1))).sqrt() + 1e-8)
                lam = (lam + 0.5 * g).clamp(min=0)
                a.copy_((a - step).clamp(-1.0, 1.0))
        times.append(time.perf_counter() - t)
    times.sort()
    return times[len(times) // 2] * 1e3


quick = os.environ.get("QUICK") == "1"
print(json.dumps({
    "threads": threads,
    "torch_train_samples_per_s": round(train_rate(20 if quick else 300)),
    "torch_decision_ms": round(decision_ms(10 if quick else 100), 3),
}))
