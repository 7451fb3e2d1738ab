#!/usr/bin/env bash
# The horizon-control anchors: suffice's second-order solver and Algorithm 2
# (`cargo bench --bench control`), then the same decisions in CasADi + IPOPT and the
# Algorithm 2 loop under jax.jit (benches/baseline/control.py), then suffice's bench again,
# so a change of the machine's speed between the runs shows. Installs casadi and jax into
# target/control-venv (a few hundred MB, a minute the first time). Not part of CI; needs a
# C compiler for CasADi's JIT row (without one that row is left out, with a note).
set -euo pipefail
cd "$(dirname "$0")/../.."
venv=target/control-venv
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet casadi jax numpy
fi
cargo bench --bench control --quiet
cp target/suffice/control.json target/suffice/control_first.json
"$venv/bin/python" benches/baseline/control.py
echo "suffice again, after the anchors:"
cargo bench --bench control --quiet -- --only tanh | grep -E "Tanh (SQP|Algorithm)"
