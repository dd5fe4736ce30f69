# Source me: points SAPIEN at the private Mesa 25 lavapipe that install.sh unpacked and
# puts the bridge's venv first on PATH. The system Mesa is not touched.
PACHS_MANISKILL_HOME="${PACHS_MANISKILL_HOME:-$HOME/.cache/pachs-maniskill}"
export PACHS_MANISKILL_HOME
if [[ -f "$PACHS_MANISKILL_HOME/mesa/icd.json" ]]; then
    export VK_ICD_FILENAMES="$PACHS_MANISKILL_HOME/mesa/icd.json"
    export LD_LIBRARY_PATH="$(cat "$PACHS_MANISKILL_HOME/mesa/libdir")${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
fi
export PATH="$PACHS_MANISKILL_HOME/venv/bin:$PATH"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
