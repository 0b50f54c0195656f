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

test: build
	$(CARGO) test --workspace

# Until the cell's own processes land, the demo runs what exists: the config check, the IPC
# benchmark and a supervised cell of IPC probes (see README, "Status").
demo: build-release
	$(RELEASE)/cell check deploy/config/cell.toml
	$(RELEASE)/cell bench ipc
	$(RELEASE)/cell run --config tests/fixtures/probe_cell.toml --duration 5 \
		--iox-root /tmp/robotcell-demo/ --iox-prefix demo_

bench: build-release
	$(RELEASE)/cell bench ipc --json
	$(RELEASE)/cell bench control --json
	$(CARGO) bench --workspace

lint:
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
