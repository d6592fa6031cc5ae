# Two entry points for a fresh machine:  `make demo`  and  `make test`.
# Both create .venv/ at the repository root and install everything they need.
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.installed

.PHONY: demo test install system-deps bench clean

demo: install
	$(VENV)/bin/equivreg demo

test: install
	$(PY) -m pytest

install: $(STAMP)

# Open3D needs the system library libusb-1.0 to import; jemalloc is the faster allocator for
# big CPU tensors (used by the benchmarks and training, optional otherwise).
system-deps:
	@if ! ldconfig -p | grep -q libusb-1.0.so.0; then \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq libusb-1.0-0 libjemalloc2; \
	fi

$(STAMP): pyproject.toml constraints.txt | system-deps
	test -x $(PY) || python3 -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -c constraints.txt torch==2.13.0
	$(PIP) install -q -c constraints.txt -e '.[test]'
	touch $(STAMP)

bench: install
	$(PY) benchmarks/bench_encoder.py

clean:
	rm -rf $(VENV) build src/*.egg-info .pytest_cache
