#!/bin/bash
# uail beside its peers (PyTorch, highway-env), one thread each, pinned to
# one core, back to back in one run, twice: the figures of
# docs/PERFORMANCE.md's side-by-side table.
#
#   UAIL=target/release/uail PY=venv/bin/python PEERS=../shared/reference/peers \
#     OUT=/tmp/sbs benches/side_by_side.sh
#
# PY needs torch and numpy (and highway-env for the simulator row). Every
# command's JSON lands in OUT; OUT/times.log has the start of each with the
# load average.
set -u
UAIL=${UAIL:-target/release/uail}
PY=${PY:-python3}
PEERS=${PEERS:-../shared/reference/peers}
OUT=${OUT:-/tmp/uail-side-by-side}
CORE=${CORE:-0}
mkdir -p "$OUT"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 THREADS=1 RAYON_NUM_THREADS=1
log() { echo "$(date -u +%H:%M:%S) load $(cut -d' ' -f1-3 /proc/loadavg) $*" | tee -a "$OUT/times.log"; }
pin() { taskset -c "$CORE" "$@"; }
for r in 1 2; do
  log "r$r torch camera"; pin "$PY" "$PEERS/camera_cnn_bench.py" > "$OUT/torch_cam_$r.json" 2> "$OUT/torch_cam_$r.err"
  log "r$r uail train";   pin "$UAIL" bench train --repeats 3 --json > "$OUT/uail_train_$r.json" 2> "$OUT/uail_train_$r.err"
  log "r$r torch mc";     pin "$PY" "$PEERS/mc_dropout_bench.py" --quick --no-wait --threads 1 > "$OUT/torch_mc_$r.json" 2> "$OUT/torch_mc_$r.err"
  log "r$r uail unc";     pin "$UAIL" bench uncertainty --iterations 5000 --json > "$OUT/uail_unc_$r.json" 2> "$OUT/uail_unc_$r.err"
  log "r$r torch bc";     pin "$PY" "$PEERS/bc_train_bench.py" --quick --no-wait --threads 1 --skip-imitation > "$OUT/torch_bc_$r.json" 2> "$OUT/torch_bc_$r.err"
  if "$PY" -c "import highway_env" 2> /dev/null; then
    log "r$r highway";    pin "$PY" "$PEERS/highway_bench.py" --quick --no-wait > "$OUT/hw_$r.json" 2> "$OUT/hw_$r.err"
  fi
  log "r$r uail env";     pin "$UAIL" bench env --frames 100000 --json > "$OUT/uail_env_$r.json" 2> "$OUT/uail_env_$r.err"
  log "r$r uail collect"; pin "$UAIL" bench collect --feature-frames 50000 --camera-frames 1000 --repeats 3 --json > "$OUT/uail_collect_$r.json" 2> "$OUT/uail_collect_$r.err"
done
# Feature training at the same batch as uail's (64), three pairs.
for r in 1 2 3; do
  log "bc64 torch $r"; pin "$PY" "$PEERS/bc_train_bench.py" --no-wait --threads 1 --skip-imitation --batch 64 --repeats 3 --epochs 1 > "$OUT/torch_bc64_$r.json" 2> "$OUT/torch_bc64_$r.err"
  log "bc64 uail $r";  pin "$UAIL" bench train --batch 64 --burn-steps 0 --steps 100 --repeats 3 --json > "$OUT/uail_train64_$r.json" 2> "$OUT/uail_train64_$r.err"
done
log done
