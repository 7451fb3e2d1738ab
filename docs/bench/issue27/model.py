"""The speed-up model of docs/scaling.md from a run of `cargo bench --bench collective
--features mpi` (its target/suffice/collective.json, or the file given).

Fits this machine's all-reduce time t(m) = a + m / B (m bytes, two ranks: a ring on two
ranks moves m once each way) and predicts the step on N ranks:

    T_N(b) = T_c(b / N) + 2 (N - 1) alpha + 2 (N - 1) / N * m / beta + 2 log2(N) alpha

T_c: one rank's compute at its share of the batch (the bench's one-thread curve); the
gradient sum of m = 4 (P + vars) bytes as a ring all-reduce; the estimates' sum, a few
numbers, and the stop flag: latency only, log2(N) hops each. alpha, beta: the network's, given below for
two common ones next to this machine's shared memory.
"""
import json, math, sys

path = sys.argv[1] if len(sys.argv) > 1 else "target/suffice/collective.json"
doc = json.load(open(path))
sizes = doc["two"]["allreduce"]
xs = [s["bytes"] for s in sizes]
ys = [s["us"] * 1e-6 for s in sizes]
n = len(xs)
mx, my = sum(xs) / n, sum(ys) / n
slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sum((x - mx) ** 2 for x in xs)
alpha_here = max(min(ys), my - slope * mx)
beta_here = 1 / slope
print(f"this machine, 2 ranks, shared memory: alpha {alpha_here*1e6:.1f} us, beta {beta_here/1e9:.2f} GB/s")

curve = {r["batch"]: r["us"] * 1e-6 for r in doc["compute"]["compute"]}
params = 18054  # the bench MLP's entries and its presence flags (8 variables)
m = 4 * params
nets = [
    ("this machine (shared memory)", alpha_here, beta_here),
    ("100 Gb/s InfiniBand (alpha 2 us, beta 12 GB/s)", 2e-6, 12e9),
    ("10 Gb/s Ethernet (alpha 30 us, beta 1.2 GB/s)", 30e-6, 1.2e9),
]
for b in (256, 4096):
    print(f"\nglobal batch {b}: one rank {curve[b]*1e6:.0f} us/step")
    print("| network | " + " | ".join(f"N = {k}" for k in (2, 4, 8, 16, 32)) + " |")
    print("|---|" + "---|" * 5)
    for name, a, B in nets:
        cells = []
        for N in (2, 4, 8, 16, 32):
            share = b // N
            if share not in curve:
                cells.append("—")
                continue
            t = curve[share] + 2 * (N - 1) * a + 2 * (N - 1) / N * m / B + 2 * math.log2(N) * a
            cells.append(f"{curve[b] / t:.2f}×")
        print(f"| {name} | " + " | ".join(cells) + " |")
