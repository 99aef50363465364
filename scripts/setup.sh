#!/usr/bin/env bash
# Prepare this checkout to run: system packages, a Python environment with ROS 2 Jazzy,
# the interfaces built with colcon, and `mannequin` installed. Idempotent: each step is
# skipped (silently) when its inputs have not changed since it last ran.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
VENV=$ROOT/.venv
T0=$(date +%s)
say() { echo "[setup +$(( $(date +%s) - T0 )) s] $*"; }  # seconds since setup began: where CI's time goes

# --- a robot PC with ROS 2 Jazzy installed: a venv over it (PEP 668: no pip into the system) ---
# apt (rosdep) installs package.xml's keys except the pip ones; .venv sees ROS's and apt's Python
# packages and gets the rest by pip (requirements-robot.txt), with apt's numpy, scipy, PyYAML,
# pyserial, matplotlib and numba (with its llvmlite) pinned as installed; colcon runs from the
# venv, so the node scripts do.
APT_PYTHON="numpy scipy matplotlib PyYAML pyserial numba llvmlite"
if [ -f /opt/ros/jazzy/setup.bash ]; then
  set +u; source /opt/ros/jazzy/setup.bash; set -u
  depstamp=install/.setup-stamp-rosdep
  if [ ! -f "$depstamp" ] || [ package.xml -nt "$depstamp" ] || [ src/mannequin_interfaces/package.xml -nt "$depstamp" ]; then
    PIP_KEYS=$(sed -n 's#.*<[a-z_]*depend>\([^<]*-pip\)</[a-z_]*depend>.*#\1#p' package.xml | tr '\n' ' ')
    say "rosdep install (apt; the pip keys $PIP_KEYS go into $VENV)"
    rosdep install --from-paths . src/mannequin_interfaces --ignore-src -y -q --skip-keys "$PIP_KEYS"
    mkdir -p install && touch "$depstamp"
  fi
  if [ ! -x "$VENV/bin/python" ]; then
    say "creating $VENV over ROS 2 Jazzy and apt's Python packages"
    /usr/bin/python3 -m venv --system-site-packages "$VENV"
    touch "$VENV/COLCON_IGNORE"
  fi
  pipstamp=$VENV/.setup-stamp-pip
  if [ ! -f "$pipstamp" ] || [ requirements-robot.txt -nt "$pipstamp" ] || [ requirements-dev.txt -nt "$pipstamp" ] || [ constraints.txt -nt "$pipstamp" ]; then
    say "pip install requirements-robot.txt into $VENV (apt's $APT_PYTHON kept)"
    apt_re=$(echo "$APT_PYTHON" | tr ' ' '|')
    # constraints.txt is the CPython 3.11 lock; open3d-cpu's pinned release has no 3.12 wheel
    grep -v -i -E "^($apt_re|open3d-cpu)==" constraints.txt > "$VENV/constraints-robot.txt"
    "$VENV/bin/python" -c 'import importlib.metadata as m, sys
for d in sys.argv[1:]: print(f"{d}=={m.version(d)}")' $APT_PYTHON >> "$VENV/constraints-robot.txt"
    "$VENV/bin/python" -m pip install --quiet -r requirements-robot.txt -r requirements-dev.txt -r requirements-bench.txt -c "$VENV/constraints-robot.txt"
    touch "$pipstamp"
  fi
  stamp=install/.setup-stamp
  if [ ! -f "$stamp" ] || [ -n "$(find src package.xml setup.py setup.cfg config launch_scripts -newer "$stamp" -print -quit)" ]; then
    say "colcon build of mannequin_interfaces and mannequin (the venv's Python)"
    "$VENV/bin/python" -m colcon build --symlink-install --base-paths . src/mannequin_interfaces
    touch "$stamp"
  fi
  exit 0
fi

# --- no ROS install: system packages --------------------------------------------------
APT_PACKAGES="libusb-1.0-0 libgl1 libgomp1"
missing=""
for p in $APT_PACKAGES; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
if [ -n "$missing" ]; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  say "apt install:$missing"
  $SUDO apt-get update -qq >/dev/null
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $missing >/dev/null
fi

