# CBC environment: `source env.sh` from the repository root (bash or zsh).
#
# Gives an interactive shell (and every make target and test) the project's
# virtual environment, the cbc_ws overlay and the ROS 2 variables.
#
# DDS stays on this machine by default: Fast DDS reads config/fastdds_loopback.xml,
# which binds every socket to 127.0.0.1 and shared memory.  On a real multi-robot
# deployment the robots must discover each other over the network, so switch the
# profile off before sourcing:
#     CBC_DDS_LOOPBACK=0 source env.sh
# (or source /opt/ros/jazzy/setup.bash and cbc_ws/install/setup.bash on a robot with
# apt-installed ROS 2, which never selects this profile).
#
# ROS_DOMAIN_ID: left as you set it (0 when unset).  The test suite picks a free
# domain of its own for every run (tests/conftest.py), so parallel runs never meet.

if [ -n "${BASH_SOURCE:-}" ]; then
    CBC_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
elif [ -n "${ZSH_VERSION:-}" ]; then
    CBC_ROOT="$(cd "$(dirname "${(%):-%x}")" && pwd)"
else
    CBC_ROOT="${CBC_ROOT:-$(pwd)}"
fi
export CBC_ROOT

if [ ! -x "$CBC_ROOT/.venv/bin/python" ] || [ ! -f "$CBC_ROOT/cbc_ws/install/setup.sh" ]; then
    echo "env.sh: the environment is not set up yet; run \`make setup\` in $CBC_ROOT first" >&2
    return 1 2>/dev/null || exit 1
fi

export VIRTUAL_ENV="$CBC_ROOT/.venv"
case ":$PATH:" in
    *":$VIRTUAL_ENV/bin:"*) ;;
    *) export PATH="$VIRTUAL_ENV/bin:$PATH" ;;
esac

# The ROS wheels' libraries: setting the path here spares every Python process the
# ros_wheels_bootstrapper's re-exec at start-up (it would set the same path).
_CBC_LD="$VIRTUAL_ENV/lib"
for _d in "$VIRTUAL_ENV"/lib/python3.11/site-packages/ros_*.libs; do
    [ -d "$_d" ] && _CBC_LD="$_CBC_LD:$_d"
done
case ":${LD_LIBRARY_PATH:-}:" in
    *":$VIRTUAL_ENV/lib:"*) ;;
    *) export LD_LIBRARY_PATH="$_CBC_LD${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}" ;;
esac
export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
unset _CBC_LD _d

# The ROS wheels install their prefix into the venv itself.
export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$VIRTUAL_ENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"

# colcon's setup.sh needs to know where it lives when sourced from sh.
COLCON_CURRENT_PREFIX="$CBC_ROOT/cbc_ws/install"
_CBC_PREFIX="$COLCON_CURRENT_PREFIX"
. "$_CBC_PREFIX/setup.sh"
unset _CBC_PREFIX COLCON_CURRENT_PREFIX

export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
if [ "${CBC_DDS_LOOPBACK:-1}" != "0" ]; then
    export FASTRTPS_DEFAULT_PROFILES_FILE="$CBC_ROOT/config/fastdds_loopback.xml"
    export FASTDDS_DEFAULT_PROFILES_FILE="$CBC_ROOT/config/fastdds_loopback.xml"
    export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
else
    unset FASTRTPS_DEFAULT_PROFILES_FILE FASTDDS_DEFAULT_PROFILES_FILE ROS_AUTOMATIC_DISCOVERY_RANGE
fi
