#!/usr/bin/env bash
# The forward and gradient suites (and the roofline) on a GPU, reported apart from the CPU results.
#
#     benchmarks/gpu.sh [OUT] [run.py options...]     # OUT defaults to benchmarks/results-gpu
#     benchmarks/gpu.sh /tmp/bench-gpu-quick --quick
#
# Needs a CUDA build of jax (e.g. pip install -U "jax[cuda12]"); jaxcool itself never needs a GPU,
# and this script only runs where JAX sees one (it exits with status 3 otherwise). The peers
# (diffrax, SciPy, NumPy) are CPU comparisons and are left to run.py on the CPU. Larger batches than
# on the CPU: a GPU only fills up from thousands of trajectories. Device memory is in each case's
# "device_memory_MB" (peak_bytes_in_use) in OUT/bench.json; "peak_rss_MB" there is host memory.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-benchmarks/results-gpu}
if [ $# -gt 0 ]; then shift; fi
PY=${PYTHON:-python}

if ! JAX_PLATFORMS=cuda "$PY" -c 'import jax, sys; sys.exit(jax.devices()[0].platform != "gpu")' \
    >/dev/null 2>&1; then
  echo "gpu.sh: JAX sees no CUDA device here (JAX_PLATFORMS=cuda failed); nothing run" >&2
  exit 3
fi

# Allocate device memory on demand, so that peak_bytes_in_use is what each case used.
export JAX_PLATFORMS=cuda XLA_PYTHON_CLIENT_PREALLOCATE=false
exec "$PY" benchmarks/run.py --only forward,gradient,roofline \
  --batches 1,256,1024,4096 --batches32 1,256,1024,4096 --max-case-min 60 \
  --out "$OUT" "$@"
