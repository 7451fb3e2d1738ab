#!/usr/bin/env bash
# A user's own model (benches/user_model.rs) with no settings and with RAYON_NUM_THREADS=2,
# beside the same model in eager PyTorch at 1 and 2 threads: three rounds, interleaved,
# medians printed. Installs torch into target/bench-venv as run.sh does. Not part of CI.
set -euo pipefail
cd "$(dirname "$0")/../.."
venv=target/bench-venv
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet torch cooper-optim
fi
cargo bench --bench user_model --no-run --quiet
bin=$(ls -t target/release/deps/user_model-* | grep -v '\.d$' | head -1)
out=target/suffice/user_model
mkdir -p "$out"
: > "$out/rounds.jsonl"
for round in 1 2 3; do
  "$bin" | sed "s/^{/{\"round\": $round, \"setting\": \"none\", /" >> "$out/rounds.jsonl"
  RAYON_NUM_THREADS=2 "$bin" | sed "s/^{/{\"round\": $round, \"setting\": \"RAYON_NUM_THREADS=2\", /" >> "$out/rounds.jsonl"
  for t in 1 2; do
    THREADS=$t "$venv/bin/python" -W ignore benches/baseline/user_model.py 2>/dev/null \
      | sed "s/^{/{\"round\": $round, \"setting\": \"torch\", /" >> "$out/rounds.jsonl"
  done
done
python3 - "$out/rounds.jsonl" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
def med(setting, key, threads=None):
    v = [r[key] for r in rows if r["setting"] == setting and (threads is None or r["threads"] == threads)]
    return statistics.median(v), min(v), max(v)
print("| | training b=256, samples/s | decision (50 it.), median ms |")
print("|---|---|---|")
for name, setting, t, pre in [
    ("suffice::nn layers, no settings", "none", None, "suffice_nn"),
    ("suffice::nn layers, RAYON_NUM_THREADS=2", "RAYON_NUM_THREADS=2", None, "suffice_nn"),
    ("candle-nn layers, no settings", "none", None, "candle_nn"),
    ("candle-nn layers, RAYON_NUM_THREADS=2", "RAYON_NUM_THREADS=2", None, "candle_nn"),
    ("PyTorch eager, 1 thread", "torch", 1, "torch"),
    ("PyTorch eager, 2 threads", "torch", 2, "torch"),
]:
    tr, dm = med(setting, f"{pre}_train_samples_per_s", t), med(setting, f"{pre}_decision_ms", t)
    print(f"| {name} | {tr[0]:.0f} ({tr[1]:.0f}–{tr[2]:.0f}) | {dm[0]:.3f} ({dm[1]:.3f}–{dm[2]:.3f}) |")
for pre in ["suffice_nn", "candle_nn"]:
    tr0, tr1 = med("none", f"{pre}_train_samples_per_s")[0], med("RAYON_NUM_THREADS=2", f"{pre}_train_samples_per_s")[0]
    d0, d1 = med("none", f"{pre}_decision_ms")[0], med("RAYON_NUM_THREADS=2", f"{pre}_decision_ms")[0]
    print(f"{pre}: no settings takes {tr1 / tr0:.2f}x the time per training sample and {d0 / d1:.2f}x per decision of RAYON_NUM_THREADS=2")
PY
