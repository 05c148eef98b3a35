#!/usr/bin/env bash
# Install what the project needs on a fresh Debian 12 machine; a no-op when all is present.
# Debian supplies the compiled stack (dolfinx, petsc4py, mpi4py, numba, gmsh); .venv sees it
# through --system-site-packages and pip adds only what Debian lacks, held by constraints.txt.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(python3-dolfinx python3-dolfinx-mpc python3-gmsh python3-numba python3-meshio
  python3-scipy python3-matplotlib python3-pytest python3-pytest-xdist python3-venv python3-pip python3-tomli
  openmpi-bin libopenmpi-dev
  # OpenBLAS (single-threaded) in place of the reference BLAS/LAPACK: the channel's banded Cholesky
  # factors 2-5x faster (benchmarks/scenes_speed.md)
  libopenblas0-serial)

missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing Debian packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv on /usr/bin/python3 with Debian's site packages"
  /usr/bin/python3 -m venv --system-site-packages .venv
fi
echo "setup: installing the project (editable) into .venv"
.venv/bin/python -m pip install -qq --disable-pip-version-check -c constraints.txt -e ".[viz]"
.venv/bin/python - <<'PY'
import numpy, scipy, numba, gmsh, dolfinx, dolfinx_mpc, petsc4py, mpi4py
assert numpy.__file__.startswith("/usr/lib/python3/dist-packages"), "pip replaced Debian's numpy"
print(f"setup: ok (dolfinx {dolfinx.__version__}, numba {numba.__version__}, numpy {numpy.__version__}, gmsh {gmsh.__version__})")
PY
