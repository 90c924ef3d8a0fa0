#!/usr/bin/env bash
# Build the interface packages in interfaces/ and install them into a virtual environment that
# already holds requirements.txt (the README's set-up runs it before `pip install -e .`):
#   kilobot_interfaces  always;
#   tf2_msgs            only where no ROS install provides it (the PyPI wheel set lacks it).
# First the pinned build-only wheels (requirements-build.txt), then cmake configure, build and
# install of each package. A package whose sources, requirements and build settings are unchanged
# since its last install is skipped, so a second run takes about a second.
#
# usage: bash tools/build_interfaces.sh VENV [BUILD_DIR]
# needs: cmake >= 3.19, a C and C++ compiler, the Python headers (python3-dev for a Debian python)
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
VENV=$(cd "${1:?usage: build_interfaces.sh VENV [BUILD_DIR]}" && pwd)
BUILD=${2:-$ROOT/build/interfaces}
PY="$VENV/bin/python"
SITE=$("$PY" -c 'import sysconfig; print(sysconfig.get_path("purelib"))')
export PATH="$VENV/bin:$PATH"
export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$VENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"

# where another prefix (a ROS 2 install) has tf2_msgs, use that one and build none of ours
provided_elsewhere() {
    local prefix
    IFS=: read -ra prefixes <<< "$AMENT_PREFIX_PATH"
    for prefix in "${prefixes[@]}"; do
        if [ -n "$prefix" ] && [ "$prefix" != "$VENV" ] && [ -f "$prefix/share/$1/package.xml" ]; then
            echo "$prefix"
            return 0
        fi
    done
    return 1
}

# what a package's install depends on: its sources, the shared CMake fix, the pinned wheels and
# the settings below; an install stamped with the same digest is current
digest() {
    (cd "$ROOT" && find "interfaces/$1" interfaces/cmake -type f -print0 | sort -z | xargs -0 sha256sum
     sha256sum requirements.txt requirements-build.txt tools/build_interfaces.sh
     echo "$PY $SITE") | sha256sum | cut -d' ' -f1
}

packages=(kilobot_interfaces)
if elsewhere=$(provided_elsewhere tf2_msgs); then
    echo "tf2_msgs: using the one in $elsewhere (not building ours)"
else
    packages=(tf2_msgs "${packages[@]}")
fi

stale=()
for pkg in "${packages[@]}"; do
    stamp="$VENV/share/$pkg/kilobot_build_digest"
    if [ "$(cat "$stamp" 2>/dev/null)" == "$(digest "$pkg")" ]; then
        echo "$pkg: installed in $VENV and current"
    else
        stale+=("$pkg")
    fi
done
[ ${#stale[@]} -eq 0 ] && exit 0

"$PY" -m pip install -q --no-deps -r "$ROOT/requirements-build.txt"
mkdir -p "$BUILD"
for pkg in "${stale[@]}"; do
    start=$SECONDS
    cmake -S "$ROOT/interfaces/$pkg" -B "$BUILD/$pkg" -DCMAKE_BUILD_TYPE=Release \
        -DBUILD_TESTING=OFF -DCMAKE_INSTALL_PREFIX="$VENV" \
        -DPython3_EXECUTABLE="$PY" -DPython3_FIND_VIRTUALENV=ONLY \
        -DPYTHON_INSTALL_DIR="${SITE#"$VENV"/}" > "$BUILD/$pkg.log" 2>&1 \
        && cmake --build "$BUILD/$pkg" -j"${JOBS:-2}" >> "$BUILD/$pkg.log" 2>&1 \
        && cmake --install "$BUILD/$pkg" >> "$BUILD/$pkg.log" 2>&1 \
        || { tail -n 40 "$BUILD/$pkg.log" >&2; echo "$pkg: build failed (log: $BUILD/$pkg.log)" >&2; exit 1; }
    digest "$pkg" > "$VENV/share/$pkg/kilobot_build_digest"
    echo "$pkg: built and installed into $VENV in $((SECONDS - start)) s"
done
