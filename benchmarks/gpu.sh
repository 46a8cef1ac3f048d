#!/usr/bin/env bash
# dpsac's GPU check: how fast dpsac trains on one NVIDIA GPU (H100 class), measured in under 5 minutes.
#
# What it measures, with `python -m dpsac.bench` (HalfCheetah-v5, 256x256 MLPs, batch 256, one update per
# environment step; each measurement in a fresh process, one at a time, the compile left out):
#   e2e         DP-SAC, one run, end to end                    target >= 1,000 env-steps/s
#   population  20 DP-SAC runs, 20 seeds in one process with
#               their networks stacked (and 1 seed beside it)  target >= 10,000 env-steps/s, all 20 together
#   update      the update-only microbenchmark on the GPU: ms per update of SAC, DP-SAC and TD3, and of DP-SAC
#               with bfloat16 matmuls (tensor cores) (no target)
#   others      SAC and TD3, one run each, end to end, for comparison (no target)
#   procpop     the population again, each seed's task stepped in a process of its own (--env-processes):
#               whether parallel stepping pays with this many cores (no target)
# They run in that order, the targets first. Each part has its own time limit (`timeout`), and all of them
# together DPSAC_GPU_BUDGET seconds (default 270) after the installation, so one slow part cannot eat the
# others' time. The step counts keep the whole within about 4 minutes at speeds as low as 300 env-steps/s for
# one run and 2,000 together for the population.
#
# How to run it (from anywhere; it works in the checkout it belongs to):
#   bash benchmarks/gpu.sh                     # a GPU machine with internet: installs dpsac[cuda] into the
#                                              #   active virtualenv, else into .venv (created if missing)
#   bash benchmarks/fetch_gpu_wheels.sh        # an offline GPU machine that has Python 3.12 with JAX, optax
#                                              #   and numpy: run this first where PyPI is reachable, carry
#   bash benchmarks/gpu.sh                     #   .whl/ along, then this there: it pip-installs .whl/ into
#                                              #   /tmp/site (never jax or jaxlib) and uses the machine's JAX
#   DPSAC_GPU_SMOKE=1 bash benchmarks/gpu.sh   # no GPU: the same script end to end on the CPU, tiny step
#                                              #   counts, Hopper-v5, populations of 1 and 2; no target judged
#
# What it prints: the versions and the device JAX sees, each part's output as it runs, then a summary: the
# figures next to their targets (PASS / BELOW TARGET), every part's status (ok, FAILED, TIMED OUT, SKIPPED)
# and the log folder: $OUT when set, else a new temporary folder, with one log per part and summary.txt.
# Exit status: 0 every figure measured and every target met; 1 a part failed, timed out or was skipped;
# 2 every figure measured but a target missed.
#
# Settings, all optional (environment): OUT (the log folder); PYTHON (the interpreter); DPSAC_GPU_INSTALL
# (auto, offline, online or none; auto: offline where .whl/ has wheels and the interpreter is CPython 3.12,
# none in smoke mode, else online); DPSAC_GPU_SITE (the offline target, default /tmp/site); DPSAC_GPU_BUDGET
# (seconds); DPSAC_GPU_PARTS (a subset of "e2e population update others procpop"); DPSAC_GPU_THREADS (the --threads
# of dpsac bench; default: every core, so that no process is pinned to a few of them).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD

SMOKE=${DPSAC_GPU_SMOKE:-0}
BUDGET=${DPSAC_GPU_BUDGET:-270}
PARTS=${DPSAC_GPU_PARTS:-e2e population update others procpop}
SITE=${DPSAC_GPU_SITE:-/tmp/site}
KILL_AFTER=10  # seconds between timeout's SIGTERM (a trainer checkpoints and stops) and its SIGKILL
export PYTHONUNBUFFERED=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_ROOT_USER_ACTION=ignore

