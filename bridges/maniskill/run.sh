#!/usr/bin/env bash
# Runs ManiSkill PushT-v1 episodes planned by pachs (see pachs_maniskill.py for the options):
#
#   bridges/maniskill/run.sh --variant fixed --seeds 0-99 --algo pachs --budget-s 3 --horizon 10 --json
#
# Installs the bridge's environment when it is missing (install.sh), builds
# target/release/pachs when it is missing or older than the sources, and starts and stops its
# own `pachs serve` on 127.0.0.1. Prints one JSON object; exits 0 whenever the episodes ran.
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
"$HERE/install.sh" >/dev/null
source "$HERE/env.sh"
TARGET="${CARGO_TARGET_DIR:-$ROOT/target}"
BIN="${PACHS_BIN:-$TARGET/release/pachs}"
if [[ -z "${PACHS_BIN:-}" ]]; then
    newest="$(find "$ROOT/src" "$ROOT/cli/src" "$ROOT/shaders" "$ROOT/cli/Cargo.toml" "$ROOT/Cargo.toml" "$ROOT/Cargo.lock" -newer "$BIN" -print -quit 2>/dev/null || echo missing)"
    if [[ ! -x "$BIN" || -n "$newest" ]]; then
        echo "bridges/maniskill: building $BIN" >&2
        (cd "$ROOT" && cargo build --release --locked --quiet) >&2
    fi
fi
cd "$ROOT"
exec python "$HERE/pachs_maniskill.py" --pachs "$BIN" "$@"
