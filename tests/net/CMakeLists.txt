# Tests of client/net against the real server on loopback (in process); the
# commands as processes are in tests/system.
if(TARGET tandem_client_net AND TARGET tandem_service_test_utils)
  tandem_test(mapping_client_test SOURCES mapping_client_test.cpp
              DEPS tandem_client_net tandem_service_test_utils TIMEOUT 120)
  target_include_directories(mapping_client_test PRIVATE ${PROJECT_SOURCE_DIR}/tests/service)
endif()
# The VO link with the real VO on rendered frames (a tracking reset) and the
# real server on loopback.
if(TARGET tandem_vo_link AND TARGET tandem_service_test_utils AND TARGET tandem_render)
  tandem_test(vo_link_test SOURCES vo_link_test.cpp ${PROJECT_SOURCE_DIR}/tests/client/vo_test_scene.cpp
              DEPS tandem_vo_link tandem_service_test_utils tandem_render TIMEOUT 300)
  target_include_directories(vo_link_test PRIVATE ${PROJECT_SOURCE_DIR}/tests/service ${PROJECT_SOURCE_DIR}/tests/client)
endif()
# TLS against the tandem_server process, with MappingClient and tandem_viewer.
if(TARGET tandem_viewer AND TARGET tandem_server_cli AND TARGET tandem_service_test_utils)
  tandem_test(tls_test SOURCES tls_test.cpp DEPS tandem_client_net tandem_service_test_utils TIMEOUT 120)
  target_include_directories(tls_test PRIVATE ${PROJECT_SOURCE_DIR}/tests/service)
  target_compile_definitions(tls_test PRIVATE TANDEM_SERVER_EXE="$<TARGET_FILE:tandem_server_cli>"
                                              TANDEM_VIEWER_EXE="$<TARGET_FILE:tandem_viewer>")
  add_dependencies(tls_test tandem_server_cli tandem_viewer)
endif()
