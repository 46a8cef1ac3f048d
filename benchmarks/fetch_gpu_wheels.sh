#!/usr/bin/env bash
# Download into .whl/ (repository root, ignored by git) the wheels that dpsac needs at run time on an offline
# GPU machine with Python 3.12 that already has JAX (0.11, CUDA 13), optax, flax and numpy: CPython 3.12,
# manylinux x86_64, one version of each, pinned to what the development .venv runs. benchmarks/gpu.sh finds
# .whl/ and installs them there with `pip install --no-index --target`, leaving the machine's JAX alone.
#
#   bash benchmarks/fetch_gpu_wheels.sh     # on a machine with PyPI; then carry .whl/ along with the checkout
#
# Not fetched: jax, jaxlib, optax, numpy, their CUDA plugins and their own dependencies (the machine has them).
# At the end the script checks that every run-time requirement of dpsac (pyproject.toml) and of each wheel is
# met by .whl/ or by those, and prints the wheels and their total size, which must stay well under the
# 64 MiB that a checkout may carry.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
DEST=.whl
LIMIT_MIB=60
export PIP_DISABLE_PIP_VERSION_CHECK=1

# dpsac's run-time dependencies and theirs, in pip's spelling, versions as in .venv (pip freeze)
WHEELS=(
  gymnasium==1.4.0 cloudpickle==3.1.3 farama-notifications==0.0.6 typing-extensions==4.16.0
  # gymnasium[mujoco]; mujoco 4 is a small front package over mujoco-core and mujoco-studio
  mujoco==4.0.1 mujoco-core==4.0.1 mujoco-studio==4.0.1 mujoco-studio-wasm==4.0.1 websockets==17.4
  glfw==2.11.1 pyopengl==3.1.10 imageio==2.38.2 pillow==13.0.0 packaging==26.4
  safetensors==0.8.0
  tensorboardx==2.6.5 protobuf==7.37.0
  tqdm==4.70.1
)
# glibc 2.28 and older first; newer manylinux tags only for a package that has nothing older
PLATFORMS=(manylinux_2_28_x86_64 manylinux_2_27_x86_64 manylinux_2_17_x86_64 manylinux2014_x86_64 manylinux1_x86_64)
NEWER=(manylinux_2_35_x86_64 manylinux_2_34_x86_64 manylinux_2_31_x86_64 manylinux_2_24_x86_64)

download() {  # download REQUIREMENT [PLATFORM...]
  local req=$1 args=()
  shift
  for p in "$@"; do args+=(--platform "$p"); done
  "$PYTHON" -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    "${args[@]}" -d "$DEST" "$req" 2>&1 | { grep -v "is ignored: it is neither a file nor a directory" >&2 || true; }
  return "${PIPESTATUS[0]}"
}

mkdir -p "$DEST"
rm -f "$DEST"/*.whl  # one version of each: nothing left over from an earlier list
exclude=$(git rev-parse --git-path info/exclude)
mkdir -p "$(dirname "$exclude")"
grep -qxF "/$DEST/" "$exclude" 2>/dev/null || echo "/$DEST/" >>"$exclude"

for req in "${WHEELS[@]}"; do
  if ! download "$req" "${PLATFORMS[@]}"; then
    echo "fetch: no manylinux <= 2.28 wheel of $req; trying newer manylinux tags (needs a newer glibc there)" >&2
    download "$req" "${PLATFORMS[@]}" "${NEWER[@]}"
  fi
done

# every requirement met, by .whl/ or by what the GPU machine has; pip's own vendored packaging does the parsing
"$PYTHON" - "$DEST" <<'EOF'
import re
import sys
import tomllib
import zipfile
from pathlib import Path

from pip._vendor.packaging.requirements import Requirement
from pip._vendor.packaging.utils import canonicalize_name, parse_wheel_filename

provided = {"jax", "jaxlib", "optax", "numpy", "flax"}  # on the GPU machine, with their own dependencies
marker_env = {
    "python_version": "3.12", "python_full_version": "3.12.0", "sys_platform": "linux", "platform_system": "Linux",
    "platform_machine": "x86_64", "os_name": "posix", "implementation_name": "cpython",
    "platform_python_implementation": "CPython", "implementation_version": "3.12.0",
}
wheels = {}
for path in sorted(Path(sys.argv[1]).glob("*.whl")):
    name, version, _, tags = parse_wheel_filename(path.name)
    if name in wheels:
        sys.exit(f"fetch: two versions of {name} in {sys.argv[1]}")
    with zipfile.ZipFile(path) as z:
        meta = z.read(next(n for n in z.namelist() if re.fullmatch(r"[^/]+\.dist-info/METADATA", n))).decode()
    reqs = [line.split(":", 1)[1].strip() for line in meta.splitlines() if line.startswith("Requires-Dist:")]
    wheels[name] = (version, reqs)

roots = tomllib.loads(Path("pyproject.toml").read_text())["project"]["dependencies"]
todo, seen, problems = [(r, "dpsac") for r in roots], set(), []
while todo:
    text, by = todo.pop()
    req = Requirement(text)
    if req.marker is not None and not req.marker.evaluate({**marker_env, "extra": ""}):
        continue
    name = canonicalize_name(req.name)
    if name in provided:
        continue
    if name not in wheels:
        problems.append(f"{req} (needed by {by}) has no wheel in .whl/")
        continue
    version, reqs = wheels[name]
    if not req.specifier.contains(version, prereleases=True):
        problems.append(f"{req} (needed by {by}) is not met by {name} {version}")
    key = (name, frozenset(req.extras))
    if key in seen:
        continue
    seen.add(key)
    for r in reqs:
        sub = Requirement(r)
        # unconditional, or for this platform, or for an extra asked for (gymnasium[mujoco])
        if sub.marker is None or any(sub.marker.evaluate({**marker_env, "extra": e}) for e in ["", *req.extras]):
            sub.marker = None
            todo.append((str(sub), f"{name} {version}"))
unused = sorted(set(wheels) - {n for n, _ in seen})
for p in problems:
    print("fetch: MISSING", p, file=sys.stderr)
for u in unused:
    print(f"fetch: note: {u} is in .whl/ but nothing requires it", file=sys.stderr)
if problems:
    sys.exit(1)
print(f"fetch: all run-time requirements met ({len(wheels)} wheels; jax, jaxlib, optax, numpy from the machine)")
EOF

echo "wheels in $DEST/:"
total=0
for w in "$DEST"/*.whl; do
  size=$(stat -c %s "$w")
  total=$((total + size))
  awk -v b="$size" -v w="$w" 'BEGIN { printf "  %8.2f MiB  %s\n", b / 1048576, w }'
done
awk -v b="$total" 'BEGIN { printf "total: %.1f MiB in %s/\n", b / 1048576, "'"$DEST"'" }'
if [ "$total" -gt $((LIMIT_MIB * 1048576)) ]; then
  echo "fetch: over $LIMIT_MIB MiB: the checkout could not carry it" >&2
  exit 1
fi
