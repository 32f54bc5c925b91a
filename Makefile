# Two commands on a fresh machine (as root, or with sudo):  make demo  |  make test
# Both install what is needed first: system libraries (apt), a .venv, and the package with
# its dev extra through pip, pinned by constraints.txt (torch 2.13.0, the CPU build).

VENV     ?= .venv
PYTHON   ?= python3
APT_PKGS := libusb-1.0-0 libgomp1 chromium
STAMP    := $(VENV)/.installed
SUDO     := $(shell [ "$$(id -u)" = 0 ] || command -v sudo)

.PHONY: demo test install system-deps lint bench clean

demo: $(STAMP)
	$(VENV)/bin/infraslam demo

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q

install: $(STAMP)

system-deps:
	@if command -v apt-get >/dev/null 2>&1; then \
	  if ! dpkg -s $(APT_PKGS) >/dev/null 2>&1; then \
	    $(SUDO) apt-get update -qq && \
	    DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq --no-install-recommends $(APT_PKGS); \
	  fi; \
	else \
	  echo "no apt-get: install $(APT_PKGS) with your system's package manager"; \
	fi

$(STAMP): pyproject.toml constraints.txt | system-deps
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install -q --upgrade pip
	$(VENV)/bin/python -m pip install -q -c constraints.txt -e '.[dev]'
	touch $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	$(VENV)/bin/python benchmarks/simulator.py
	$(VENV)/bin/python benchmarks/backend.py --quick
	$(VENV)/bin/python benchmarks/stereo.py --quick
	$(VENV)/bin/python benchmarks/sonar.py --quick

clean:
	rm -rf $(VENV) build *.egg-info
