#!/usr/bin/env bash
# Builds the Python package (maturin, the dev profile: the workspace's optimised
# dependencies are reused), installs it and runs its tests and its README's examples.
# Needs the `suffice` binary in target/debug (the byte comparison): `cargo build` or
# `cargo test` first.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install -q --disable-pip-version-check "maturin>=1.8,<2" "numpy>=1.21" "pytest>=7"
wheels=$(mktemp -d)
trap 'rm -rf "$wheels"' EXIT
python3 -m maturin build --profile dev -m python/Cargo.toml -o "$wheels"
python3 -m pip install -q --disable-pip-version-check --force-reinstall --no-deps "$wheels"/suffice-*.whl
python3 -m pytest -q -p no:cacheprovider python/tests python/README.md --doctest-glob='*.md'
