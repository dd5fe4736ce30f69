#!/usr/bin/env bash
# Builds the pachs wheel from this checkout, installs it into a fresh virtual environment
# with its test dependencies, and runs its tests (what .ci/run does after the Rust tests).
#
#   python/ci.sh            # PROFILE=release for a release wheel (default: dev, optimised)
#
# The build tools (maturin) live in a cached environment (~/.cache/pachs-python/tools); the
# wheel's own environment is made afresh every run.
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
ROOT="$(cd "$HERE/.." && pwd)"
CACHE="${PACHS_PYTHON_HOME:-$HOME/.cache/pachs-python}"
PROFILE="${PROFILE:-dev}"
PY="${PYTHON:-python3}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$ROOT/target}"

start=$(date +%s)
if [[ ! -x "$CACHE/tools/bin/maturin" ]]; then
    "$PY" -m venv "$CACHE/tools"
    "$CACHE/tools/bin/pip" install -q --upgrade pip
    "$CACHE/tools/bin/pip" install -q "maturin>=1.8,<2"
fi
WHEELS="$(mktemp -d)"
trap 'rm -rf "$WHEELS"' EXIT
(cd "$HERE" && "$CACHE/tools/bin/maturin" build --locked --profile "$PROFILE" --out "$WHEELS" --interpreter "$PY")
built=$(date +%s)

ENV="$CACHE/env"
rm -rf "$ENV"
"$PY" -m venv "$ENV"
"$ENV/bin/pip" install -q --upgrade pip
"$ENV/bin/pip" install -q "$WHEELS"/pachs-*.whl "numpy>=1.23" "pytest>=7" "gymnasium>=1.0,<2"
# The tests compare with the command line's binary (the Rust tests built it).
export PACHS_BIN="${PACHS_BIN:-$CARGO_TARGET_DIR/debug/pachs}"
# A CleanRL checkpoint is written by real `torch.save` in an interpreter that has PyTorch: the
# ManiSkill bridge's environment, which the Rust tests installed (not a dependency of pachs).
export PACHS_TORCH_PYTHON="${PACHS_TORCH_PYTHON:-${PACHS_MANISKILL_HOME:-$HOME/.cache/pachs-maniskill}/venv/bin/python}"
(cd "$HERE/tests" && "$ENV/bin/python" -m pytest -q -p no:cacheprovider .)
echo "python/ci.sh: wheel built in $((built - start)) s, installed and tested in $(( $(date +%s) - built )) s" >&2
