#!/usr/bin/env bash
# Builds the ROS interface packages and installs each into .venv (prefix = the venv), as colcon
# would into an install space: the C/C++ type support libraries into .venv/lib (on
# LD_LIBRARY_PATH through the rclpy wheels' .pth bootstrap, and found through their RPATH too),
# the Python package into site-packages, .msg/.idl/.json into .venv/share/<package>, and the
# ament index entries. The packages, in build order:
#   interfaces/tf2_msgs   the standard tf2_msgs (TFMessage of /tf and /tf_static), which the
#                         PyPI wheels lack; built only where no tf2_msgs imports already (a
#                         ROS install that provides it is used as it is)
#   contingency_msgs      the stack's own messages
# Uses cmake, ninja and g++ from PATH and the ament/rosidl CMake packages of the PyPI
# ros-jazzy-* wheels (pip-installed into .venv on first use).
#
# Idempotent: does nothing (~0.2 s) when each package's stamp of its inputs' hash exists and its
# messages import. FORCE=1 rebuilds anyway. Needs .venv (scripts/setup_env.sh makes it and calls
# this).
#
# `build_msgs.sh VENV` builds into another existing venv instead (scripts/install.sh does).
set -euo pipefail
SELF=$(cd "$(dirname "$0")" && pwd)/$(basename "$0")
[ -z "${1:-}" ] || [ -d "$1" ] || { echo "build_msgs.sh: error: no venv $1" >&2; exit 1; }
VENV=$(if [ -n "${1:-}" ]; then cd "$1" && pwd; fi)
cd "$(dirname "$SELF")/.."
ROOT=$(pwd)
VENV=${VENV:-$ROOT/.venv}
PY=$VENV/bin/python
PACKAGES=(interfaces/tf2_msgs contingency_msgs)   # source folders, in build order

die() { echo "build_msgs.sh: error: $*" >&2; exit 1; }

[ -x "$PY" ] || die "no $PY: run bash scripts/setup_env.sh first (or python3.11 -m venv $VENV)"
for dir in "${PACKAGES[@]}"; do
  [ -f "$dir/CMakeLists.txt" ] || die "no $ROOT/$dir/CMakeLists.txt"
done

# Everything that decides the build of the package in folder $1: its sources (names included,
# so an added or removed .msg counts), this script, and the versions of the installed ROS
# packages the code is generated for and compiled against (a pip upgrade of them means a
# rebuild).
inputs_hash() {
  { (cd "$1" && find . -type f \( -name '*.msg' -o -name '*.srv' -o -name '*.action' \
       -o -name CMakeLists.txt -o -name package.xml \) -print0 | LC_ALL=C sort -z \
       | xargs -0 sha256sum)
    sha256sum < "$SELF"
    local p
    for p in std_msgs geometry_msgs builtin_interfaces rosidl_runtime_c rosidl_generator_c rosidl_generator_py \
             rosidl_typesupport_c rosidl_typesupport_fastrtps_c rosidl_typesupport_fastrtps_cpp \
             rosidl_typesupport_introspection_c; do
      echo "$p $(grep -m1 -o '<version>[^<]*' "$VENV/share/$p/package.xml" 2>/dev/null || true)"
    done
  } | sha256sum | cut -c1-16
}

