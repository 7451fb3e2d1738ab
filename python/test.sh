#!/usr/bin/env bash
# Builds the Python package (maturin, the dev profile: its dependencies are optimised),
# installs it into a virtual environment at target/python (made here, with maturin, NumPy
# and pytest from PyPI) and runs its tests, the README's examples and its docstrings.
# Needs the `suffice` binary in target/debug for the byte comparison: `cargo build` (or
# `cargo test`) first.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=target/python
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
py="$venv/bin/python"
# gymnasium with MuJoCo: the closed-loop test on InvertedPendulum-v5.
"$py" -m pip install -q --disable-pip-version-check "maturin>=1.8,<2" "numpy>=1.21" "pytest>=7" \
  "gymnasium[mujoco]>=1.0"
wheels=$(mktemp -d)
trap 'rm -rf "$wheels"' EXIT
"$py" -m maturin build --profile dev -m python/Cargo.toml -o "$wheels" --interpreter "$py"
"$py" -m pip install -q --disable-pip-version-check --force-reinstall --no-deps "$wheels"/suffice-*.whl
"$py" -m pytest -q -p no:cacheprovider -o doctest_optionflags=ELLIPSIS \
  --doctest-glob='*.md' --doctest-modules --pyargs python/tests python/README.md suffice
