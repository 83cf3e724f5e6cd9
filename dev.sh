#!/usr/bin/env bash
# One entry point for newcomers and CI. Every command first makes sure .venv is set up.
#   ./dev.sh demo    the main job on the simulator
#   ./dev.sh test    lint, type checks and every test
#   ./dev.sh bench   the benchmarks (timing figures; never run as tests)
#   ./dev.sh setup   only (re)create .venv from requirements.txt (+ the upstream ros2 CLI, see below)
# The upstream ROS 2 command line (ros2 run/launch/param/topic/service/...) goes into .venv too when
# its kit is beside the clone (../shared/ros2-cli/install.sh, or $FTSM_ROS2_CLI_KIT); the tests
# marked ros_cli use it, or a `ros2` already on PATH (a full ROS 2 install), and skip otherwise.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"
ROOT=$PWD
VENV=$ROOT/.venv
PY=$VENV/bin/python
PKGS=(ftsm_crane_control ftsm_crane_sim ftsm_crane_bridge)

# What the venv is installed from: the pins and the packages' setup.py (their entry points).
fingerprint() {
    cat requirements.txt "${PKGS[@]/%//setup.py}"
}

setup() {
    local stamp=$VENV/.installed
    if [[ -x $PY && -f $stamp ]] && cmp -s <(fingerprint) "$stamp"; then
        return 0
    fi
    echo "== setting up $VENV (first run takes a few minutes)" >&2
    [[ -x $PY ]] || python3 -m venv "$VENV"
    "$PY" -m pip install --quiet --disable-pip-version-check --upgrade pip >&2
    "$PY" -m pip install --quiet --disable-pip-version-check -r requirements.txt >&2
    local args=()
    for p in "${PKGS[@]}"; do args+=(-e "./$p"); done
    # Out with the old installs first: an executable that moved from one package to another
    # (crane_recorder, virtual_mcu) would otherwise go with the old install of its former package.
    "$PY" -m pip uninstall --quiet --disable-pip-version-check -y "${PKGS[@]}" >/dev/null 2>&1 || true
    "$PY" -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation --config-settings editable_mode=compat "${args[@]}" >&2
    fingerprint > "$stamp"
}

setup_ros2_cli() {
    local kit=${FTSM_ROS2_CLI_KIT:-$ROOT/../shared/ros2-cli/install.sh} stamp=$VENV/.ros2-cli
    [[ -f $kit ]] || return 0
    [[ -f $stamp ]] && cmp -s requirements.txt "$stamp" && return 0
    echo "== installing the upstream ros2 command line into $VENV from $kit" >&2
    bash "$kit" "$VENV" >&2
    cp requirements.txt "$stamp"
}

# The firmware's Cortex-M4F build check (test_firmware_mcu.py) needs arm-none-eabi-gcc; it skips
# without one. CI installs it from Debian (root, apt); elsewhere this only says how, once.
setup_cross_compiler() {
    command -v arm-none-eabi-gcc >/dev/null && return 0
    local pkgs=(gcc-arm-none-eabi libnewlib-arm-none-eabi)
    if [[ ${CI:-} == true && $(id -u) == 0 ]] && command -v apt-get >/dev/null; then
        echo "== installing ${pkgs[*]} (the firmware's Cortex-M4F build check)" >&2
        { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
            "${pkgs[@]}"; } >/dev/null 2>&1 || echo "   could not install them: that check skips" >&2
    elif [[ ! -f $VENV/.cross-hint ]]; then
        echo "note: no arm-none-eabi-gcc, so the firmware's Cortex-M4F build check skips" \
             "(Debian: sudo apt-get install ${pkgs[*]})" >&2
        touch "$VENV/.cross-hint"
    fi
}

ros_env() {
    # Keep DDS traffic on this machine and away from other runs: one domain per invocation.
    export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
    export RMW_IMPLEMENTATION=${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}
    export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(( ($$ % 100) + 1 ))}
    export PATH=$VENV/bin:$PATH
    # The message packages from PyPI live in the venv's ament index (ros2 interface show std_msgs/msg/Float64).
    export AMENT_PREFIX_PATH=$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}
}

cmd=${1:-help}
shift || true
case $cmd in
    setup) setup; setup_ros2_cli ;;
    demo)
        setup; ros_env
        exec "$VENV/bin/ftsm-crane" demo "$@" ;;
    test)
        setup; setup_ros2_cli; setup_cross_compiler; ros_env
        "$VENV/bin/ruff" check .
        "$VENV/bin/mypy"
        set +e
        "$PY" -m pytest "$@"
        rc=$?
        set -e
        if [[ $rc -eq 5 ]]; then
            echo "error: pytest collected no tests; the suite must not pass silently" >&2
            exit 1
        fi
        exit $rc ;;
    bench)
        setup; ros_env
        exec "$PY" bench/run_all.py "$@" ;;
    *)
        sed -n '2,7p' "$0" >&2; exit 2 ;;
esac
