#!/usr/bin/env bash
# Training samples/s over widths (64, 128, 256) and batches (64 ... 16 384), suffice
# (`cargo bench --bench throughput -- --scaling`) next to the same step under jax.jit
# (`compiled.py --scaling`), each at 1 and 2 threads, one after the other; then the time
# of a step with 1, 10 and 100 constraints. Installs jax into target/bench-venv like
# run.sh. Not part of CI.
set -euo pipefail
cd "$(dirname "$0")/../.."
venv=target/bench-venv
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
"$venv/bin/python" -c "import jax" 2>/dev/null || "$venv/bin/pip" install --quiet jax
cargo bench --bench throughput --no-run --quiet
for threads in 1 2; do
  RAYON_NUM_THREADS=$threads cargo bench --bench throughput --quiet -- --scaling > /dev/null
  cp target/suffice/scaling.json "target/suffice/scaling_suffice_$threads.json"
  THREADS=$threads "$venv/bin/python" benches/baseline/compiled.py --scaling \
    > "target/suffice/scaling_jax_$threads.json"
done
python3 - <<'PY'
import json
s = {t: json.load(open(f"target/suffice/scaling_suffice_{t}.json")) for t in (1, 2)}
j = {t: json.load(open(f"target/suffice/scaling_jax_{t}.json")) for t in (1, 2)}
best = lambda d, key, f=max: f(d[1][key], d[2][key])
print("training samples/s, each side at its better thread count (1 or 2): suffice / jax.jit (ratio)")
print(f"{'batch':>6} " + " ".join(f"{'width ' + str(w):>30}" for w in (64, 128, 256)))
for b in (64, 256, 1024, 4096, 16384):
    cells = []
    for w in (64, 128, 256):
        a, c = best(s, f"w{w}_b{b}"), best(j, f"w{w}_b{b}")
        cells.append(f"{a:>10.0f} / {c:>10.0f} ({a / c:4.2f}x)")
    print(f"{b:>6} " + " ".join(f"{x:>30}" for x in cells))
print("µs per step at batch 256, width 128, better thread count: suffice / jax.jit")
for k in (1, 10, 100):
    a, c = best(s, f"k{k}_step_us", min), best(j, f"k{k}_step_us", min)
    sh = best(s, f"k{k}_shared_step_us", min)
    print(f"  {k:>3} constraints: {a:8.1f} / {c:8.1f} ({c / a:4.2f}x); "
          f"one shared function {sh:8.1f} ({c / sh:4.2f}x)")
PY
