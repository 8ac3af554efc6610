# The set-up commands of the README: `make demo`, `make test` and `make docs`.
# Everything installs into .venv from the package registries; nothing outside the tree.

PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
export VIRTUAL_ENV := $(abspath $(VENV))

.PHONY: demo test test-slow lint rust-test py-test build bench dist docs site docs-deps clean

$(VENV)/.installed: requirements-dev.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements-dev.txt
	$(PY) -m pip install -q --no-deps pyvista==0.49.1
	touch $@

build: $(VENV)/.installed
	$(VENV)/bin/maturin develop --release -q

demo: build
	$(VENV)/bin/shapematch demo --out out/demo

# Every picture in docs/ and the arrays beside it that tests/test_docs.py checks it by, the
# site, every code block of its pages run as written, and the built site checked (links and
# anchors, every page in Chromium).
docs: build
	$(PY) scripts/make_docs.py
	$(MAKE) site
	SHAPEMATCH_CI=1 $(PY) -m pytest -q -p no:cacheprovider tests/test_guides.py tests/test_docs.py \
	  tests/test_docs_site.py

$(VENV)/.docs-installed: requirements-docs.txt $(VENV)/.installed
	$(PY) -m pip install -q -r requirements-docs.txt
	touch $@

# Debian's MathJax (the site's maths, served from the site) and Chromium with its driver
# (tests/test_docs_site.py), where they are missing.
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
docs-deps:
	@if [ ! -f /usr/share/javascript/mathjax/MathJax.js ] || [ ! -x /usr/bin/chromedriver ]; then \
	  $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq \
	    libjs-mathjax chromium chromium-driver; fi

# The site into docs/_build/html (warnings are errors), with the Rust crate's API at rust/.
site: build $(VENV)/.docs-installed docs-deps
	rm -rf docs/_build/html docs/api docs/gallery docs/sg_execution_times.rst
	$(PY) -m sphinx -W --keep-going -q -b html docs docs/_build/html
	RUSTDOCFLAGS="-D warnings" cargo doc -p shapematch --no-deps -q
	rm -rf docs/_build/html/rust && cp -r target/doc docs/_build/html/rust

lint: $(VENV)/.installed
	cargo fmt --all --check
	cargo clippy --workspace --all-targets -- -D warnings
	$(VENV)/bin/ruff check python tests benchmarks examples scripts docs
	$(VENV)/bin/ruff format --check python tests benchmarks examples scripts docs

# The core's tests build in a target folder of their own: cargo locks a target folder per
# build, and `make test` compiles them beside the linter and the extension's release build
# (whose long single-threaded link would otherwise leave a core idle).
rust-test:
	CARGO_TARGET_DIR=target/rust-test cargo test -p shapematch --profile test-release

py-test: build
	$(PY) -m mypy.stubtest shapematch --concise --mypy-config-file pyproject.toml
	$(PY) -m pytest -n auto

test:
	$(MAKE) -j3 --output-sync=target rust-test lint build
	$(MAKE) py-test

# The 2 GB bounded-memory Dask run and the simulator's energy property test at 10⁴ steps with
# more examples (not part of `make test` or CI).
test-slow: build
	SHAPEMATCH_SLOW=1 $(PY) -m pytest tests/test_dask.py -k 2gb
	SHAPEMATCH_SLOW=1 $(PY) -m pytest tests/test_sim_energy.py -k no_example

$(VENV)/.bench-installed: requirements-bench.txt $(VENV)/.installed
	$(PY) -m pip install -q -r requirements-bench.txt
	touch $@

# The side-by-side tables with every installed peer, then the Rust kernels alone (criterion).
bench: build $(VENV)/.bench-installed
	$(PY) benchmarks/bench_svd.py
	$(PY) benchmarks/bench_align.py
	$(PY) benchmarks/bench_frames.py
	$(PY) benchmarks/bench_reorder.py
	$(PY) benchmarks/bench_memory.py
	$(PY) benchmarks/bench_rmsd_matrix.py
	$(PY) benchmarks/bench_torch.py
	$(PY) benchmarks/torch_gradient_errors.py
	cd benchmarks && ../$(PY) bench_peers.py
	cd benchmarks && ../$(PY) bench_procrustes.py
	cd benchmarks && ../$(PY) bench_md.py
	cd benchmarks && ../$(PY) bench_icp.py
	cargo bench -p shapematch --bench kernels

# An abi3 wheel and an sdist in dist/, then the wheel installed into a fresh venv with
# no build tools and imported from outside the source tree.
dist: $(VENV)/.installed
	rm -rf dist
	$(VENV)/bin/maturin build --release --sdist -o dist
	rm -rf /tmp/shapematch-wheel-check
	$(PYTHON) -m venv /tmp/shapematch-wheel-check
	/tmp/shapematch-wheel-check/bin/pip install -q dist/*.whl
	cd /tmp && /tmp/shapematch-wheel-check/bin/python -c "import shapematch, numpy; print('wheel ok', shapematch.__version__, shapematch.svd(numpy.eye(3)).S)"

clean:
	rm -rf target dist $(VENV)
