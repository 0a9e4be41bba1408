#!/usr/bin/env bash
# Install shellnoise and what it needs on Debian/Ubuntu (or any system with these libraries).
#   ./install.sh          the package (editable) with the realtime renderers and the viewer
#                         (what shellnoise demo and shellnoise view need), and their libraries
#   ./install.sh --test   also the test, validation and farm (Ray) extras
# (pip install shellnoise alone is the model and the Mitsuba plugins: no OpenGL, no GUI)
# System libraries: libLLVM >= 16 for Dr.Jit's LLVM backend (Debian 12's LLVM 15 aborts the
# process, see README "From Python"), EGL + Mesa for headless OpenGL, Xvfb for the viewer's tests.
set -euo pipefail
cd "$(dirname "$0")"
extras="realtime,viewer"
[[ "${1:-}" == "--test" ]] && extras="realtime,viewer,test,validate,farm"

have() { for f in "$@"; do [[ -e "$f" ]] && return 0; done; return 1; }
need=()
python3 - <<'PY' || need+=(libllvm19)
import importlib.util, sys
spec = importlib.util.spec_from_file_location("llvm", "mi_shellnoise/mitsuba/llvm.py")
m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)
sys.exit(0 if m.candidates() else 1)
PY
have /usr/lib/*/libEGL.so.1 /usr/lib/libEGL.so.1 || need+=(libegl1)
have /usr/lib/*/dri/swrast_dri.so /usr/lib/*/dri/llvmpipe_dri.so || need+=(libgl1-mesa-dri)
command -v Xvfb >/dev/null 2>&1 || need+=(xvfb)
if ((${#need[@]})); then
  if command -v apt-get >/dev/null 2>&1; then
    SUDO=""; [[ $(id -u) -ne 0 ]] && SUDO="sudo"
    echo "install.sh: installing ${need[*]} with apt-get"
    $SUDO apt-get update -qq || true
    $SUDO apt-get install -y -qq "${need[@]}"
  else
    echo "install.sh: please install: ${need[*]} (LLVM >= 16, EGL, Mesa, Xvfb)" >&2
  fi
fi
python3 -m pip install -q -e ".[${extras}]"
