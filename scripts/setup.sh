#!/usr/bin/env bash
# Create or reuse the project's virtual environment and the system packages it needs.
# Sourced by scripts/test and scripts/demo; safe to run again (it only does what is missing).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${FACECAST_VENV:-$ROOT/.venv}"

log() { printf 'facecast setup: %s\n' "$*" >&2; }

# System libraries: OpenGL/EGL for the client (software Mesa), fonts for text, Xvfb
# for rendering a real window without a display.
# Chromium and its driver run the browser viewer's tests (Playwright drives Debian's
# build: its own browser download cannot be used here).
DEB_PACKAGES=(libgl1 libegl1 libgl1-mesa-dri libglx-mesa0 libegl-mesa0 libfreetype6 libfontconfig1 xvfb xauth
  chromium chromium-driver)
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
      -e "$ROOT[tracker,client,test,plot,vmc]" >"$pip_log" 2>&1; then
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
# The browser viewer (web/): its npm dependencies as pinned in web/package-lock.json,
# bundled by esbuild into web/dist, which `tracker-server serve --web` serves. Built
# again only when its sources or the lock file changed.
web_stamp="$ROOT/web/dist/.facecast-built"
web_want="$(cat "$ROOT/web/package-lock.json" "$ROOT/web/build.mjs" "$ROOT"/web/src/* "$ROOT"/web/test/* 2>/dev/null | sha256sum | cut -d' ' -f1)"
if [ ! -f "$web_stamp" ] || [ "$(cat "$web_stamp")" != "$web_want" ]; then
  if command -v npm >/dev/null 2>&1 && command -v node >/dev/null 2>&1; then
    web_log="$VENV/facecast-web.log"
    log "building the browser viewer (web/, npm ci and esbuild; log: $web_log)"
    if (cd "$ROOT/web" && npm ci --no-audit --no-fund && node build.mjs) >"$web_log" 2>&1; then
      echo "$web_want" > "$web_stamp"
    else
      log "building web/ failed; the end of $web_log:"
      tail -n 15 "$web_log" | sed 's/^/    /' >&2
      log "serve --web needs it: check the npm registry's reachability, then run this again"
    fi
  else
    log "node and npm are missing: the browser viewer (serve --web) is not built; install nodejs and npm"
  fi
fi
export PATH="$VENV/bin:$PATH"
export FACECAST_PYTHON="$VENV/bin/python"
