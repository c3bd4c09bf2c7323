# Thin executables of the server.
if(TARGET tandem_server)
  # The server preset's map keys (depth_source, map:, mvs:), shared with the
  # one-process commands in client/apps.
  tandem_library(tandem_server_config
    SOURCES map_config.cpp
    INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}
    DEPS tandem_server tandem_config)
  tandem_executable(tandem_server_cli SOURCES tandem_server.cpp DEPS tandem_server tandem_server_config tandem_config)
  # The command is called tandem_server; the library owns the target name.
  set_target_properties(tandem_server_cli PROPERTIES OUTPUT_NAME tandem_server)
  # DDS mesh publishing (dds.enabled in server.yaml) when server/dds is built.
  if(TARGET tandem_dds)
    target_link_libraries(tandem_server_cli PRIVATE tandem_dds)
    target_compile_definitions(tandem_server_cli PRIVATE TANDEM_HAVE_DDS=1)
  endif()
endif()
