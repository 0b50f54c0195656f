# robotcell: two commands set up a fresh Debian 12 machine and run the cell.
#   make demo   installs what is missing, builds, runs the simulated cell
#   make test   installs what is missing, builds, runs every test
#   make bench  the benchmarks (criterion and `cell bench`)
#   make lint   cargo fmt --check and clippy -D warnings

CARGO ?= cargo
RELEASE := target/release

.PHONY: deps build build-release test demo bench lint

deps:
	@./tools/install-deps.sh

build: deps
	$(CARGO) build --workspace --bins

build-release: deps
	$(CARGO) build --release --workspace --bins

# Unit and property tests run in debug (assert_no_alloc checks there); the integration tests
# drive the release binaries, as a cell would run them. Every test binary runs even when one
# fails, and the last line sums them all (the full output stays in target/test.log).
test: build build-release
	ROBOTCELL_BIN_DIR=$(CURDIR)/$(RELEASE) ./tools/test-summary.sh target/test.log \
		$(CARGO) test --workspace --no-fail-fast

# The paper's experiment: three screws touched one after another (deploy/scenarios).
demo: build-release
	$(RELEASE)/cell check deploy/config/cell.toml deploy/scenarios/*.toml
	$(RELEASE)/cell run --scenario deploy/scenarios/three_screws.toml --out out/three_screws

bench: build-release
	$(RELEASE)/cell bench ipc --json
	$(RELEASE)/cell bench control --json
	$(RELEASE)/cell bench run --json
	$(CARGO) bench --workspace

lint:
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
