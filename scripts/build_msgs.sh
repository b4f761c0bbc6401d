#!/usr/bin/env bash
# Builds the ROS interface package contingency_msgs/ and installs it into .venv (prefix = the
# venv), as colcon would into an install space: the C/C++ type support libraries into
# .venv/lib (on LD_LIBRARY_PATH through the rclpy wheels' .pth bootstrap, and found through
# their RPATH too), the Python package into site-packages, .msg/.idl/.json into
# .venv/share/contingency_msgs, and the ament index entries. Uses cmake, ninja and g++ from
# PATH and the ament/rosidl CMake packages of the PyPI ros-jazzy-* wheels (pip-installed into
# .venv on first use).
#
# Idempotent: does nothing (~0.1 s) when the stamp of the inputs' hash exists and the messages
# import. FORCE=1 rebuilds anyway. Needs .venv (scripts/setup_env.sh makes it and calls this).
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
PKG=contingency_msgs
BUILD=$VENV/build/$PKG      # under .venv: ignored by git, and goes away with the venv

die() { echo "build_msgs.sh: error: $*" >&2; exit 1; }

[ -x "$PY" ] || die "no $PY: run bash scripts/setup_env.sh first (or python3.11 -m venv $VENV)"
[ -f "$PKG/CMakeLists.txt" ] || die "no $ROOT/$PKG/CMakeLists.txt"

# Everything that decides the build: the package's sources (names included, so an added or
# removed .msg counts), this script, and the versions of the installed ROS packages the code
# is generated for and compiled against (a pip upgrade of them means a rebuild).
inputs_hash() {
  { (cd "$PKG" && find . -type f \( -name '*.msg' -o -name '*.srv' -o -name '*.action' \
       -o -name CMakeLists.txt -o -name package.xml \) -print0 | LC_ALL=C sort -z \
       | xargs -0 sha256sum)
    sha256sum < "$SELF"
    local p
    for p in std_msgs builtin_interfaces rosidl_runtime_c rosidl_generator_c rosidl_generator_py \
             rosidl_typesupport_c rosidl_typesupport_fastrtps_c rosidl_typesupport_fastrtps_cpp \
             rosidl_typesupport_introspection_c; do
      echo "$p $(grep -m1 -o '<version>[^<]*' "$VENV/share/$p/package.xml" 2>/dev/null || true)"
    done
  } | sha256sum | cut -c1-16
}

# Every message of msg/ imports and loads its type support (the C extension, which links the
# libraries in .venv/lib), as the first serialize_message would: importing a class does not.
check_import() {
  (cd "$PKG" && "$PY" - "$PKG" msg/*.msg <<'EOF'
import importlib, os, sys
module = importlib.import_module(f"{sys.argv[1]}.msg")
for path in sys.argv[2:]:
    cls = getattr(module, os.path.basename(path)[:-len(".msg")])
    type(cls).__import_type_support__()
    assert type(cls)._TYPE_SUPPORT is not None, cls
EOF
  )
}

up_to_date() {
  [ -z "${FORCE:-}" ] && [ -f "$VENV/.msgs-built-$(inputs_hash)" ] && check_import 2>/dev/null
}

up_to_date && exit 0

# One build at a time (setup_env.sh may run from several scripts at once); whoever waited
# finds the stamp the other one wrote.
exec 9>"$VENV/.msgs-build.lock"
flock 9
up_to_date && exit 0

for tool in cmake ninja g++; do
  command -v "$tool" >/dev/null || die "$tool is not on PATH (needed to build $PKG)"
done

# 1. The ament/rosidl CMake packages. rclpy's wheels bring the rosidl generators' Python side;
#    these add ament_cmake, ament_package and the generators' CMake side. The list is
#    /work/shared/ros2-tools/build.sh's step 2: the typesupport CMake code needs
#    ament_cmake_ros, and that needs the gmock/gtest/pytest ones, even with BUILD_TESTING off.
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

# 3. Configure, build, install. The venv's bin first on PATH and as Python3_EXECUTABLE: the
#    rosidl generators run with the venv's python (whose bootstrap finds the ROS libraries).
#    RPATH: $ORIGIN for the libraries in .venv/lib, $ORIGIN/../../.. for the Python extensions
#    in lib/python3.X/site-packages/contingency_msgs/ (which is .venv/lib).
export AMENT_PREFIX_PATH=$VENV CMAKE_PREFIX_PATH=$VENV PATH="$VENV/bin:$PATH"
unset PYTHONPATH
# A build from scratch when the set of interfaces or CMakeLists.txt changed (the generators
# leave the files of a removed type behind, and the install would copy them) or the build
# folder was configured from another checkout; otherwise ninja rebuilds what changed.
layout=$(cd "$PKG" && { ls msg srv action 2>/dev/null || true; sha256sum CMakeLists.txt; echo "$ROOT"; })
if [ "$(cat "$BUILD/.layout" 2>/dev/null)" != "$layout" ]; then
  rm -rf "$BUILD"
fi
logs=$BUILD/logs
mkdir -p "$logs"
run_step() {    # name, command...: quiet unless it fails
  local name=$1; shift
  if ! "$@" >"$logs/$name.log" 2>&1; then
    tail -n 40 "$logs/$name.log" >&2
    die "$name of $PKG failed (last lines above; full log: $logs/$name.log)"
  fi
}
echo "build_msgs.sh: building $PKG into $VENV (10-20 s)..." >&2
run_step configure cmake -S "$ROOT/$PKG" -B "$BUILD" -G Ninja -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_INSTALL_PREFIX="$VENV" -DBUILD_TESTING=OFF -DPython3_EXECUTABLE="$VENV/bin/python3" \
  '-DCMAKE_INSTALL_RPATH=$ORIGIN;$ORIGIN/../../..'
echo "$layout" > "$BUILD/.layout"
run_step build ninja -C "$BUILD"
run_step install ninja -C "$BUILD" install
# Remove what an earlier build installed and this one did not (a removed type's files).
installed=$VENV/build/$PKG.installed.txt
if [ -f "$installed" ]; then
  LC_ALL=C comm -23 <(LC_ALL=C sort -u "$installed") \
                    <(LC_ALL=C sort -u "$BUILD/install_manifest.txt") \
    | while read -r f; do rm -f -- "$f"; done
fi
cp "$BUILD/install_manifest.txt" "$installed"
# A PEP 561 marker, so that mypy reads the generated classes from site-packages. Without it,
# mypy run from the repository root takes the source folder contingency_msgs/ (no __init__.py)
# for a namespace package with no classes in it: "has no attribute PerceivedScene".
site=$("$PY" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")
[ -f "$site/$PKG/__init__.py" ] || die "$PKG was installed, but not into $site"
touch "$site/$PKG/py.typed"

# 4. Check the result, then stamp it.
expected=("share/ament_index/resource_index/packages/$PKG" "share/$PKG/package.xml")
for m in "$PKG"/msg/*.msg; do
  m=$(basename "$m" .msg)
  expected+=("share/$PKG/msg/$m.msg" "share/$PKG/msg/$m.json")
done
for f in "${expected[@]}"; do
  [ -e "$VENV/$f" ] || die "built and installed $PKG, but $VENV/$f is missing"
done
err=$(check_import 2>&1) || die "built and installed $PKG, but it does not import: $err"
rm -f "$VENV"/.msgs-built-*
touch "$VENV/.msgs-built-$(inputs_hash)"
echo "build_msgs.sh: $PKG installed into $VENV" >&2
