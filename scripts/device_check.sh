#!/usr/bin/env bash
# The GPU measurements in ONE device call: `--device cuda` measured end to end (LightDR ms/iteration at 640x480 with
# 5 objects vs the 10 ms target, the learned network's keyframe pass fp32 vs bf16, `bench run --device cuda` on
# synth-mini against the committed CPU run), with the CUDA tests. Build the kit first, here:
#     python scripts/device_kit.py        (prints the carry list and this command)
# then on the device:  bash scripts/device_check.sh .devkit       (carry [".devkit"], timeout_s 450)
# Every step runs under its own timeout inside a 420-s budget (DEVKIT_BUDGET_S); a failed step does not stop the
# others; the exit status is 1 when any failed, and the last lines name them. Output: $OUT/log.txt and results.
#
# CPU dry run here:  DEVKIT_DRY_RUN=1 bash scripts/device_check.sh .devkit
#   copies the tree that would travel (git ls-files -co --exclude-standard + the kit) to $DEVKIT_SIM/tree
#   (default /tmp/devsim: no ../shared beside it, an empty HOME), runs it with a Python 3.12 venv standing in
#   for the device's image (torch 2.11.0, numpy 2.5.2, ...; made once in $DEVKIT_SIM/venv) plus ONLY the kit's
#   wheels installed as the device would; no debs / nvidia-smi, `--device cpu`, fewer frames and iterations.
set -u -o pipefail
KIT_ARG=${1:-.devkit}
HERE=$(cd "$(dirname "$0")/.." && pwd)

if [ "${DEVKIT_DRY_RUN:-0}" = 1 ] && [ "${DEVKIT_STAGE:-}" != inner ]; then
  SIM=${DEVKIT_SIM:-/tmp/devsim}
  SIMPY=${DEVKIT_SIM_PYTHON:-/root/.pyenv/versions/3.12.1/bin/python3.12}
  if [ ! -f "$SIM/venv/.devsim-ok" ]; then
    echo "dry run: making the device stand-in venv $SIM/venv ($SIMPY; torch 2.11.0, numpy 2.5.2, ...)"
    rm -rf "$SIM/venv" && mkdir -p "$SIM" && "$SIMPY" -m venv "$SIM/venv" || exit 1
    "$SIM/venv/bin/python" -m pip install -q torch==2.11.0 numpy==2.5.2 scipy pandas pyarrow \
      opencv-python-headless matplotlib tqdm pillow networkx imageio pytest numba six packaging || exit 1
    touch "$SIM/venv/.devsim-ok"
  fi
  rm -rf "$SIM/tree" "$SIM/home" "$SIM/out" "$SIM/site" "$SIM/work"
  mkdir -p "$SIM/tree/arc6d" "$SIM/home" "$SIM/out"
  (cd "$HERE" && git ls-files -z -co --exclude-standard | while IFS= read -r -d '' f; do
     if [ -e "$f" ] || [ -L "$f" ]; then printf '%s\0' "$f"; fi; done | tar --null -T - -cf - \
     | tar -xf - -C "$SIM/tree/arc6d") || exit 1
  cp -a "$HERE/$KIT_ARG" "$SIM/tree/arc6d/$KIT_ARG" || exit 1
  echo "dry run: tree copied to $SIM/tree/arc6d ($(du -sm "$SIM/tree/arc6d" | cut -f1) MiB with the kit)"
  cd "$SIM/tree/arc6d" || exit 1
  exec env -u PYTHONPATH -u VIRTUAL_ENV -u ARC6D_CACHE -u ARC6D_MODELS -u ARC6D_EGL_DEVICE \
    DEVKIT_STAGE=inner DEVKIT_PYTHON="$SIM/venv/bin/python" HOME="$SIM/home" OUT="$SIM/out" \
    DEVKIT_SITE="$SIM/site" DEVKIT_WORK="$SIM/work" PATH="$SIM/venv/bin:$PATH" \
    bash scripts/device_check.sh "$KIT_ARG"
fi

