#!/usr/bin/env bash
# Runs suffice's benchmark, the PyTorch/Cooper baseline and the training step compiled
# (torch.compile, jax.jit: benches/baseline/compiled.py) on this machine, one after the
# other at each thread count, then the machine's measured gemm peak (benches/peak.rs),
# and prints the ratios. Installs torch, cooper-optim and jax into target/bench-venv
# (about 5 GB, a few minutes the first time). Not part of CI.
set -euo pipefail
cd "$(dirname "$0")/../.."
venv=target/bench-venv
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet torch cooper-optim
fi
"$venv/bin/python" -c "import jax" 2>/dev/null || "$venv/bin/pip" install --quiet jax
# What a user gets with no settings: no RAYON_NUM_THREADS, the binaries' allocator
# (default features) and a library user's (the system's, --no-default-features).
cargo bench --bench throughput --quiet -- --bench > /dev/null
cp target/suffice/bench.json target/suffice/bench_suffice_default.json
cargo bench --bench throughput --quiet --no-default-features -- --bench > /dev/null
cp target/suffice/bench.json target/suffice/bench_suffice_library.json
for threads in 1 2; do
  RAYON_NUM_THREADS=$threads cargo bench --bench throughput --quiet -- --bench > /dev/null
  cp target/suffice/bench.json "target/suffice/bench_suffice_$threads.json"
  THREADS=$threads "$venv/bin/python" benches/baseline/torch_bench.py > "target/suffice/bench_torch_$threads.json"
  THREADS=$threads "$venv/bin/python" benches/baseline/compiled.py > "target/suffice/bench_compiled_$threads.json"
done
cargo bench --bench peak --quiet > /dev/null
# Then ROUNDS rounds of the training step alone, ours and the compiled anchors' at 1 and 2
# threads, and the peak, interleaved: this machine's phases last minutes and move each
# side by up to a third, so a ratio is only read within a round, and the median of the
# rounds is the figure to quote.
rounds=${ROUNDS:-3}
for round in $(seq "$rounds"); do
  for threads in 1 2; do
    RAYON_NUM_THREADS=$threads cargo bench --bench throughput --quiet -- --train > /dev/null
    cp target/suffice/bench_train.json "target/suffice/round${round}_suffice_$threads.json"
    THREADS=$threads "$venv/bin/python" benches/baseline/compiled.py > "target/suffice/round${round}_compiled_$threads.json"
  done
  cargo bench --bench peak --quiet > /dev/null
  cp target/suffice/peak.json "target/suffice/round${round}_peak.json"
done
ROUNDS=$rounds python3 - <<'PY'
import json
rows = [("train_256_samples_per_s", "train b=256, samples/s", True),
        ("train_4096_samples_per_s", "train b=4096, samples/s", True),
        ("input_gradient_calls_per_s", "input gradient b=64, calls/s", True),
        ("host_input_gradient_calls_per_s", "input gradient, host path", True),
        ("decision_median_ms", "decision (50 it.), median ms", False),
        ("host_decision_median_ms", "decision, host path, median ms", False),
        ("horizon_decision_median_ms", "horizon T=20, 30 it., median ms", False),
        ("small_step_us", "small problem, µs/step", False)]
for t in (1, 2):
    s = json.load(open(f"target/suffice/bench_suffice_{t}.json"))
    p = json.load(open(f"target/suffice/bench_torch_{t}.json"))
    print(f"threads = {t}")
    for key, name, higher in rows:
        # The host paths compute what PyTorch's autograd rows compute.
        a, b = s.get(key), p.get(key.replace("host_", "") if key.startswith("host_input") else
                                  "decision_median_ms" if key.startswith("host_") else key)
        if a is None or b is None:
            print(f"  {name:<32} suffice {a}  torch {b}")
            continue
        ratio = a / b if higher else b / a
        print(f"  {name:<32} suffice {a:>12.4g}  torch {b:>12.4g}  suffice/torch speed {ratio:.2f}x")
    for m in (5, 50, 500):
        a, b = s.get(f"m{m}_step_us"), p.get(f"m{m}_step_us")
        lst = s.get(f"m{m}_list_step_us")
        xs, xc = s.get(f"m{m}_x"), p.get(f"m{m}_x")
        gap = max(abs(u - v) for u, v in zip(xs, xc)) if xs and xc else float("nan")
        if a is None or b is None:
            print(f"  {m} constraints: suffice {a}  cooper {b}")
            continue
        print(f"  {m:>3} constraints, µs/step       suffice {a:>8.1f} (one tensor each {lst:>8.1f})  "
              f"cooper {b:>8.1f}  speed {b / a:.1f}x  max |x_s - x_c| after 2050 steps {gap:.1e}")
    xs, xc = s.get("small_x"), p.get("small_x")
    if xs and xc:
        gap = max(abs(u - v) for u, v in zip(xs, xc))
        print(f"  small problem, same instance, x after 2050 steps: max |x_suffice - x_cooper| = {gap:.2e}"
              f" (|x| = {sum(v * v for v in xc) ** 0.5:.4f})")