WORK=$(mktemp -d "${TMPDIR:-/tmp}/dpsac-gpu.XXXXXX")
trap 'rm -rf "$WORK"' EXIT
export DPSAC_CACHE_DIR="$WORK/cache"  # JAX's compilation cache: shared by the parts, out of the checkout
if [ -n "${OUT:-}" ]; then
  LOGS=$OUT
else
  LOGS=$(mktemp -d "${TMPDIR:-/tmp}/dpsac-gpu-logs.XXXXXX")
fi
mkdir -p "$LOGS"

if [ "$SMOKE" = 1 ]; then
  DEVICE=cpu ENV_ID=Hopper-v5 THREADS=${DPSAC_GPU_THREADS:-1}
  POP=(1 2)
  E2E=(--warmup 300 --steps 300 --skip 50)
  POP_ARGS=(--warmup 300 --pop-steps 300 --skip 50)  # >= 2 logged rows (every 250 steps) after the skip
  OTHERS=(--warmup 300 --steps 300 --skip 50)
  export JAX_PLATFORMS=cpu
else
  DEVICE=cuda ENV_ID=HalfCheetah-v5 THREADS=${DPSAC_GPU_THREADS:-$(nproc)}
  POP=(1 20)
  E2E=(--warmup 1000 --steps 3000 --skip 500)          # 2,500 steps measured: ~10 s at 300 steps/s
  POP_ARGS=(--warmup 1000 --pop-steps 1500 --skip 500)  # 20 x 1,500 steps: ~15 s at 2,000 together
  OTHERS=(--warmup 1000 --steps 2000 --skip 500)
  # dpsac bench's workers default JAX_PLATFORMS to cpu when it is unset (dpsac.bench.process.xla_threads), which
  # would hide the GPU from --device cuda; set, it is left alone
  export JAX_PLATFORMS=${JAX_PLATFORMS:-cuda,cpu}
fi
NPOP=${POP[${#POP[@]} - 1]}
TARGET_ONE=1000 TARGET_POP=10000

say() { echo "gpu.sh: $*"; }
die() {
  echo "gpu.sh: $*" >&2
  exit 1
}
is_cp312() { "$1" -c 'import sys; sys.exit(sys.implementation.name != "cpython" or sys.version_info[:2] != (3, 12))' 2>/dev/null; }
has_wheels() { compgen -G ".whl/*.whl" >/dev/null; }

# --- installation

mode=${DPSAC_GPU_INSTALL:-auto}
if [ "$mode" = auto ]; then
  if has_wheels && is_cp312 "${PYTHON:-python3}"; then
    mode=offline
  elif [ "$SMOKE" = 1 ]; then
    mode=none
  else
    mode=online
  fi
fi
case $mode in
  offline) PY=${PYTHON:-python3} ;;
  online)
    if [ -n "${PYTHON:-}" ]; then
      PY=$PYTHON
    elif [ -n "${VIRTUAL_ENV:-}" ]; then
      PY=$VIRTUAL_ENV/bin/python
    else
      [ -x .venv/bin/python ] || python3 -m venv .venv
      PY=$ROOT/.venv/bin/python
    fi
    ;;
  none)
    if [ -n "${PYTHON:-}" ]; then
      PY=$PYTHON
    elif [ -x .venv/bin/python ]; then
      PY=$ROOT/.venv/bin/python
    else
      PY=python3
    fi
    ;;
  *) die "DPSAC_GPU_INSTALL=$mode: use auto, offline, online or none" ;;
esac
command -v timeout >/dev/null || die "needs timeout (GNU coreutils)"
command -v "$PY" >/dev/null || die "no Python interpreter $PY"