# --- Python environment with the ROS 2 Jazzy wheels -----------------------------------
PY=${PYTHON:-python3}
if [ ! -x "$VENV/bin/python" ]; then
  say "creating $VENV"
  "$PY" -m venv "$VENV"
fi
pipstamp=$VENV/.setup-stamp-pip
if [ ! -f "$pipstamp" ] || [ requirements.txt -nt "$pipstamp" ] || [ requirements-dev.txt -nt "$pipstamp" ] || [ requirements-ros.txt -nt "$pipstamp" ] || [ constraints.txt -nt "$pipstamp" ]; then
  say "pip install (pinned: constraints.txt)"
  "$VENV/bin/python" -m pip install --quiet --upgrade pip setuptools==75.8.0 wheel==0.48.0
  "$VENV/bin/python" -m pip install --quiet -r requirements-ros.txt -r requirements.txt -r requirements-dev.txt -c constraints.txt
  touch "$pipstamp"
fi
# benchmark-only dependencies (bench/ and its tests; the product does not import them)
benchstamp=$VENV/.setup-stamp-bench
if [ ! -f "$benchstamp" ] || [ requirements-bench.txt -nt "$benchstamp" ] || [ constraints.txt -nt "$benchstamp" ]; then
  say "pip install requirements-bench.txt"
  "$VENV/bin/python" -m pip install --quiet -r requirements-bench.txt -c constraints.txt
  touch "$benchstamp"
fi

# --- the wheels' CMake exports name their build machine's Python paths (DESIGN.md §4) ---
PYINC=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
SITE=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
want_inc=/opt/python/cp311-cp311/include/python3.11
want_site=/opt/python/cp311-cp311/lib/python3.11/site-packages
if [ "$(readlink "$want_inc" 2>/dev/null)" != "$PYINC" ] || [ "$(readlink "$want_site" 2>/dev/null)" != "$SITE" ]; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  say "linking $want_inc and $want_site to this Python"
  $SUDO mkdir -p "$(dirname "$want_inc")" "$(dirname "$want_site")"
  $SUDO ln -sfn "$PYINC" "$want_inc"
  $SUDO ln -sfn "$SITE" "$want_site"
fi

# --- interfaces: colcon build, installed into the venv (the venv is the ROS prefix) ----
# mannequin_interfaces, and the ROS message packages no wheel provides (src/ros_vendor: tf2_msgs)
ifstamp=$VENV/.setup-stamp-interfaces
if [ ! -f "$ifstamp" ] || [ -n "$(find src/mannequin_interfaces src/ros_vendor -newer "$ifstamp" -print -quit)" ]; then
  say "colcon build mannequin_interfaces tf2_msgs"
  (
    export AMENT_PREFIX_PATH=$VENV CMAKE_PREFIX_PATH=$VENV PATH=$VENV/bin:$PATH
    "$VENV/bin/colcon" --log-base build/log build --merge-install \
      --base-paths src/mannequin_interfaces src/ros_vendor/tf2_msgs --build-base build/interfaces --install-base "$VENV" \
      --event-handlers console_direct- console_cohesion- summary+ \
      --cmake-args -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF
  )
  touch "$ifstamp"
fi

# --- mannequin itself, editable, so the node executables are on the venv's PATH --------
pkgstamp=$VENV/.setup-stamp-mannequin
if [ ! -f "$pkgstamp" ] || [ setup.py -nt "$pkgstamp" ] || [ setup.cfg -nt "$pkgstamp" ]; then
  say "pip install -e . (mannequin)"
  "$VENV/bin/python" -m pip install --quiet --no-deps --no-build-isolation -e .
  touch "$pkgstamp"
fi

# --- the shell's element loops, compiled by numba once and cached beside their sources ---
kstamp=$VENV/.setup-stamp-kernels
if [ ! -f "$kstamp" ] || [ -n "$(find src/mannequin/physics/shell -name '*.py' -newer "$kstamp" -print -quit)" ]; then
  say "compiling the shell's numba kernels"
  "$VENV/bin/python" -c 'from mannequin.physics.shell import compile_kernels; compile_kernels()'
  touch "$kstamp"
fi
[ "$(( $(date +%s) - T0 ))" -lt 2 ] || say "done"
