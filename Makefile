# robotcell: two commands set up a fresh Debian 12 machine and run the cell.
#   make demo        installs what is missing, builds, runs the simulated three-screw experiment
#   make test        installs what is missing, builds, runs the fast tier of the tests
#   make test-long   the long tier: real-time runs, full-size campaigns and benches
#   make deb         the Debian package, target/debian/robotcell_VERSION_amd64.deb
#   make bench       the benchmarks (criterion and `cell bench`), on release binaries
#   make lint        cargo fmt --check and clippy -D warnings
#   make docs        the book (docs/, mdBook) in target/book, its command-line reference rewritten
#
# The demo and both tiers share one build: the `checked` profile (release optimisation with
# debug assertions and overflow checks, Cargo.toml), in target/checked.

CARGO ?= cargo
PROFILE := checked
BIN := target/$(PROFILE)
RELEASE := target/release

.PHONY: deps build build-release test test-long demo bench lint fmt-check clippy deb docs

deps:
	@./tools/install-deps.sh

# Binaries, test targets and examples in one invocation: one feature resolution
# (dev-dependencies included), so the test run finds everything built, examples included
# (`cargo test` compiles them), and the binaries are the ones `cargo test` would build; built
# with --bins alone, 131 crates compiled twice.
build: deps
	$(CARGO) build --profile $(PROFILE) --workspace --bins --tests --examples

build-release: deps
	$(CARGO) build --release --workspace --bins

# The Debian package (tools/make-deb.sh): target/debian/robotcell_VERSION_amd64.deb, its
# -dbgsym, and lintian's verdict.
deb: build-release
	@./tools/install-deps.sh deb
	./tools/make-deb.sh release

# A tier is a choice of tests, never a looser assertion: the long tier is the tests marked
# #[ignore = "long tier: ..."] (docs/src/development/tests.md).
test: build
	ROBOTCELL_BIN_DIR=$(CURDIR)/$(BIN) ./tools/test-tier.sh fast

# The long tier's package test also needs make-deb's tools and a container (install-deps groups).
test-long: build
	@./tools/install-deps.sh deb nspawn
	ROBOTCELL_BIN_DIR=$(CURDIR)/$(BIN) ./tools/test-tier.sh long

# The paper's experiment: three screws touched one after another (deploy/scenarios).
demo: build
	$(BIN)/cell check deploy/config/cell.toml deploy/scenarios/*.toml
	$(BIN)/cell run --scenario deploy/scenarios/three_screws.toml --out out/three_screws

# The book: each binary rewrites its command-line reference page from its clap definitions
# (`--help-markdown`, beside the man pages), then mdBook builds target/book and fails on a
# warning. tests/docs.rs checks the pages against the code and every link.
MDBOOK := target/tools/bin/mdbook
CLI_BINARIES := cell cell-controller cell-supervisor cell-screw-vision cell-camera cell-kinect cell-world-sim cell-bridge

docs: build
	@./tools/install-deps.sh docs
	@for b in $(CLI_BINARIES); do $(BIN)/$$b --help-markdown > docs/src/reference/cli/$$b.md || exit 1; done
	@$(MDBOOK) build docs > target/mdbook.log 2>&1; status=$$?; cat target/mdbook.log; \
	    [ $$status -eq 0 ] && ! grep -qE '\b(WARN|ERROR)\b' target/mdbook.log
	@echo "make docs: the book is in target/book/index.html"

bench: build-release
	$(RELEASE)/cell bench ipc --json
	$(RELEASE)/cell bench control --json
	$(RELEASE)/cell bench run --json
	$(CARGO) bench --workspace

fmt-check:
	$(CARGO) fmt --all -- --check

# On the checked profile, so build scripts (OpenCV's binding generator among them) and their
# outputs are those of the build.
clippy: deps
	$(CARGO) clippy --profile $(PROFILE) --workspace --all-targets -- -D warnings

lint: fmt-check clippy