install_offline() {
  is_cp312 "$PY" || die "the wheels in .whl/ are for CPython 3.12; $PY is not: set PYTHON to a python3.12"
  "$PY" -c 'import jax, optax, numpy' \
    || die "an offline install uses the machine's JAX, optax and numpy, and $PY cannot import them"
  local wheels=() w
  for w in .whl/*.whl; do
    case ${w##*/} in
      jax-* | jaxlib-* | jax_cuda* | jax_plugins* | numpy-* | optax-*) say "not installing ${w##*/}: the machine's own is used" ;;
      *) wheels+=("$w") ;;
    esac
  done
  say "installing ${#wheels[@]} wheels from .whl/ into $SITE (offline)"
  "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$SITE" "${wheels[@]}"
}

install_online() {
  if "$PY" -c '
import jax, dpsac, gymnasium, mujoco, safetensors, tensorboardX, tqdm
raise SystemExit(jax.default_backend() != "gpu")' 2>/dev/null; then
    say "dpsac and a CUDA JAX are already installed for $PY"
  else
    say "installing dpsac[cuda] for $PY (pip install -e '.[cuda]')"
    "$PY" -m pip install -q -e "${ROOT}[cuda]" \
      || die "pip install failed; offline, run benchmarks/fetch_gpu_wheels.sh where PyPI is reachable and bring .whl/"
  fi
}

if ! {
  say "install mode $mode, interpreter $PY, logs in $LOGS"
  case $mode in
    offline) install_offline ;;
    online) install_online ;;
    none) say "nothing installed (smoke mode, or DPSAC_GPU_INSTALL=none)" ;;
  esac
} 2>&1 | tee "$LOGS/install.log"; then
  die "the installation failed (log: $LOGS/install.log)"
fi
# PYTHONPATH set here, not in the piped (sub)shell above
if [ "$mode" = offline ]; then
  export PYTHONPATH="$SITE:$ROOT/src${PYTHONPATH:+:$PYTHONPATH}"
else
  export PYTHONPATH="$ROOT/src${PYTHONPATH:+:$PYTHONPATH}"  # this checkout is what gets measured
fi

# --- the parts, each under `timeout`, all within the budget

DEADLINE=$((SECONDS + BUDGET))
declare -A STATUS=()

part() {  # part NAME CAP_SECONDS COMMAND...: run COMMAND under a limit, its output on screen and in NAME.log
  local name=$1 cap=$2 left limit rc t0
  shift 2
  local log="$LOGS/$name.log"
  left=$((DEADLINE - SECONDS - KILL_AFTER))
  limit=$((cap < left ? cap : left))
  if [ "$limit" -lt 20 ]; then
    STATUS[$name]="SKIPPED (the ${BUDGET} s budget ran out)"
    say "== $name: ${STATUS[$name]}" | tee "$log"
    return 0
  fi
  echo
  say "== $name (limit ${limit} s): $*" | tee "$log"
  t0=$SECONDS
  set +e
  timeout -k "$KILL_AFTER" "$limit" "$@" 2>&1 | tee -a "$log"
  rc=${PIPESTATUS[0]}
  set -e
  case $rc in
    0)
      if grep -q "failed: " "$log"; then
        STATUS[$name]="FAILED (a measurement failed; see its log)"
      else
        STATUS[$name]="ok ($((SECONDS - t0)) s)"
      fi
      ;;
    124 | 137) STATUS[$name]="TIMED OUT after ${limit} s (its figures are missing or partial)" ;;
    *) STATUS[$name]="FAILED (exit status $rc)" ;;
  esac
  say "== $name: ${STATUS[$name]}" | tee -a "$log"
}

wanted() { [[ " $PARTS " == *" $1 "* ]]; }
for p in $PARTS; do
  case $p in
    e2e | population | update | others | procpop | none) ;;
    *) die "DPSAC_GPU_PARTS: $p is none of e2e, population, update, others, procpop (or none)" ;;
  esac
done

cat >"$WORK/preflight.py" <<'EOF'
import importlib
import os
import platform
import sys
import time

device, env_id = sys.argv[1], sys.argv[2]
print(f"python {platform.python_version()} ({sys.executable})")
import jax
import jaxlib
import numpy
import optax

