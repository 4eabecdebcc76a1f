# shellcheck shell=bash
# Source this file (bash): `source tools/ros_env.sh`.
# Activates the repo's venv (.venv, a ROS 2 Jazzy prefix made from PyPI wheels, see docs/install.md) and keeps all
# DDS traffic on this machine (loopback UDP + shared memory only).
#
# Variables honoured: COMPANDER_VENV (default <repo>/.venv), ROS_DOMAIN_ID (default 42).

_compander_env_src="${BASH_SOURCE[0]:-$0}"
COMPANDER_REPO="$(cd "$(dirname "$_compander_env_src")/.." && pwd)"
export COMPANDER_REPO
unset _compander_env_src
COMPANDER_VENV="${COMPANDER_VENV:-$COMPANDER_REPO/.venv}"
export COMPANDER_VENV

if [ ! -x "$COMPANDER_VENV/bin/python" ]; then
  echo "tools/ros_env.sh: no venv at $COMPANDER_VENV; run: bash tools/setup_venv.sh" >&2
  return 1 2>/dev/null || exit 1
fi

# Activate the venv (activate is not nounset-safe in every Python version).
_compander_had_u=0
case $- in *u*) _compander_had_u=1; set +u ;; esac
VIRTUAL_ENV_DISABLE_PROMPT="${VIRTUAL_ENV_DISABLE_PROMPT:-1}"
# shellcheck disable=SC1091
. "$COMPANDER_VENV/bin/activate"
[ "$_compander_had_u" = 1 ] && set -u
unset _compander_had_u

_compander_prepend() {  # _compander_prepend VAR DIR: put DIR first in the colon list VAR, once
  local var="$1" dir="$2" cur
  cur="${!var:-}"
  case ":$cur:" in
    *":$dir:"*) ;;
    *) if [ -n "$cur" ]; then export "$var=$dir:$cur"; else export "$var=$dir"; fi ;;
  esac
}

# The venv is a ROS prefix: ament index, share/, lib/ (the ROS .so files), lib/pythonX.Y/site-packages.
_compander_prepend AMENT_PREFIX_PATH "$COMPANDER_VENV"
_compander_prepend CMAKE_PREFIX_PATH "$COMPANDER_VENV"
_compander_pyver="$("$COMPANDER_VENV/bin/python" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")' 2>/dev/null \
  || ls "$COMPANDER_VENV/lib" | sed -n 's/^python\([0-9]*\.[0-9]*\)$/\1/p' | head -n1)"
_compander_site="$COMPANDER_VENV/lib/python$_compander_pyver/site-packages"
for _compander_d in "$_compander_site"/ros_*.libs; do
  [ -d "$_compander_d" ] && _compander_prepend LD_LIBRARY_PATH "$_compander_d"
done
_compander_prepend LD_LIBRARY_PATH "$COMPANDER_VENV/lib"
# LD_LIBRARY_PATH is already what the ros_wheels_bootstrapper .pth would set: skip its re-exec of every python.
# (No PYTHONPATH: everything, compander_interfaces included, is in the venv's own site-packages.)
export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
unset _compander_d _compander_site _compander_pyver
unset -f _compander_prepend

# ROS 2 / DDS: Fast DDS on loopback and shared memory only.
export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-42}"
export FASTRTPS_DEFAULT_PROFILES_FILE="$COMPANDER_REPO/tools/fastdds_localhost.xml"
export FASTDDS_DEFAULT_PROFILES_FILE="$COMPANDER_REPO/tools/fastdds_localhost.xml"
unset ROS_LOCALHOST_ONLY ROS_STATIC_PEERS
export PYTHONUNBUFFERED="${PYTHONUNBUFFERED:-1}"
