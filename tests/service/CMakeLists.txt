# Tests of server/mesh and server/service.
if(TARGET tandem_mesh_codec AND TARGET tandem_render)
  tandem_test(mesh_codec_test SOURCES mesh_codec_test.cpp DEPS tandem_mesh_codec tandem_tsdf tandem_render)
endif()
if(TARGET tandem_server AND TARGET tandem_render AND TARGET tandem_eval)
  add_library(tandem_service_test_utils STATIC service_test_utils.cpp)
  target_link_libraries(tandem_service_test_utils PUBLIC tandem_server tandem_render tandem_image_codec
                                                         tandem_mesh_codec GTest::gtest)
  tandem_set_warnings(tandem_service_test_utils)
  tandem_test(mapping_server_test SOURCES mapping_server_test.cpp
              DEPS tandem_service_test_utils tandem_eval TIMEOUT 120)
endif()
if(TARGET tandem_service_test_utils AND TARGET tandem_server_cli)
  tandem_test(server_process_test SOURCES server_process_test.cpp DEPS tandem_service_test_utils TIMEOUT 120)
  target_compile_definitions(server_process_test PRIVATE TANDEM_SERVER_EXE="$<TARGET_FILE:tandem_server_cli>")
  add_dependencies(server_process_test tandem_server_cli)
endif()