print(f"jax {jax.__version__}, jaxlib {jaxlib.__version__}, optax {optax.__version__}, numpy {numpy.__version__}")
for name in ("mujoco", "gymnasium", "safetensors", "tensorboardX", "tqdm", "dpsac"):
    m = importlib.import_module(name)
    print(f"{name} {getattr(m, '__version__', '?')} from {os.path.dirname(m.__file__ or '?')}")
try:
    backend = jax.default_backend()
except RuntimeError as e:  # JAX_PLATFORMS names cuda, and JAX could not start it
    sys.exit(f"preflight: JAX could not start its GPU backend: {e}")
print(f"JAX_PLATFORMS={os.environ.get('JAX_PLATFORMS', '')}: default backend {backend}, devices {jax.devices()}")
if device == "cuda" and backend != "gpu":
    sys.exit(
        "preflight: JAX sees no GPU; on a GPU machine install a CUDA JAX (pip install 'dpsac[cuda]'), "
        "or run the smoke mode on a CPU (DPSAC_GPU_SMOKE=1)"
    )
print(f"device 0: {jax.devices()[0].device_kind}")
n = 4096 if backend == "gpu" else 512
a = jax.numpy.ones((n, n), jax.numpy.float32)
f = jax.jit(lambda x: x @ x)
jax.block_until_ready(f(a))
t = time.perf_counter()
for _ in range(10):
    out = f(a)
jax.block_until_ready(out)
print(f"float32 {n}x{n} matmul: {2 * n**3 * 10 / (time.perf_counter() - t) / 1e12:.1f} TFLOP/s")
import gymnasium as gym

env = gym.make(env_id)
env.reset(seed=0)
for _ in range(10):
    env.step(env.action_space.sample())
print(f"{env_id}: steps")
EOF

echo
say "dpsac GPU check: $ENV_ID on $DEVICE$([ "$SMOKE" = 1 ] && echo " (SMOKE MODE: CPU, tiny step counts, no target judged)"), budget ${BUDGET} s"
REV=$(git rev-parse --short HEAD 2>/dev/null || echo unknown)
[ -z "$(git status --porcelain --untracked-files=no 2>/dev/null)" ] || REV="$REV+changes"
GPU="the CPU"
if [ "$DEVICE" = cuda ] && command -v nvidia-smi >/dev/null; then
  {
    timeout 20 nvidia-smi --query-gpu=name,driver_version,memory.used,memory.total,utilization.gpu --format=csv || true
    timeout 20 nvidia-smi --query-compute-apps=pid,process_name,used_memory --format=csv || true
  } 2>&1 | tee "$LOGS/nvidia-smi.log"
  GPU=$(timeout 20 nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null | head -1 || true)
fi
say "checkout $REV, $(date -u '+%Y-%m-%d %H:%M UTC'), $(nproc) cores, --threads $THREADS"

part preflight 60 "$PY" "$WORK/preflight.py" "$DEVICE" "$ENV_ID"
[[ ${STATUS[preflight]} == ok* ]] || die "preflight: ${STATUS[preflight]}; nothing measured (log: $LOGS/preflight.log)"

BENCH=("$PY" -m dpsac.bench --device "$DEVICE" --env "$ENV_ID" --threads "$THREADS")
if wanted e2e; then part e2e 75 "${BENCH[@]}" --only e2e --libs dpsac "${E2E[@]}"; fi
if wanted population; then
  part population 120 "${BENCH[@]}" --only population --population "${POP[@]}" "${POP_ARGS[@]}"
fi
if wanted update; then part update 90 "${BENCH[@]}" --only update --libs sac dpsac td3 dpsac-bf16; fi
if wanted others; then part others 90 "${BENCH[@]}" --only e2e --libs sac td3 "${OTHERS[@]}"; fi
if wanted procpop; then
  part procpop 90 "${BENCH[@]}" --only population --population "$NPOP" "${POP_ARGS[@]}" --env-processes
fi

# --- the summary, from the logs