# Training against the compiled anchors, each side at its better thread count, and the
# step as a share of the measured gemm peak (104 704 FLOP of products per sample: forward
# 2·(8·128 + 128·128 + 128·3), the weights' gradients as much again, the inputs' gradients
# of layers 2 and 3, 2·(128·128 + 128·3)).
FLOP = 104704
peak = json.load(open("target/suffice/peak.json"))
comp = [json.load(open(f"target/suffice/bench_compiled_{t}.json")) for t in (1, 2)]
print("training step against the compiled anchors (better of 1 and 2 threads each)")
print(f"  {'samples/s':<10} {'suffice':>10} {'eager':>10} {'compile':>10} {'jax.jit':>10}  suffice/best compiled  share of peak")
for b in (256, 4096):
    key = f"train_{b}_samples_per_s"
    ours = max(json.load(open(f"target/suffice/bench_suffice_{t}.json"))[key] for t in (1, 2))
    eager = max(json.load(open(f"target/suffice/bench_torch_{t}.json"))[key] for t in (1, 2))
    tc = max((c.get(f"torch_compile_{b}", 0) for c in comp), default=0)
    jj = max((c.get(f"jax_jit_{b}", 0) for c in comp), default=0)
    best = max(tc, jj)
    share = ours * FLOP / (max(peak.values()) * 1e9)
    print(f"  batch {b:<4} {ours:>10.0f} {eager:>10.0f} {tc:>10.0f} {jj:>10.0f}  "
          f"{ours / best if best else float('nan'):>20.2f}x {100 * share:>12.1f} %")
print(f"  gemm peak, GFLOP/s: 4096x128x128 {peak['layer_1']:.1f} (1 thread) {peak['layer_2']:.1f} (2); "
      f"1024^3 {peak['square_1']:.1f} / {peak['square_2']:.1f}")
import os, statistics
rounds = int(os.environ.get("ROUNDS", "3"))
print(f"the same, in {rounds} interleaved rounds (each: ours, the anchors and the peak, one after the other)")
print(f"  {'round':<6} {'b256 ours':>10} {'best anchor':>12} {'ratio':>6} {'share':>7}"
      f" {'b4096 ours':>11} {'best anchor':>12} {'ratio':>6} {'share':>7} {'peak':>6}")
ratios = {256: [], 4096: []}
shares = {256: [], 4096: []}
for r in range(1, rounds + 1):
    pk = max(json.load(open(f"target/suffice/round{r}_peak.json")).values())
    cells = []
    for b in (256, 4096):
        ours = max(json.load(open(f"target/suffice/round{r}_suffice_{t}.json"))[f"train_{b}_samples_per_s"]
                   for t in (1, 2))
        anchors = [json.load(open(f"target/suffice/round{r}_compiled_{t}.json")) for t in (1, 2)]
        best = max(a.get(f"{k}_{b}", 0) for a in anchors for k in ("torch_compile", "jax_jit"))
        ratios[b].append(ours / best if best else float("nan"))
        shares[b].append(ours * FLOP / (pk * 1e9))
        cells.append(f"{ours:>10.0f} {best:>12.0f} {ratios[b][-1]:>5.2f}x {100 * shares[b][-1]:>6.1f}%")
    print(f"  {r:<6} {cells[0]} {cells[1]} {pk:>6.1f}")
for b in (256, 4096):
    print(f"  batch {b}: ours / best compiled anchor, median of the rounds {statistics.median(ratios[b]):.2f}x "
          f"(rounds {min(ratios[b]):.2f}-{max(ratios[b]):.2f}x); share of peak median "
          f"{100 * statistics.median(shares[b]):.1f} %")
d = json.load(open("target/suffice/bench_suffice_default.json"))
lib = json.load(open("target/suffice/bench_suffice_library.json"))
best = [json.load(open(f"target/suffice/bench_suffice_{t}.json")) for t in (1, 2)]
print("no settings (RAYON_NUM_THREADS unset) against the better of 1 and 2 threads, suffice")
print(f"  {'':<32} {'binaries':>12} {'library':>12} {'best tuned':>12}  binaries/best  library/best")
for key, name, higher in rows + [("small_step_candle_matmul_us", "small, candle's matmul, µs", False)]:
    vals = [b.get(key) for b in best]
    if d.get(key) is None or lib.get(key) is None or None in vals:
        continue
    top = max(vals) if higher else min(vals)
    speed = (lambda v: v / top) if higher else (lambda v: top / v)
    print(f"  {name:<32} {d[key]:>12.4g} {lib[key]:>12.4g} {top:>12.4g}  "
          f"{speed(d[key]):>12.2f}x {speed(lib[key]):>12.2f}x")
PY
