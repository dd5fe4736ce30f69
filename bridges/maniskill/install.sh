#!/usr/bin/env bash
# Installs what the ManiSkill bridge needs, from the registries only, outside the clone and
# without touching the system: a Python venv with mani-skill (and the torch it brings) and a
# private copy of Mesa 25's lavapipe (SAPIEN 3.0.3 rejects Debian 12's Mesa 22.3; the system
# Mesa that our wgpu tests use stays as it is). Idempotent: a second run checks and returns.
#
#   bridges/maniskill/install.sh            # installs into $PACHS_MANISKILL_HOME
#   PACHS_MANISKILL_HOME=/opt/ms bridges/maniskill/install.sh
#
# Prints the home folder on its last line. Source `bridges/maniskill/env.sh` to use it.
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
HOME_DIR="${PACHS_MANISKILL_HOME:-$HOME/.cache/pachs-maniskill}"
VENV="$HOME_DIR/venv"
MESA="$HOME_DIR/mesa"
STAMP="$HOME_DIR/installed"
mkdir -p "$HOME_DIR"

want="$(sha256sum "$HERE/requirements.txt" "$HERE/install.sh" | sha256sum | cut -c1-16)"
if [[ -f "$STAMP" && "$(cat "$STAMP")" == "$want" ]] && "$VENV/bin/python" -c 'import mani_skill, sapien' 2>/dev/null; then
    echo "bridges/maniskill: already installed in $HOME_DIR" >&2
    echo "$HOME_DIR"
    exit 0
fi
t0=$(date +%s)

# 1. The venv (mani-skill 3.0.1 brings torch, the registry's CUDA build: about 3 GB of
#    nvidia-* wheels; it runs on the CPU).
PY="${PYTHON:-python3}"
if [[ ! -x "$VENV/bin/python" ]]; then
    "$PY" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --upgrade pip >&2
"$VENV/bin/python" -m pip install -q -r "$HERE/requirements.txt" >&2

# 2. Mesa 25's lavapipe from Debian's bookworm-backports, unpacked into $MESA with a private
#    apt configuration (no change to /etc/apt or to the installed packages).
if [[ ! -f "$MESA/icd.json" ]]; then
    APT="$HOME_DIR/apt"
    mkdir -p "$APT/lists/partial" "$APT/cache/archives/partial" "$APT/debs" "$MESA"
    cat > "$APT/sources.list" <<'EOF'
deb http://deb.debian.org/debian bookworm main
deb http://deb.debian.org/debian bookworm-backports main
EOF
    opts=(-o "Dir::Etc::SourceList=$APT/sources.list" -o "Dir::Etc::SourceParts=-"
          -o "Dir::State::Lists=$APT/lists" -o "Dir::Cache=$APT/cache"
          -o "Debug::NoLocking=1" -o "APT::Get::List-Cleanup=0"
          -o "APT::Sandbox::User=root")
    apt-get "${opts[@]}" -qq update >&2
    (cd "$APT/debs" && apt-get "${opts[@]}" -qq download \
        mesa-vulkan-drivers/bookworm-backports libdrm2/bookworm-backports \
        libdrm-amdgpu1/bookworm-backports libllvm15/bookworm libvulkan1/bookworm >&2)
    for deb in "$APT/debs"/*.deb; do dpkg -x "$deb" "$MESA/root"; done
    lib="$(dirname "$(find "$MESA/root" -name libvulkan_lvp.so | head -1)")"
    [[ -n "$lib" && -f "$lib/libvulkan_lvp.so" ]] || { echo "no libvulkan_lvp.so in the backports Mesa" >&2; exit 1; }
    cat > "$MESA/icd.json" <<EOF
{"file_format_version": "1.0.0",
 "ICD": {"library_path": "$lib/libvulkan_lvp.so", "api_version": "1.3.0"}}
EOF
    echo "$lib" > "$MESA/libdir"
fi

# 3. Check: PushT-v1 builds and steps on the CPU.
source "$HERE/env.sh"
"$VENV/bin/python" - <<'EOF' >&2
import gymnasium as gym, mani_skill.envs  # noqa: F401
env = gym.make("PushT-v1", obs_mode="state", sim_backend="physx_cpu", render_backend="cpu",
               num_envs=1, control_mode="pd_ee_delta_pos")
env.reset(seed=0)
env.step(env.action_space.sample() * 0)
env.close()
print("bridges/maniskill: PushT-v1 builds and steps")
EOF
echo "$want" > "$STAMP"
echo "bridges/maniskill: installed in $(( $(date +%s) - t0 )) s" >&2
echo "$HOME_DIR"
