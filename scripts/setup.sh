#!/usr/bin/env bash
# Create or reuse the project's virtual environment and the system packages it needs.
# Sourced by scripts/test and scripts/demo; safe to run again (it only does what is missing).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${FACECAST_VENV:-$ROOT/.venv}"

log() { printf 'facecast setup: %s\n' "$*" >&2; }

# System libraries: OpenGL/EGL for the client (software Mesa), fonts for text, Xvfb
# for rendering a real window without a display.
DEB_PACKAGES=(libgl1 libegl1 libgl1-mesa-dri libglx-mesa0 libegl-mesa0 libfreetype6 libfontconfig1 xvfb xauth)
missing=()
if command -v dpkg-query >/dev/null 2>&1; then
  for p in "${DEB_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
fi
if [ ${#missing[@]} -gt 0 ]; then
  SUDO=""
  [ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null 2>&1 && SUDO="sudo"
  if [ "$(id -u)" -eq 0 ] || [ -n "$SUDO" ]; then
    log "installing Debian packages: ${missing[*]}"
    $SUDO apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  else
    log "missing Debian packages ${missing[*]} and no root or sudo to install them;"
    log "ask an administrator to run: apt-get install ${missing[*]}"
  fi
fi

PY=""
for c in python3.13 python3.12 python3.11 python3; do
  # A version manager's shim may exist for a version that is not selected: it prints a
  # page of advice on stderr, which is not the user's concern while probing.
  if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
    PY="$c"; break
  fi
done
[ -n "$PY" ] || { log "facecast needs Python 3.11 or newer; none found on PATH"; exit 1; }

if [ ! -x "$VENV/bin/python" ]; then
  log "creating virtual environment $VENV ($("$PY" -c 'import sys; print("Python %d.%d" % sys.version_info[:2])'))"
  "$PY" -m venv "$VENV" || { log "could not create $VENV with $PY (on Debian: apt-get install python3-venv)"; exit 1; }
fi
stamp="$VENV/.facecast-installed"
want="$(cat "$ROOT/pyproject.toml" | sha256sum | cut -d' ' -f1) $ROOT"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  # pip's progress and warnings go to a log in the venv; only a failure shows its end.
  pip_log="$VENV/facecast-install.log"
  log "installing facecast and its dependencies into $VENV (log: $pip_log)"
  if ! "$VENV/bin/python" -m pip install --disable-pip-version-check --no-input \
      -e "$ROOT[test,plot,vmc]" >"$pip_log" 2>&1; then
    log "installing failed; the end of $pip_log:"
    grep -v "^WARNING: Location .* is ignored" "$pip_log" | tail -n 15 | sed 's/^/    /' >&2
    log "check the network or the package index (pip config list), then run this again"
    exit 1
  fi
  echo "$want" > "$stamp"
  log "installed; the commands are in $VENV/bin"
fi
# The tracker's compiled kernels: compiled now (some 20 s after an install or a change to
# them) rather than when a daemon tracks its first frame; loaded from numba's cache, this
# takes a fraction of a second.
kernel_log="$VENV/facecast-kernels.log"
if ! "$VENV/bin/python" -c "from tracker_server.vision import kernels; kernels.warm()" >"$kernel_log" 2>&1; then
  log "could not compile the tracker's kernels now (see $kernel_log); the tracker compiles them when it first runs"
fi
export PATH="$VENV/bin:$PATH"
export FACECAST_PYTHON="$VENV/bin/python"
