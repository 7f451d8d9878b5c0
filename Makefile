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
test: setup-test
	$(CARGO) build --workspace --bins --lib
	$(CARGO) test --workspace
	bash python/run-tests.sh debug

bench: setup
	$(CARGO) bench --workspace

lint: setup
	$(CARGO) fmt --all --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
	RUSTDOCFLAGS="-D warnings" $(CARGO) doc --workspace --no-deps
