# Sourced by the example scripts: creates (or reuses) ./.venv with Python >= 3.12 and installs the project.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
find_python() {
  for cand in "${PYTHON:-}" python3.12 python3.13; do
    if [ -n "$cand" ] && command -v "$cand" >/dev/null 2>&1 && "$cand" -c 'import sys; sys.exit(sys.version_info < (3, 12))' 2>/dev/null; then
      command -v "$cand"; return
    fi
  done
  for cand in "$HOME"/.pyenv/versions/3.12*/bin/python3.12 /usr/local/bin/python3.12; do
    if [ -x "$cand" ]; then echo "$cand"; return; fi
  done
  echo "error: Python >= 3.12 not found (lerobot 0.6 needs it); set PYTHON=/path/to/python3.12" >&2
  exit 1
}
if [ ! -x .venv/bin/python ]; then
  "$(find_python)" -m venv .venv
fi
# pip unpacks and builds on the project's disk (several GB for torch's CUDA wheels), not in a small /tmp
pip_tmp="$PWD/.venv/pip-tmp"
mkdir -p "$pip_tmp"
if ! .venv/bin/python -c 'import importlib.util, sys; sys.exit(importlib.util.find_spec("torch") is None)'; then
  free_gb=$(df -Pk "$pip_tmp" | awk 'NR == 2 {print int($4 / 1048576)}')
  if [ "${free_gb:-0}" -lt 12 ]; then
    echo "warning: $PWD has ${free_gb} GB free; installing torch with its CUDA wheels takes about 12 GB" \
      "(the wheels and the venv); pip fails with 'No space left on device' below that" >&2
  fi
fi
TMPDIR="$pip_tmp" .venv/bin/python -m pip install -q --no-cache-dir --upgrade pip
TMPDIR="$pip_tmp" .venv/bin/python -m pip install -q --no-cache-dir -e ".[test]"
rm -rf "$pip_tmp"
export MUJOCO_GL="${MUJOCO_GL:-egl}" HF_HUB_OFFLINE="${HF_HUB_OFFLINE:-1}"
