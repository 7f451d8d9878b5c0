# The two commands of the README: `make run` (train MPC_SAC with two actors on the static world)
# and `make test` (the whole test suite). Both run `make setup` first, which installs, once per
# machine into ~/.cache/mpcnav, libtorch (scripts/setup-libtorch.sh) and, for `make test`, the
# official Python MCAP reader the interop tests compare against (transition-log/interop/setup.sh)
# and the Python package's test environment (python/setup-test-env.sh: Gymnasium, SB3, pytest).

CARGO ?= cargo
RUN_ARGS ?= --actors 2

.PHONY: setup setup-test build run test bench lint

setup:
	@bash scripts/setup-libtorch.sh

setup-test: setup
	@bash transition-log/interop/setup.sh
	@bash python/setup-test-env.sh

build: setup
	$(CARGO) build --release --workspace --bins

run: build
	target/release/launcher $(RUN_ARGS)

# The end-to-end tests spawn the real binaries, so build them (and the Python package's native
# core, a library) before the tests run; then the Python package's tests (python/run-tests.sh).
# Tests build in the release profile, the one `make run` builds its binaries in, so whichever of
# the two commands runs second reuses the other's dependency tree (Zenoh, libtorch's bindings,
# rapier, clarabel, iceoryx2) instead of compiling it again in a second profile.
test: setup-test
	$(CARGO) build --release --workspace --bins --lib
	$(CARGO) test --release --workspace
	bash python/run-tests.sh release

bench: setup
	$(CARGO) bench --workspace

# In the release profile too, so the build scripts (libtorch's C++ bindings among them) and the
# proc-macros compile once for lints and tests alike.
lint: setup
	$(CARGO) fmt --all --check
	$(CARGO) clippy --release --workspace --all-targets -- -D warnings
	RUSTDOCFLAGS="-D warnings" $(CARGO) doc --release --workspace --no-deps