cd "$HERE" || exit 1
DRY=${DEVKIT_DRY_RUN:-0}
KIT=$KIT_ARG
PY=${DEVKIT_PYTHON:-python3}
SITE=${DEVKIT_SITE:-/tmp/site}
WORK=${DEVKIT_WORK:-/tmp/arc6d_devkit}
OUT=${OUT:-$WORK/out}
BUDGET=${DEVKIT_BUDGET_S:-420}
START=$(date +%s)
mkdir -p "$OUT" "$WORK/steps"

main() {
  local FAILED=() SUMMARY=()
  elapsed() { echo $(( $(date +%s) - START )); }
  # step NAME CAP_S CMD...: CMD under `timeout`, at most CAP_S and what is left of the budget; output also in
  # $WORK/steps/NAME.txt; a non-zero exit (124 = timed out) is recorded, and the next step runs.
  step() {
    local name=$1 cap=$2; shift 2
    local left=$(( START + BUDGET - $(date +%s) - 15 ))
    local t=$(( cap < left ? cap : left ))
    if [ "$t" -lt 20 ]; then
      echo "### $name: SKIPPED, ${left}s of the budget left"
      FAILED+=("$name(no time left)"); SUMMARY+=("$(printf '%-14s %-10s' "$name" skipped)"); return 1
    fi
    echo; echo "### [$(elapsed) s] $name (timeout ${t}s): $*"
    local t0 rc
    t0=$(date +%s.%N)
    timeout -k 10 "$t" "$@" 2>&1 | tee "$WORK/steps/$name.txt"
    rc=${PIPESTATUS[0]}
    local dt
    dt=$(awk -v a="$t0" -v b="$(date +%s.%N)" 'BEGIN{printf "%.1f", b - a}')
    echo "### $name: exit $rc in $dt s wall"
    if [ "$rc" -ne 0 ]; then FAILED+=("$name(exit $rc$([ "$rc" = 124 ] && echo ', timed out'))"); fi
    SUMMARY+=("$(printf '%-14s %-10s %8s s' "$name" "$([ "$rc" = 0 ] && echo ok || echo "FAILED $rc")" "$dt")")
    return "$rc"
  }

  echo "device_check: $(date -u +%FT%TZ) repo $HERE kit $KIT dry_run=$DRY python $(command -v "$PY")"
  # ---- setup: GL loaders, wheels, environment, data
  if [ "$DRY" != 1 ]; then
    for f in "$KIT"/gl/*.deb; do dpkg -x "$f" /; done; ldconfig
    local egl=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
    local vk=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
    if [ -f "$egl" ]; then export __EGL_VENDOR_LIBRARY_FILENAMES=$egl; else
      echo "!!! $egl missing; EGL vendor files:"
      ls /usr/share/glvnd/egl_vendor.d /usr/local/nvidia/share/glvnd/egl_vendor.d 2>&1
    fi
    [ -f "$vk" ] && export VK_DRIVER_FILES=$vk
    for d in /usr/local/nvidia/lib64 /usr/local/nvidia/lib; do
      if [ -e "$d/libEGL_nvidia.so.0" ] && ! ldconfig -p | grep -q libEGL_nvidia.so.0; then
        export LD_LIBRARY_PATH=$d${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}; fi
    done
    ldconfig -p | grep -E 'libEGL(_nvidia)?\.so|libGL\.so\.1|libGLdispatch' | sed 's/^/    /'
    nvidia-smi || FAILED+=("nvidia-smi")
    nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.sm,clocks.max.sm,power.draw --format=csv
  fi
  rm -rf "$SITE"
  if "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$SITE" \
       "$KIT"/wheels/*.whl; then
    echo "wheels installed into $SITE: $(ls "$KIT"/wheels | sed 's/-py3.*\|-cp312.*//' | tr '\n' ' ')"
  else FAILED+=("wheels"); fi
  export PYTHONPATH=$SITE:$PWD PYTHONUNBUFFERED=1 PYOPENGL_PLATFORM=egl MPLBACKEND=Agg
  export ARC6D_CACHE=$WORK/cache ARC6D_MODELS=$HERE/../shared/ycbv/models
  "$PY" scripts/device_kit.py restore --kit "$KIT" --work "$WORK" $([ "$DRY" = 1 ] && echo --rewrite) \
    || FAILED+=("restore")
  "$PY" -c "import pyrender, trimesh, moderngl, glcontext, pykdtree, fast_simplification, OpenGL, numba, numpy, torch
print('imports ok: numpy', numpy.__version__, 'torch', torch.__version__, 'numba', numba.__version__,
      'trimesh', trimesh.__version__, 'moderngl', moderngl.__version__, 'PyOpenGL', OpenGL.__version__)" \
    || FAILED+=("imports")

  local dev=cuda e2e_limit=24 lightdr_args=() abs_args=(--repeats 10) gl_flag=(--expect-gpu)
  if [ "$DRY" = 1 ]; then
    dev=cpu e2e_limit=2 lightdr_args=(--iterations 3 --repeats 1) abs_args=(--repeats 1 --keyframe) gl_flag=()
  fi
  step gl_info 60 "$PY" scripts/device_kit.py gl-info "${gl_flag[@]}"
  step pytest_cuda 120 "$PY" -m pytest -q -m cuda --continue-on-collection-errors -p no:cacheprovider \
    --junitxml="$OUT/pytest_cuda.xml" tests
  step pytest_gl 60 "$PY" -m pytest -q -p no:cacheprovider tests/test_gl.py
  step bm_lightdr 150 "$PY" benchmarks/bm_lightdr.py "${lightdr_args[@]}"
  step bm_abstraction 90 "$PY" benchmarks/bm_abstraction.py --device "$dev" "${abs_args[@]}"
  rm -rf "$WORK/run_$dev"
  if step e2e_$dev 180 "$PY" -m bench.cli run --init posecnn --device "$dev" --workers 1 --limit "$e2e_limit" \
      --no-progress --out "$WORK/run_$dev"; then
    cp "$WORK/run_$dev/config.json" "$OUT/e2e_${dev}_config.json"
    cp "$WORK/run_$dev/instances.parquet" "$OUT/e2e_${dev}_instances.parquet"
    step compare 45 "$PY" scripts/device_kit.py compare "$WORK/run_$dev" \
      --json "$OUT/e2e_${dev}_vs_committed_cpu.json"
    # the CPU baseline on this machine, same frames, only while the budget allows it
    if [ $(( START + BUDGET - $(date +%s) )) -ge 150 ]; then
      rm -rf "$WORK/run_cpu_here"
      step e2e_cpu_here 130 "$PY" -m bench.cli run --init posecnn --device cpu --workers 1 --limit "$e2e_limit" \
        --no-progress --out "$WORK/run_cpu_here" \
        && step compare_here 45 "$PY" scripts/device_kit.py compare "$WORK/run_$dev" "$WORK/run_cpu_here" \
             --json "$OUT/e2e_${dev}_vs_cpu_here.json"
    else
      echo "### e2e_cpu_here: left out (under 150 s of the budget left)"
    fi
  fi

  echo; echo "==================== KEY FIGURES ($(elapsed) s; dry_run=$DRY) ===================="
  grep -h -E 'GL_RENDERER|^>>>|^!!!|^cuda device|^python ' "$WORK/steps/gl_info.txt" 2>/dev/null
  grep -h -E '^(GL renderer|\[cuda|\[cpu, torch threads [12]\] ms)|maths on|^    backward' \
    "$WORK/steps/bm_lightdr.txt" 2>/dev/null
  grep -h -v '^###' "$WORK/steps/bm_abstraction.txt" 2>/dev/null | tail -12
  for f in "e2e_$dev" compare e2e_cpu_here compare_here; do
    [ -f "$WORK/steps/$f.txt" ] || continue
    echo "-- $f"; grep -v '^###' "$WORK/steps/$f.txt" | grep -v '^bench run:' | tail -12
  done
  grep -h -E '^[0-9]+ (passed|failed|skipped)|passed|error' "$WORK/steps/pytest_cuda.txt" 2>/dev/null | tail -3
  echo "-- steps"; printf '%s\n' "${SUMMARY[@]}"
  if [ "${#FAILED[@]}" -gt 0 ]; then
    echo "device_check: FAILED steps: ${FAILED[*]}"; return 1
  fi
  echo "device_check: all steps passed"
}

main 2>&1 | tee "$OUT/log.txt"
exit "${PIPESTATUS[0]}"
