# Two commands for a newcomer: `make demo` and `make test`. Both install what is missing first.
PY      := .venv/bin/python
STAMP   := .venv/.setup-done
# Open MPI refuses root unless told; CI runs as root.
export OMPI_ALLOW_RUN_AS_ROOT := 1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM := 1
export OMPI_MCA_rmaps_base_oversubscribe := 1
# One BLAS thread per MPI rank / test process on a 2-core machine.
export OMP_NUM_THREADS := 1
export OPENBLAS_NUM_THREADS := 1

.PHONY: setup demo test test-long test-unit test-verification bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt tools/setup-env.sh
	bash tools/setup-env.sh
	touch $(STAMP)

# The pipeline on shipped defaults: fit and export the closure from the seed's tables, a coarse
# simple cubic DNS against Zick & Homsy, then settling in a section of the seed's channel with the
# exported closure.
demo: setup
	$(PY) -m closure.demo --out results/closure
	$(PY) -m fem_dns.cli run fem_dns/cases/simple_cubic_coarse.toml
	$(PY) -m dpm.cli run dpm/scenes/channel_section.toml --closure results/closure/closure.json \
	    --out results/dpm/channel_section
	@echo "demo outputs: results/closure/ (fit, closure CSV/JSON, Figs. 2 and 5), results/fem_dns/ (DNS record, fields), results/dpm/channel_section/ (porosity_xz.png, bed_height.png)"

# The unit and verification tests but the slowest and the mpirun ones, on both cores (one file per
# worker, so that a module's solved fixtures are computed once); the dpm kernels are compiled into
# Numba's cache first, so that the workers load them instead of each compiling its own.
test: setup
	$(PY) -m dpm.warmup
	$(PY) -m pytest -n 2 --dist loadfile -m "(unit or verification) and not long and not mpi" tests

# The rest: verification that takes minutes, and the mpirun jobs, one at a time.
test-long: setup
	$(PY) -m dpm.warmup
	$(PY) -m pytest -m "long or mpi" tests

test-unit: setup
	$(PY) -m pytest -m unit tests

test-verification: setup
	$(PY) -m pytest -m verification tests

# Each benchmarks/bench_*.py writes its table (.md, .csv) and figure (.png) next to itself.
# The peers (OpenFOAM MPPICFoam/DPMFoam, LIGGGHTS) are installed for benchmarks only.
bench: setup
	bash benchmarks/peers/install.sh
	@set -e; for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b; done

clean:
	rm -rf results .pytest_cache
	find . -name __pycache__ -prune -exec rm -rf {} +
