#!/usr/bin/env bash
# Runs the Python package's tests (python/tests) against the native core that
# `cargo build --workspace --lib` built (target/<profile>/lib_core.so), the same code `pip install
# ./python` builds, without a second build of the dependency tree. The package is staged in
# target/<profile>/python/mpcnav (the sources linked, the core copied), so nothing is written
# into the source tree. The tests call the CLI binaries of the same profile (MPCNAV_BIN_DIR).
#   Usage: python/run-tests.sh [debug|release] [pytest args...]
set -euo pipefail

repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
profile="${1:-release}"
shift || true
target_dir="${CARGO_TARGET_DIR:-$repo_root/target}"
bin_dir="$target_dir/$profile"
cache_root="${MPCNAV_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/mpcnav}"
venv="${MPCNAV_PY_TEST:-$cache_root/py-test}"

fail() { echo "python/run-tests.sh: $*" >&2; exit 1; }

bash "$repo_root/python/setup-test-env.sh"
[[ -f "$bin_dir/lib_core.so" ]] || fail "$bin_dir/lib_core.so missing: run 'cargo build --workspace --lib' (with --release for the release profile; make test does)"

stage="$bin_dir/python"
rm -rf "$stage"
mkdir -p "$stage/mpcnav"
for f in "$repo_root"/python/mpcnav/*.py "$repo_root"/python/mpcnav/*.pyi "$repo_root"/python/mpcnav/py.typed; do
    [[ -e "$f" ]] && ln -s "$f" "$stage/mpcnav/"
done
cp "$bin_dir/lib_core.so" "$stage/mpcnav/_core.so"

# From the stage, so that `import mpcnav` is the staged package (python -m puts the working
# directory first on sys.path: from python/ it would find the sources without their core).
cd "$stage"
PYTHONPATH="$stage" MPCNAV_BIN_DIR="$bin_dir" exec "$venv/bin/python" -m pytest -q -p no:cacheprovider \
    -c "$repo_root/python/pyproject.toml" --rootdir "$repo_root/python" "$repo_root/python/tests" "$@"
