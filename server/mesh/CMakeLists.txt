# server/mesh: Draco coding of block meshes on a world-aligned lattice. Needs
# Draco (Debian libdraco-dev) only, besides tandem_common.
find_package(draco CONFIG QUIET)
if(NOT draco_FOUND)
  message(STATUS "tandem_mesh_codec: Draco not found (libdraco-dev); mesh coding and the service are skipped")
  return()
endif()
tandem_library(tandem_mesh_codec
  SOURCES src/mesh_codec.cpp
  INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
  DEPS tandem_common
  PRIVATE_DEPS draco::draco)
