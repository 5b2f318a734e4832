# Source me:  source scripts/env.sh
# Makes the repo's .venv (created by scripts/setup.sh) the active Python and the ROS 2 prefix:
# PATH, VIRTUAL_ENV, AMENT_PREFIX_PATH (ament index: share dirs, .msg files; needed to build
# against it), CMAKE_PREFIX_PATH, FASTDDS_DEFAULT_PROFILES_FILE. Safe to source more than once.
# With a colcon overlay built on top:  source scripts/env.sh && source install/setup.bash
if [ -n "${BASH_SOURCE[0]:-}" ]; then
    _exo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
elif [ -n "${ZSH_VERSION:-}" ]; then
    # shellcheck disable=SC2296
    _exo_root="$(cd "$(dirname "${(%):-%x}")/.." && pwd)"
else
    _exo_root="$(pwd)"
fi
_exo_venv="$_exo_root/.venv"
if [ ! -x "$_exo_venv/bin/python" ]; then
    echo "env.sh: no $_exo_venv yet; run: bash scripts/setup.sh" >&2
else
    _exo_prepend() {  # _exo_prepend VAR DIR: put DIR first in the colon list VAR, once
        local cur
        eval "cur=\${$1:-}"
        case ":$cur:" in
            *":$2:"*) ;;
            *) if [ -n "$cur" ]; then export "$1=$2:$cur"; else export "$1=$2"; fi ;;
        esac
    }
    export VIRTUAL_ENV="$_exo_venv"
    export EXCAVATOR_OSC_ROOT="$_exo_root"
    _exo_prepend PATH "$_exo_venv/bin"
    _exo_prepend AMENT_PREFIX_PATH "$_exo_venv"
    _exo_prepend CMAKE_PREFIX_PATH "$_exo_venv"
    # The graph's Fast DDS profile (discovery timing at start-up: config/fastdds.xml says
    # why), unless a profiles file is set already (excavator_control/core/paths.py: the same)
    if [ -z "${FASTDDS_DEFAULT_PROFILES_FILE:-}" ] && [ -z "${FASTRTPS_DEFAULT_PROFILES_FILE:-}" ]; then
        export FASTDDS_DEFAULT_PROFILES_FILE="$_exo_root/config/fastdds.xml"
    fi
    # A Python of another venv would inherit this and then fail to import rclpy.
    unset _ROS_WHEELS_BOOTSTRAP_COMPLETE
    unset -f _exo_prepend
fi
unset _exo_root _exo_venv
