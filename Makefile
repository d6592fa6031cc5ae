# Two entry points for a fresh machine:  `make demo`  and  `make test`.
# Both create .venv/ at the repository root and install everything they need.
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.installed

.PHONY: demo test install system-deps bench weights-data train clean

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

# The shipped weights: prepare the training data, then train (resumable: rerun to continue).
DATA ?= data
SHARED ?= ../shared/data
JEMALLOC := $(firstword $(wildcard /usr/lib/x86_64-linux-gnu/libjemalloc.so.2 /usr/lib/aarch64-linux-gnu/libjemalloc.so.2))
weights-data: install
	@test -d /usr/share/sweethome3d/furniture || apt-get install -y -qq sweethome3d-furniture
	$(VENV)/bin/equivreg prepare procedural:1024 --out $(DATA)/procedural
	$(VENV)/bin/equivreg prepare /usr/share/sweethome3d/furniture --out $(DATA)/sh3d
	$(VENV)/bin/equivreg prepare $(SHARED)/modelnet10_voxels/modelnet10_vox32.npz --split train --out $(DATA)/mn10vox

PRESET ?= tiny
train: weights-data
	LD_PRELOAD=$(JEMALLOC) $(VENV)/bin/equivreg train --config $(PRESET) --no-progress

clean:
	rm -rf $(VENV) build src/*.egg-info .pytest_cache
