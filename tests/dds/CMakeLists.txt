# Tests of server/dds over real Cyclone DDS, restricted to the loopback interface.
if(TARGET tandem_dds AND TARGET tandem_mesh_codec AND TARGET tandem_viewer)
  tandem_test(mesh_dds_test SOURCES mesh_dds_test.cpp DEPS tandem_dds tandem_mesh_codec TIMEOUT 120)
  target_compile_definitions(mesh_dds_test PRIVATE TANDEM_VIEWER_EXE="$<TARGET_FILE:tandem_viewer>")
  add_dependencies(mesh_dds_test tandem_viewer)
endif()
