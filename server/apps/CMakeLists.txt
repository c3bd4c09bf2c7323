# Thin executables of the server.
if(TARGET tandem_server)
  tandem_executable(tandem_server_cli SOURCES tandem_server.cpp DEPS tandem_server tandem_config)
  # The command is called tandem_server; the library owns the target name.
  set_target_properties(tandem_server_cli PROPERTIES OUTPUT_NAME tandem_server)
  # DDS mesh publishing (dds.enabled in server.yaml) when server/dds is built.
  if(TARGET tandem_dds)
    target_link_libraries(tandem_server_cli PRIVATE tandem_dds)
    target_compile_definitions(tandem_server_cli PRIVATE TANDEM_HAVE_DDS=1)
  endif()
endif()