# Every message of the package in folder $1 imports and loads its type support (the C
# extension, which links the libraries in .venv/lib), as the first serialize_message would:
# importing a class does not. The environment is the caller's (a sourced ROS install's
# PYTHONPATH counts).
check_import() {
  (cd "$1" && "$PY" - "$(basename "$1")" msg/*.msg <<'EOF'
import importlib, os, sys
module = importlib.import_module(f"{sys.argv[1]}.msg")
for path in sys.argv[2:]:
    cls = getattr(module, os.path.basename(path)[:-len(".msg")])
    type(cls).__import_type_support__()
    assert type(cls)._TYPE_SUPPORT is not None, cls
EOF
  )
}

# The package in folder $1 needs no build: its stamp is there and it imports, or (tf2_msgs)
# it imports from elsewhere than an earlier build of this script (a ROS install).
up_to_date() {
  local pkg
  pkg=$(basename "$1")
  if [ "$pkg" = tf2_msgs ] && [ ! -f "$VENV/build/$pkg.installed.txt" ]; then
    check_import "$1" >/dev/null 2>&1 && return 0
  fi
  [ -z "${FORCE:-}" ] && [ -f "$VENV/.msgs-built-$pkg-$(inputs_hash "$1")" ] \
    && check_import "$1" >/dev/null 2>&1
}

all_up_to_date() {
  local dir
  for dir in "${PACKAGES[@]}"; do
    up_to_date "$dir" || return 1
  done
}

all_up_to_date && exit 0

# One build at a time (setup_env.sh may run from several scripts at once); whoever waited
# finds the stamps the other one wrote.
exec 9>"$VENV/.msgs-build.lock"
flock 9
all_up_to_date && exit 0

for tool in cmake ninja g++; do
  command -v "$tool" >/dev/null || die "$tool is not on PATH (needed to build ${PACKAGES[*]})"
done

# 1. The ament/rosidl CMake packages. rclpy's wheels bring the rosidl generators' Python side;
#    these add ament_cmake, ament_package and the generators' CMake side. The list is what
#    configuring an interface package needs: the fastrtps typesupport CMake code uses
#    ament_cmake_ros, whose extras find_package() ament_cmake_gmock, _gtest and _pytest
#    REQUIRED, even with BUILD_TESTING off.
CMAKE_PKGS=(ament_cmake ament_cmake_core ament_cmake_include_directories
            ament_cmake_export_definitions ament_cmake_export_dependencies
            ament_cmake_export_include_directories ament_cmake_export_interfaces
            ament_cmake_export_libraries ament_cmake_export_link_flags ament_cmake_export_targets
            ament_cmake_gen_version_h ament_cmake_libraries ament_cmake_python
            ament_cmake_target_dependencies ament_cmake_version ament_cmake_ros ament_cmake_gmock
            ament_cmake_gtest ament_cmake_pytest python_cmake_module
            rosidl_default_generators rosidl_core_generators)
WHEELS=(catkin_pkg ros-jazzy-ament-package)
for p in "${CMAKE_PKGS[@]}"; do WHEELS+=("ros-jazzy-${p//_/-}"); done
have_wheels() {
  local p
  for p in "${CMAKE_PKGS[@]}"; do
    [ -f "$VENV/share/$p/cmake/${p}Config.cmake" ] || return 1
  done
  "$PY" -c "import ament_package, catkin_pkg" 2>/dev/null
}
if ! have_wheels; then
  echo "build_msgs.sh: installing the ament/rosidl CMake packages into $VENV..." >&2
  log=$(mktemp)
  if ! "$PY" -m pip install -q "${WHEELS[@]}" >"$log" 2>&1; then
    grep -v 'is ignored' "$log" >&2 || true
    rm -f "$log"
    die "pip install of the ament/rosidl CMake packages failed (pip's output above)"
  fi
  rm -f "$log"
  have_wheels || die "pip installed the ament/rosidl CMake packages, but $VENV/share still" \
                     "lacks one of: ${CMAKE_PKGS[*]}"
fi

# 2. THE trap: the wheels' CMake exports (std_msgs' rosidl_generator_py target and the like)
#    name the Python and numpy include dirs of the machine that built them
#    (/opt/python/cp311-cp311/...). Point them at this venv's. Idempotent: a patched file no
#    longer matches. Any other such path left is an error, not a puzzle in CMake's output.
PYINC=$("$PY" -c "import sysconfig; print(sysconfig.get_paths()['include'])")
NPINC=$("$PY" -c "import numpy; print(numpy.get_include())")
[ -f "$PYINC/Python.h" ] || die "no Python.h in $PYINC: the Python development headers are missing"
[ -d "$NPINC/numpy" ] || die "no numpy headers in $NPINC"
{ grep -rl '/opt/python/cp311-cp311' "$VENV/share" "$VENV/lib/cmake" --include='*.cmake' \
    2>/dev/null || true; } | while read -r f; do
  sed -i -e "s#/opt/python/cp311-cp311/include/python3\.11#$PYINC#g" \
         -e "s#/opt/python/cp311-cp311/lib/python3\.11/site-packages/numpy/_core/include#$NPINC#g" \
         "$f"
done
left=$({ grep -rhoE '/opt/python/cp311-cp311[^";]*' "$VENV/share" "$VENV/lib/cmake" \
           --include='*.cmake' 2>/dev/null || true; } | sort -u | tr '\n' ' ')
[ -z "$left" ] || die "the wheels' CMake files still name their build machine's paths: $left"

# 3. Configure, build, install each package that is not up to date, then check it and stamp
#    it. The venv's bin first on PATH and as Python3_EXECUTABLE: the rosidl generators run
#    with the venv's python (whose bootstrap finds the ROS libraries). RPATH: $ORIGIN for the
#    libraries in .venv/lib, $ORIGIN/../../.. for the Python extensions in
#    lib/python3.X/site-packages/<package>/ (which is .venv/lib).
BUILD_PACKAGES=()
for dir in "${PACKAGES[@]}"; do
  up_to_date "$dir" || BUILD_PACKAGES+=("$dir")
done
export AMENT_PREFIX_PATH=$VENV CMAKE_PREFIX_PATH=$VENV PATH="$VENV/bin:$PATH"
unset PYTHONPATH
site=$("$PY" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")

build_package() {   # the source folder of one package, relative to the repository root
  local src=$ROOT/$1 layout logs installed m f err
  PKG=$(basename "$1")
  BUILD=$VENV/build/$PKG      # under .venv: ignored by git, and goes away with the venv
  # A build from scratch when the set of interfaces or CMakeLists.txt changed (the generators
  # leave the files of a removed type behind, and the install would copy them) or the build
  # folder was configured from another checkout; otherwise ninja rebuilds what changed.
  layout=$(cd "$src" && { ls msg srv action 2>/dev/null || true; sha256sum CMakeLists.txt; echo "$ROOT"; })
  if [ "$(cat "$BUILD/.layout" 2>/dev/null)" != "$layout" ]; then
    rm -rf "$BUILD"
  fi
  logs=$BUILD/logs
  mkdir -p "$logs"
  echo "build_msgs.sh: building $PKG into $VENV (10-20 s)..." >&2
  run_step "$logs" configure cmake -S "$src" -B "$BUILD" -G Ninja -DCMAKE_BUILD_TYPE=Release \
    -DCMAKE_INSTALL_PREFIX="$VENV" -DBUILD_TESTING=OFF -DPython3_EXECUTABLE="$VENV/bin/python3" \
    '-DCMAKE_INSTALL_RPATH=$ORIGIN;$ORIGIN/../../..'
  echo "$layout" > "$BUILD/.layout"
  run_step "$logs" build ninja -C "$BUILD"
  run_step "$logs" install ninja -C "$BUILD" install
  # Remove what an earlier build installed and this one did not (a removed type's files).
  installed=$VENV/build/$PKG.installed.txt
  if [ -f "$installed" ]; then
    LC_ALL=C comm -23 <(LC_ALL=C sort -u "$installed") \
                      <(LC_ALL=C sort -u "$BUILD/install_manifest.txt") \
      | while read -r f; do rm -f -- "$f"; done
  fi
  cp "$BUILD/install_manifest.txt" "$installed"
  [ -f "$site/$PKG/__init__.py" ] || die "$PKG was installed, but not into $site"
  # A PEP 561 marker, so that mypy reads the generated classes from site-packages. Without
  # it, mypy run from the repository root takes the source folder contingency_msgs/ (no
  # __init__.py) for a namespace package with no classes in it: "has no attribute
  # PerceivedScene".
  if [ "$PKG" = contingency_msgs ]; then
    touch "$site/$PKG/py.typed"
  fi

  # 4. Check the result, then stamp it.
  local expected=("share/ament_index/resource_index/packages/$PKG" "share/$PKG/package.xml")
  for m in "$src"/msg/*.msg; do
    m=$(basename "$m" .msg)
    expected+=("share/$PKG/msg/$m.msg" "share/$PKG/msg/$m.json")
  done
  for f in "${expected[@]}"; do
    [ -e "$VENV/$f" ] || die "built and installed $PKG, but $VENV/$f is missing"
  done
  err=$(check_import "$src" 2>&1) || die "built and installed $PKG, but it does not import: $err"
  rm -f "$VENV/.msgs-built-$PKG-"*
  touch "$VENV/.msgs-built-$PKG-$(inputs_hash "$src")"
  echo "build_msgs.sh: $PKG installed into $VENV" >&2
}

run_step() {    # logs folder, name, command...: quiet unless it fails
  local logs=$1 name=$2; shift 2
  if ! "$@" >"$logs/$name.log" 2>&1; then
    tail -n 40 "$logs/$name.log" >&2
    die "$name of $PKG failed (last lines above; full log: $logs/$name.log)"
  fi
}

for dir in "${BUILD_PACKAGES[@]}"; do
  build_package "$dir"
done
# Each package's stamp names it: a stamp named by a hash alone is stale.
for f in "$VENV"/.msgs-built-*; do
  if [[ "$(basename "$f")" =~ ^\.msgs-built-[0-9a-f]{16}$ ]]; then rm -f -- "$f"; fi
done
