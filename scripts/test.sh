#!/usr/bin/env bash
# All tests, the way users get the package: the pure Rust core with cargo, then the wheel
# built by maturin, installed with its test extras into a fresh virtual environment, and
# pytest run there against it.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
venv=${EITTRACK_TEST_VENV:-"$root/.venv-test"}

echo "== cargo test (pure Rust core, no Python)"
cargo test --release --locked 2>&1 | tail -n 40

echo "== building the wheel"
rm -rf "$venv" dist
python3 -m venv "$venv"
"$venv/bin/python" -m pip install -q --upgrade pip
"$venv/bin/python" -m pip install -q "maturin>=1.5,<2"
"$venv/bin/maturin" build --release --locked -o dist -q
wheel=$(ls dist/eittrack_rs-*.whl)
"$venv/bin/python" -m pip install -q "${wheel}[test]"

echo "== pytest against the installed wheel"
# Run from outside the source tree so that `import eittrack_rs` is the installed wheel.
cd "$venv"
"$venv/bin/python" -m pytest -q -p no:cacheprovider "$root/tests" "$@"
