#!/usr/bin/env bash
# The cart-pole spec (constraints/cartpole.toml) with and without gradient-norm clipping,
# five training seeds each: the test set's objective and near-goal error per seed.
set -euo pipefail
cargo build --release --quiet --example custom_model
bin=target/release/examples/custom_model
work=target/suffice/cartpole_clip
rm -rf "$work" && mkdir -p "$work"
for seed in 0 1 2 3 4; do
  for kind in clip noclip; do
    spec="constraints/.cp_${kind}_${seed}.toml"
    sed -e "s/^seed = 0$/seed = $seed/" -e "0,/^name = .*/s//name = \"cp_${kind}_${seed}\"/" constraints/cartpole.toml > "$spec"
    [ "$kind" = noclip ] && sed -i 's/^clip_grad_norm = 1.0$//' "$spec"
    $bin --quiet --json train "$spec" --out "$work/$kind-$seed" > "$work/$kind-$seed.json" || true
    rm -f "$spec"
  done
done
python3 - "$work" <<'PY'
import json, sys
w = sys.argv[1]
print("| seed | clipped: test objective, near-goal (met) | not clipped: test objective, near-goal (met) |")
print("|---|---|---|")
for seed in range(5):
    cells = []
    for kind in ("clip", "noclip"):
        t = json.load(open(f"{w}/{kind}-{seed}.json"))["test"]["terms"]
        cells.append(f"{t[0]['value']:.4f}, {t[1]['value']:.4f} ({t[1]['verdict']})")
    print(f"| {seed} | {cells[0]} | {cells[1]} |")
PY
