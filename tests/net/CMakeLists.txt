# Tests of client/net against the real server on loopback (in process); the
# commands as processes are in tests/system.
if(TARGET tandem_client_net AND TARGET tandem_service_test_utils)
  tandem_test(mapping_client_test SOURCES mapping_client_test.cpp
              DEPS tandem_client_net tandem_service_test_utils TIMEOUT 120)
  target_include_directories(mapping_client_test PRIVATE ${PROJECT_SOURCE_DIR}/tests/service)
endif()
# TLS against the tandem_server process, with MappingClient and tandem_viewer.
if(TARGET tandem_viewer AND TARGET tandem_server_cli AND TARGET tandem_service_test_utils)
  tandem_test(tls_test SOURCES tls_test.cpp DEPS tandem_client_net tandem_service_test_utils TIMEOUT 120)
  target_include_directories(tls_test PRIVATE ${PROJECT_SOURCE_DIR}/tests/service)
  target_compile_definitions(tls_test PRIVATE TANDEM_SERVER_EXE="$<TARGET_FILE:tandem_server_cli>"
                                              TANDEM_VIEWER_EXE="$<TARGET_FILE:tandem_viewer>")
  add_dependencies(tls_test tandem_server_cli tandem_viewer)
endif()
