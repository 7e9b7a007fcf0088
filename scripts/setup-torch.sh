#!/usr/bin/env bash
# Installs the pinned torch wheel (the tensor engine behind tch) into a per-user cache shared by
# every checkout, CI run and developer, and writes .cargo/config.toml so that plain `cargo build`
# and `cargo test` find it. Idempotent: a second run only checks.
#
#   RHANDS_TORCH_VENV=/path/to/venv   use (or create) this environment instead of the cache
#   LIBTORCH=/path/to/libtorch        use your own libtorch (e.g. a CUDA build); no venv is made
set -euo pipefail
TORCH_VERSION="2.15.0"
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cache="${XDG_CACHE_HOME:-$HOME/.cache}/rhands"
venv="${RHANDS_TORCH_VENV:-$cache/torch-$TORCH_VERSION}"
py="${PYTHON:-python3}"

if [ -n "${LIBTORCH:-}" ]; then
  libdir="$LIBTORCH/lib"
  [ -d "$libdir" ] || { echo "setup-torch: LIBTORCH=$LIBTORCH has no lib/ folder" >&2; exit 1; }
  env_lines="LIBTORCH = \"$LIBTORCH\"
LIBTORCH_CXX11_ABI = \"${LIBTORCH_CXX11_ABI:-1}\""
else
  if ! "$venv/bin/python" -W ignore -c "import torch, sys; sys.exit(0 if torch.__version__.split('+')[0] == '$TORCH_VERSION' else 1)" 2>/dev/null; then
    echo "setup-torch: installing torch==$TORCH_VERSION into $venv (once per machine, ~5 GB)" >&2
    mkdir -p "$(dirname "$venv")"
    lock="$venv.lock"
    # One installer at a time (several checkouts may set up at once).
    exec 9>"$lock"
    flock 9
    if ! "$venv/bin/python" -W ignore -c "import torch" 2>/dev/null; then
      rm -rf "$venv.partial"
      if ! "$py" -m venv "$venv.partial" 2>/dev/null; then
        # Debian's python3 ships venv/ensurepip separately.
        rm -rf "$venv.partial"
        if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
          echo "setup-torch: installing python3-venv (Debian)" >&2
          apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv python3-pip >/dev/null
        fi
        "$py" -m venv "$venv.partial" || { echo "setup-torch: '$py -m venv' fails; install python3-venv" >&2; exit 1; }
      fi
      "$venv.partial/bin/python" -m pip install --quiet --disable-pip-version-check "torch==$TORCH_VERSION"
      rm -rf "$venv"
      mv "$venv.partial" "$venv"
      # venv scripts hard-code their folder; the python binary and site-packages do not care.
    fi
    flock -u 9
  fi
  site="$("$venv/bin/python" -W ignore -c 'import torch, os; print(os.path.dirname(torch.__file__))')"
  abi="$("$venv/bin/python" -W ignore -c 'import torch; print(1 if torch._C._GLIBCXX_USE_CXX11_ABI else 0)')"
  libdir="$site/lib"
  env_lines="LIBTORCH = \"$site\"
LIBTORCH_CXX11_ABI = \"$abi\""
fi

mkdir -p "$root/.cargo"
tmp="$root/.cargo/config.toml.tmp"
cat >"$tmp" <<CFG
# Written by scripts/setup-torch.sh; not committed. Points tch at the pinned torch and bakes an
# rpath to its libraries into every binary, so no environment variables are needed at run time.
[env]
$env_lines
RHANDS_TORCH_LIB = "$libdir"

[target.'cfg(unix)']
rustflags = ["-C", "link-args=-Wl,-rpath,$libdir"]
CFG
mv "$tmp" "$root/.cargo/config.toml"
echo "setup-torch: torch libraries at $libdir" >&2
