#!/usr/bin/env bash
# Installs the libtorch that `tch` 0.26 needs (PyTorch 2.13.0 from PyPI) once per machine, into a
# cache outside the repository, and points this checkout at it through the `.libtorch` link that
# `.cargo/config.toml` names. Idempotent: a second run only re-checks and re-links.
#
# Why PyPI: it is the one source of libtorch this project can rely on (no other downloads). The
# CUDA wheel runs on CPU-only machines too and uses a GPU when one is present.
set -euo pipefail

TORCH_VERSION=2.13.0
cache_root="${MPCNAV_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/mpcnav}"
venv="$cache_root/torch-$TORCH_VERSION"
repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

fail() { echo "setup-libtorch: $*" >&2; exit 1; }

find_torch_dir() {
  "$venv/bin/python" - <<'PY' 2>/dev/null
import importlib.util, os
spec = importlib.util.find_spec("torch")
print(os.path.dirname(spec.origin))
PY
}

installed_version() {
  "$venv/bin/python" -c 'import importlib.metadata as m; print(m.version("torch"))' 2>/dev/null || true
}

if [ ! -x "$venv/bin/python" ] || [ "$(installed_version)" != "$TORCH_VERSION" ]; then
  command -v python3 >/dev/null || fail "python3 not found: install Python 3 (with venv and pip) and rerun"
  echo "setup-libtorch: installing torch==$TORCH_VERSION into $venv (once per machine, ~5 GB, a few minutes)" >&2
  mkdir -p "$cache_root"
  # Install into a scratch venv and move it into place only when complete, so an interrupted
  # install never leaves a half-populated cache that a later run would trust.
  scratch="$venv.partial.$$"
  rm -rf "$scratch"
  trap 'rm -rf "$scratch"' EXIT
  python3 -m venv "$scratch" || fail "python3 -m venv failed: install the venv module (apt-get install python3-venv) and rerun"
  "$scratch/bin/python" -m pip install --quiet --disable-pip-version-check "torch==$TORCH_VERSION" \
    || fail "pip install torch==$TORCH_VERSION failed (network or PyPI?): check pip's message above and rerun 'make setup'"
  rm -rf "$venv"
  # A venv's scripts hard-code its path; rebuild it in place at the final path after the move.
  mv "$scratch" "$venv"
  trap - EXIT
  python3 -m venv --upgrade "$venv" >/dev/null 2>&1 || true
  [ "$(installed_version)" = "$TORCH_VERSION" ] || fail "torch $TORCH_VERSION not importable from $venv after install: remove $venv and rerun"
fi

torch_dir="$(find_torch_dir)" || fail "cannot locate the torch package in $venv: remove $venv and rerun"
[ -f "$torch_dir/lib/libtorch_cpu.so" ] || fail "$torch_dir/lib/libtorch_cpu.so missing: remove $venv and rerun"

ln -sfn "$torch_dir" "$repo_root/.libtorch"
echo "setup-libtorch: libtorch $TORCH_VERSION ready at $torch_dir (linked as .libtorch)" >&2
