# Tests of client/net against the real server on loopback (in process and as
# processes), and of the viewers over gRPC and DDS.
if(TARGET tandem_client_net AND TARGET tandem_service_test_utils)
  set(net_test_deps tandem_client_net tandem_service_test_utils)
  if(TARGET tandem_dds)
    list(APPEND net_test_deps tandem_dds)
  endif()
  tandem_test(mapping_client_test SOURCES mapping_client_test.cpp DEPS ${net_test_deps} TIMEOUT 120)
  target_include_directories(mapping_client_test PRIVATE ${PROJECT_SOURCE_DIR}/tests/service)
  if(TARGET tandem_dds)
    target_compile_definitions(mapping_client_test PRIVATE TANDEM_HAVE_DDS=1)
  endif()
endif()
if(TARGET tandem_client AND TARGET tandem_service_test_utils AND TARGET tandem_render)
  tandem_test(client_process_test SOURCES client_process_test.cpp
              DEPS tandem_client_net tandem_service_test_utils tandem_render TIMEOUT 180)
  target_include_directories(client_process_test PRIVATE ${PROJECT_SOURCE_DIR}/tests/service)
  target_compile_definitions(client_process_test PRIVATE TANDEM_CLIENT_EXE="$<TARGET_FILE:tandem_client>")
  add_dependencies(client_process_test tandem_client)
endif()
# TLS against the tandem_server process, with MappingClient and tandem_viewer.
if(TARGET tandem_viewer AND TARGET tandem_server_cli AND TARGET tandem_service_test_utils)
  tandem_test(tls_test SOURCES tls_test.cpp DEPS tandem_client_net tandem_service_test_utils TIMEOUT 120)
  target_include_directories(tls_test PRIVATE ${PROJECT_SOURCE_DIR}/tests/service)
  target_compile_definitions(tls_test PRIVATE TANDEM_SERVER_EXE="$<TARGET_FILE:tandem_server_cli>"
                                              TANDEM_VIEWER_EXE="$<TARGET_FILE:tandem_viewer>")
  add_dependencies(tls_test tandem_server_cli tandem_viewer)
endif()
