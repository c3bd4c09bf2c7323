# server/dds: mesh blocks over DDS (Eclipse Cyclone DDS, C API). The IDL type
# is generated at build time by idlc; the library is used by the
# tandem_server command (publisher) and by viewers (subscriber).
if(NOT TANDEM_BUILD_SERVICE)
  return()
endif()
find_package(CycloneDDS QUIET)
if(NOT CycloneDDS_FOUND)
  message(STATUS "TANDEM: CycloneDDS not found; server/dds (tandem_dds) skipped")
  return()
endif()
idlc_generate(TARGET tandem_dds_idl FILES ${CMAKE_CURRENT_SOURCE_DIR}/idl/mesh_block.idl)
tandem_library(tandem_dds
  SOURCES src/mesh_dds.cpp
  INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
  DEPS tandem_common Threads::Threads
  PRIVATE_DEPS tandem_dds_idl CycloneDDS::ddsc)
