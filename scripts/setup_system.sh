#!/usr/bin/env bash
# Installs the system libraries that the Python wheels load or build against, if missing
# (Debian/Ubuntu).
set -euo pipefail
need=()
ldconfig -p | grep -q 'libusb-1.0.so.0' || need+=(libusb-1.0-0)
ldconfig -p | grep -q 'libgomp.so.1' || need+=(libgomp1)
ldconfig -p | grep -q 'libGL.so.1' || need+=(libgl1)
ldconfig -p | grep -q 'libX11.so.6' || need+=(libx11-6)
# Optional: the extra `fast` (scikit-sparse) builds against SuiteSparse's CHOLMOD, whose
# supernodal Cholesky needs an optimized BLAS (Debian's reference BLAS makes it 5x slower).
# Without them the package falls back to SuperLU.
want=()
[ -f /usr/include/suitesparse/cholmod.h ] || want+=(libsuitesparse-dev)
ldconfig -p | grep -q 'libopenblas.so.0' || want+=(libopenblas0-pthread)
if [ ${#need[@]} -eq 0 ] && [ ${#want[@]} -eq 0 ]; then exit 0; fi
if ! command -v apt-get >/dev/null; then
  if [ ${#need[@]} -gt 0 ]; then
    echo "missing system libraries: ${need[*]}; install them with your package manager" >&2
    exit 1
  fi
  echo "optional system libraries missing: ${want[*]} (the solver will use SuperLU)" >&2
  exit 0
fi
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
$SUDO apt-get update -qq || true
if [ ${#need[@]} -gt 0 ]; then
  echo "installing system libraries: ${need[*]}"
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi
if [ ${#want[@]} -gt 0 ]; then
  echo "installing optional system libraries: ${want[*]}"
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${want[@]}" >/dev/null \
    || echo "could not install ${want[*]}: the solver will use SuperLU" >&2
fi
