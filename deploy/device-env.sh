# Sourced on a GPU build host, from the project's root: the packages carried
# in .device/ (../shared/device/prepare-carry.sh) unpacked into a prefix, as
# .device/env.sh does, plus what that prefix needs for this project:
#  - Debian's Draco CMake targets name the prefix "/usr" itself (env.sh's
#    rewrite only catches "/usr/..."): point them at the prefix;
#  - Cyclone DDS keeps dds/features.h in the multiarch include folder
#    (/usr/include/x86_64-linux-gnu), which the compiler searches only under
#    /usr: add the prefix's one to the compilers' include path;
#  - some pkg-config files (RE2's, which gRPC links through) give
#    libdir=/usr/... outright: point those at the prefix, and let the linker
#    search the prefix's library folder for -l options.
# Then configure with $TANDEM_DEVICE_CMAKE_ARGS (see deploy/gpu-service-check.sh).
_tandem_dev=${TANDEM_DEVICE_DIR:-.device}
if [ ! -f "$_tandem_dev/env.sh" ]; then
  echo "deploy/device-env.sh: $_tandem_dev/env.sh not found (run ../shared/device/prepare-carry.sh here and carry .device)" >&2
  return 1 2>/dev/null || exit 1
fi
# shellcheck disable=SC1091
source "$_tandem_dev/env.sh"
for _f in "$TANDEM_DEPS"/usr/lib/x86_64-linux-gnu/cmake/draco/draco-targets.cmake; do
  [ -f "$_f" ] && sed -i "s#set(_IMPORT_PREFIX \"/usr\")#set(_IMPORT_PREFIX \"$TANDEM_DEPS/usr\")#" "$_f"
done
find "$TANDEM_DEPS/usr" -name "*.pc" -exec sed -i "s#^\(libdir\|includedir\)=/usr/#\1=$TANDEM_DEPS/usr/#" {} +
export LIBRARY_PATH=$TANDEM_DEPS/usr/lib/x86_64-linux-gnu${LIBRARY_PATH:+:$LIBRARY_PATH}
export CPATH=$TANDEM_DEPS/usr/include/x86_64-linux-gnu${CPATH:+:$CPATH}
unset _tandem_dev _f
