#!/usr/bin/env bash
# Installs the system libraries that the Python wheels load or build against, if missing
# (Debian/Ubuntu).
set -euo pipefail
need=()
ldconfig -p | grep -q 'libusb-1.0.so.0' || need+=(libusb-1.0-0)
ldconfig -p | grep -q 'libgomp.so.1' || need+=(libgomp1)
ldconfig -p | grep -q 'libGL.so.1' || need+=(libgl1)
ldconfig -p | grep -q 'libX11.so.6' || need+=(libx11-6)
# The extra `fast` (scikit-sparse) builds against SuiteSparse's CHOLMOD, whose supernodal
# Cholesky needs an optimized BLAS: Debian's reference BLAS makes it 5x slower.
[ -f /usr/include/suitesparse/cholmod.h ] || need+=(libsuitesparse-dev)
ldconfig -p | grep -q 'libopenblas.so.0' || need+=(libopenblas0-pthread)
if [ ${#need[@]} -eq 0 ]; then exit 0; fi
if ! command -v apt-get >/dev/null; then
  echo "missing system libraries: ${need[*]}; install them with your package manager" >&2
  exit 1
fi
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
echo "installing system libraries: ${need[*]}"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
