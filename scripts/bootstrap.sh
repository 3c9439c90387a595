# shellcheck shell=bash
# Shared set-up for scripts/run and scripts/test (source it; do not execute it).
#
# Makes sure $REACH_ROS_VENV (default: <repo>/.venv) exists, holds the pinned requirements
# (requirements.txt + requirements-test.txt) and a regular (non-editable) install of this
# package, then exports the environment to use it. A regular install is used because editable
# installs skip data_files, and those provide the ROS layout: <venv>/lib/reach_ros/<executable>
# for `ros2 run`, <venv>/share/reach_ros/{package.xml,config/} and the ament index marker.
#
# Staleness is decided by two content hashes stored in the venv:
#   requirements: requirements*.txt, the venv's Python version, BOOTSTRAP_ABI below;
#   package:      setup.py, setup.cfg, package.xml, resource/, scripts/launchers/, launch/, and the
#                 git-tracked or untracked-but-not-ignored files under reach_ros/ and config/.
# When both match (the common case) this costs a few milliseconds and starts no Python.
#
# Knobs: REACH_ROS_VENV (venv path), REACH_ROS_PYTHON_BIN (interpreter that creates the venv,
# default python3), REACH_ROS_QUIET_BOOTSTRAP=1 (less output).

set -euo pipefail

# Bump to force every existing venv to reinstall its requirements.
BOOTSTRAP_ABI=1

REACH_ROS_ROOT=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")/.." && pwd)
VENV=${REACH_ROS_VENV:-$REACH_ROS_ROOT/.venv}

_rr_log() {
  [ "${REACH_ROS_QUIET_BOOTSTRAP:-0}" = 1 ] || echo "bootstrap: $*" >&2
}

_rr_pip() {
  # pip in the venv, without the "Location 'file:///...' is ignored" noise that local
  # find-links/extra-index configurations print for every package they do not carry.
  local rc=0
  "$VENV/bin/python" -m pip --disable-pip-version-check "$@" 2> >(
    grep -v "^WARNING: Location 'file:" >&2 || true
  ) || rc=$?
  return "$rc"
}

_rr_sha256() {
  # sha256 of stdin, hex only
  if command -v sha256sum >/dev/null 2>&1; then
    sha256sum | cut -d' ' -f1
  else
    shasum -a 256 | cut -d' ' -f1
  fi
}

# NUL-separated list of the files that make up the installed package, sorted, relative to the
# repository root. Used both for the staleness hash and to stage the sources for `pip install`.
_rr_package_files() {
  (
    cd -- "$REACH_ROS_ROOT"
    local fixed=(setup.py setup.cfg package.xml)
    local trees=(resource scripts/launchers reach_ros config launch)
    {
      if git rev-parse --is-inside-work-tree >/dev/null 2>&1; then
        git ls-files -z --cached --others --exclude-standard -- "${fixed[@]}" "${trees[@]}"
      else
        for f in "${fixed[@]}"; do
          if [ -e "$f" ]; then printf '%s\0' "$f"; fi
        done
        find "${trees[@]}" -type f ! -path '*/__pycache__/*' ! -name '*.py[co]' -print0 \
          2>/dev/null || true
      fi
    } | while IFS= read -r -d '' f; do
      # `git ls-files --cached` also lists files deleted from the work tree; skip those.
      if [ -f "$f" ]; then printf '%s\0' "$f"; fi
    done | LC_ALL=C sort -z -u
  )
}

_rr_requirements_hash() {
  (
    cd -- "$REACH_ROS_ROOT"
    echo "abi=$BOOTSTRAP_ABI"
    grep -i '^version' "$VENV/pyvenv.cfg" 2>/dev/null || true
    cat requirements.txt requirements-test.txt
  ) | _rr_sha256
}

_rr_package_hash() {
  (
    cd -- "$REACH_ROS_ROOT"
    # names and contents, so renames and moves count too
    _rr_package_files | xargs -0 -r sha256sum
  ) | _rr_sha256
}

_rr_bootstrap() {
  local py=${REACH_ROS_PYTHON_BIN:-python3}
  local req_stamp=$VENV/.reach_ros_requirements.sha256
  local pkg_stamp=$VENV/.reach_ros_package.sha256

  if [ ! -x "$VENV/bin/python" ]; then
    if ! "$py" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
      echo "bootstrap: $py is missing or older than Python 3.11 (the pins need 3.11+);" \
        "set REACH_ROS_PYTHON_BIN to a newer interpreter" >&2
      return 1
    fi
    _rr_log "creating virtual environment $VENV with $(command -v "$py")"
    "$py" -m venv "$VENV" || {
      echo "bootstrap: '$py -m venv' failed (on Debian/Ubuntu: apt-get install python3-venv)" >&2
      return 1
    }
    rm -f "$req_stamp" "$pkg_stamp"
  fi

  local req_hash pkg_hash
  req_hash=$(_rr_requirements_hash)
  if [ "$(cat "$req_stamp" 2>/dev/null)" != "$req_hash" ]; then
    _rr_log "installing pinned requirements into $VENV (first run: about 3 minutes and 1.1 GB with a warm pip cache)"
    _rr_pip install --quiet -r "$REACH_ROS_ROOT/requirements-test.txt" || {
      echo "bootstrap: requirements install failed; to start over: rm -rf '$VENV'" >&2
      return 1
    }
    local check
    check=$(_rr_pip check 2>&1) || {
      echo "$check" >&2
      echo "bootstrap: 'pip check' found inconsistent pins in requirements*.txt" >&2
      return 1
    }
    echo "$req_hash" >"$req_stamp"
    rm -f "$pkg_stamp" # reinstall the package on top of fresh requirements
  fi

  pkg_hash=$(_rr_package_hash)
  if [ "$(cat "$pkg_stamp" 2>/dev/null)" != "$pkg_hash" ]; then
    _rr_log "installing reach_ros (regular install) into $VENV"
    # Build from a staged copy of exactly the hashed files: keeps build/ and *.egg-info out of
    # the work tree, and stale build/lib files (deleted modules) out of the installed package.
    local stage rc=0
    stage=$(mktemp -d "${TMPDIR:-/tmp}/reach_ros_stage.XXXXXX")
    (cd -- "$REACH_ROS_ROOT" && _rr_package_files | tar --null -T - -cf - | tar -xf - -C "$stage")
    _rr_pip install --quiet --no-deps --no-build-isolation --force-reinstall "$stage" || rc=$?
    rm -rf -- "$stage"
    if [ "$rc" -ne 0 ]; then
      echo "bootstrap: 'pip install .' of reach_ros failed (rc=$rc)" >&2
      return "$rc"
    fi
    echo "$pkg_hash" >"$pkg_stamp"
  fi
}