logf() { if [ -f "$LOGS/$1.log" ]; then cat "$LOGS/$1.log"; fi; }
e2e_sps() { logf "$1" | awk -v a="$2" '$1 == "dpsac" && $2 == a && $4 == "steps/s" { v = $3 } END { print v }'; }
pop_sps() { logf "${3:-population}" | awk -v n="$1" -v f="$2" '$1 == n && $2 == "seeds" && $4 == "steps/s" { v = $f } END { print v }'; }
update_ms() { logf update | awk -v a="$1" '$1 == a && $3 == "ms" { v = $2 } END { print v }'; }
dash() { echo "${1:--}"; }
meets() { awk -v v="$1" -v t="$2" 'BEGIN { exit !(v + 0 >= t + 0) }'; }

judge() {  # judge VALUE TARGET
  if [ -z "$1" ]; then
    echo "NOT MEASURED"
  elif [ "$SMOKE" = 1 ]; then
    echo "(smoke mode: not judged)"
  elif meets "$1" "$2"; then
    echo "PASS"
  else
    echo "BELOW TARGET"
  fi
}

one=$(e2e_sps e2e dpsac)
pop_one=$(pop_sps 1 3)
pop_all=$(pop_sps "$NPOP" 7)
pop_each=$(pop_sps "$NPOP" 3)
{
  echo
  echo "== dpsac GPU check: $ENV_ID on ${GPU:-?} (device $DEVICE), checkout $REV$([ "$SMOKE" = 1 ] && echo ", SMOKE MODE")"
  printf '  %-44s %10s env-steps/s   target >= %6s   %s\n' "DP-SAC, one run:" "${one:--}" "$TARGET_ONE" \
    "$(judge "$one" "$TARGET_ONE")"
  printf '  %-44s %10s env-steps/s   target >= %6s   %s\n' "DP-SAC, $NPOP seeds in one process, together:" \
    "${pop_all:--}" "$TARGET_POP" "$(judge "$pop_all" "$TARGET_POP")"
  echo "    (${pop_each:--} per seed; the population part's 1-seed run: ${pop_one:--} env-steps/s)"
  printf '  %-44s sac %s   dpsac %s   td3 %s   dpsac-bf16 %s\n' "update only, ms per update:" \
    "$(dash "$(update_ms sac)")" "$(dash "$(update_ms dpsac)")" "$(dash "$(update_ms td3)")" \
    "$(dash "$(update_ms dpsac-bf16)")"
  printf '  %-44s sac %s   td3 %s   env-steps/s\n' "SAC and TD3, one run each:" \
    "$(dash "$(e2e_sps others sac)")" "$(dash "$(e2e_sps others td3)")"
  printf '  %-44s %10s env-steps/s together\n' "the $NPOP seeds, each task in its own process:" \
    "$(dash "$(pop_sps "$NPOP" 7 procpop)")"
  echo "  parts:"
  for p in preflight e2e population update others procpop; do
    if [ -n "${STATUS[$p]:-}" ]; then
      echo "    $p: ${STATUS[$p]}"
    else
      echo "    $p: not run (DPSAC_GPU_PARTS)"
    fi
  done
  echo "  logs: $LOGS"
} >"$WORK/summary.txt"
exit_code=0
for pair in "$one:$TARGET_ONE" "$pop_all:$TARGET_POP"; do
  if [ "$SMOKE" != 1 ] && [ -n "${pair%%:*}" ] && ! meets "${pair%%:*}" "${pair##*:}"; then exit_code=2; fi
done
for p in e2e population update others procpop; do
  if wanted "$p"; then
    case ${STATUS[$p]:-missing} in ok*) ;; *) exit_code=1 ;; esac
  fi
done
if { wanted e2e && [ -z "$one" ]; } || { wanted population && [ -z "$pop_all" ]; }; then exit_code=1; fi
tee "$LOGS/summary.txt" <"$WORK/summary.txt"
exit "$exit_code"
