#!/usr/bin/env bash
# Early stopping and the best feasible checkpoint on the normalized-error problem, over
# five training seeds (the statistical unit). Per seed: the shipped fixed-length run
# (constraints/normalized_error.toml, 24 000 steps) and the validated run
# (constraints/normalized_error_validated.toml: scored every 500 steps on the held-out
# 20 %, patience 8, limit 200 000 steps). Both are scored on the same generated test set
# (5 000 rows, seed 8), which neither run sees. Run from the repository root.
set -euo pipefail
cargo build --release --quiet --bin suffice
bin=target/release/suffice
work=target/suffice/early_stopping
rm -rf "$work" && mkdir -p "$work"
for seed in 1 2 3 4 5; do
  for kind in fixed validated; do
    src=constraints/normalized_error.toml
    [ "$kind" = validated ] && src=constraints/normalized_error_validated.toml
    spec="constraints/.es_${kind}_${seed}.toml"
    sed -e "s/^seed = 7$/seed = $seed/" -e "0,/^name = .*/s//name = \"es_${kind}_${seed}\"/" "$src" > "$spec"
    # The fixed spec has no test set: give it the validated one's.
    grep -q '^test = ' "$spec" || sed -i 's/^held_out = 0.2$/held_out = 0.2\ntest = { samples = 5000, seed = 8 }/' "$spec"
    start=$(date +%s.%N)
    $bin --quiet --json train "$spec" --out "$work/$kind-$seed" > "$work/$kind-$seed.train.json" || true
    end=$(date +%s.%N)
    echo "{\"seconds\": $(echo "$end - $start" | bc)}" > "$work/$kind-$seed.time.json"
    if [ "$kind" = validated ] && [ -f "$work/$kind-$seed/best.safetensors" ]; then
      $bin --quiet --json eval "$spec" --checkpoint "$work/$kind-$seed/best.safetensors" > "$work/best-$seed.eval.json" || true
    fi
    rm -f "$spec"
  done
done
python3 - "$work" <<'PY'
import json, math, statistics, sys
w = sys.argv[1]
def load(p): return json.load(open(f"{w}/{p}"))
def term(doc, name): return next(t for t in doc["terms"] if t["name"] == name)
rows = []
print("| seed | fixed: steps, s | fixed: test objective, constraint | validated: stopped at, s | best at | best: test objective, constraint | last: test objective |")
print("|---|---|---|---|---|---|---|")
for seed in range(1, 6):
    f, v = load(f"fixed-{seed}.train.json"), load(f"validated-{seed}.train.json")
    b = load(f"best-{seed}.eval.json")
    ft, vt = f["test"], v["test"]
    fo, fc = term(ft, "objective")["value"], term(ft, "small_label_error")["value"]
    bo, bc = term(b, "objective")["value"], term(b, "small_label_error")["value"]
    lo = term(vt, "objective")["value"]
    val = v["report"]["validation"]
    fs, vs = load(f"fixed-{seed}.time.json")["seconds"], load(f"validated-{seed}.time.json")["seconds"]
    print(f"| {seed} | {f['report']['steps']}, {fs:.1f} | {fo:.5f}, {fc:.4f} | {v['report']['steps']} ({v['report']['stop']}), {vs:.1f} | {val['best']['step']} | {bo:.5f}, {bc:.4f} ({term(b, 'small_label_error')['verdict']}) | {lo:.5f} |")
    rows.append((fo, bo, lo))
d = [b - f for f, b, _ in rows]
m, s = statistics.mean(d), statistics.stdev(d)
t = m / (s / math.sqrt(len(d)))
print(f"\nbest − fixed, test objective: mean {m:+.5f}, sd {s:.5f}, paired t = {t:.2f} (4 df; |t| > 2.78 is p < 0.05)")
d2 = [b - l for _, b, l in rows]
m2, s2 = statistics.mean(d2), statistics.stdev(d2)
print(f"best − last of the validated run, test objective: mean {m2:+.5f}, sd {s2:.5f}, paired t = {m2 / (s2 / math.sqrt(5)):.2f}")
PY