_rr_activate_hook() {
  # `source .venv/bin/activate` must give the environment the scripts export: the venv is the
  # ROS install prefix, so AMENT_PREFIX_PATH must name it (ament_index lookups, `ros2 run`).
  # Appended once to the venv's activate script; its `deactivate` restores the old value.
  local activate=$VENV/bin/activate marker="# >>> reach_ros: AMENT_PREFIX_PATH (v2) >>>"
  [ -f "$activate" ] || return 0
  grep -qF "$marker" "$activate" && return 0
  _rr_log "adding AMENT_PREFIX_PATH to $activate"
  # an older version of the block goes first
  sed -i.bak '/^# >>> reach_ros: AMENT_PREFIX_PATH/,/^# <<< reach_ros: AMENT_PREFIX_PATH/d' \
    "$activate" && rm -f "$activate.bak"
  cat >>"$activate" <<'HOOK'
# >>> reach_ros: AMENT_PREFIX_PATH (v2) >>>
# Added by reach_ros's scripts/bootstrap.sh: the venv is the ROS install prefix of reach_ros
# (share/ament_index, share/reach_ros, lib/reach_ros). deactivate restores the old value;
# sourcing activate again keeps the value from before the first activation.
if [ -z "${_REACH_ROS_AMENT_SAVED-}" ]; then
    _REACH_ROS_OLD_AMENT_PREFIX_PATH="${AMENT_PREFIX_PATH-}"
    _REACH_ROS_HAD_AMENT_PREFIX_PATH="${AMENT_PREFIX_PATH+x}"
    _REACH_ROS_AMENT_SAVED=1
fi
case ":${AMENT_PREFIX_PATH-}:" in
  *":$VIRTUAL_ENV:"*) ;;
  *) AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
esac
export AMENT_PREFIX_PATH
eval "_reach_ros_venv_$(declare -f deactivate)"
deactivate () {
    if [ -n "${_REACH_ROS_HAD_AMENT_PREFIX_PATH-}" ]; then
        export AMENT_PREFIX_PATH="$_REACH_ROS_OLD_AMENT_PREFIX_PATH"
    else
        unset AMENT_PREFIX_PATH
    fi
    unset _REACH_ROS_OLD_AMENT_PREFIX_PATH _REACH_ROS_HAD_AMENT_PREFIX_PATH _REACH_ROS_AMENT_SAVED
    _reach_ros_venv_deactivate "$@"
    if [ "${1-}" != nondestructive ]; then
        unset -f _reach_ros_venv_deactivate
    fi
}
# <<< reach_ros: AMENT_PREFIX_PATH <<<
HOOK
}

_rr_with_lock() {
  # Serialise concurrent bootstraps (e.g. scripts/run and scripts/test started together).
  # (`python -m venv` is happy to fill an existing, empty directory.)
  mkdir -p -- "$VENV"
  if command -v flock >/dev/null 2>&1; then
    (
      flock 9
      _rr_bootstrap
      _rr_activate_hook
    ) 9>"$VENV/.reach_ros_bootstrap.lock"
  else
    _rr_bootstrap
    _rr_activate_hook
  fi
}

_rr_with_lock

# The environment for everything that follows.
export VIRTUAL_ENV=$VENV
export PATH=$VENV/bin:$PATH
# The venv prefix is the ROS install prefix (share/ament_index, share/reach_ros, lib/reach_ros).
export AMENT_PREFIX_PATH=$VENV
# A sourced /opt/ros/<distro> would put another rclpy (for another Python) first on the path.
unset PYTHONPATH
# The ROS wheels re-exec Python once to set LD_LIBRARY_PATH, guarded by this variable; an
# inherited value would skip that for our interpreter, so let it run afresh.
unset _ROS_WHEELS_BOOTSTRAP_COMPLETE
# Keep DDS discovery on this machine unless the caller chose otherwise.
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
unset -f _rr_log _rr_pip _rr_sha256 _rr_package_files _rr_requirements_hash _rr_package_hash \
  _rr_bootstrap _rr_activate_hook _rr_with_lock
