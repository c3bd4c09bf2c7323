# System tests: the project's commands as separate processes on loopback
# (tandem_server, tandem_client, tandem_viewer), with real DDS and files.
if(NOT (TARGET tandem_server_cli AND TARGET tandem_service_test_utils AND TARGET tandem_render))
  return()
endif()

add_library(tandem_system_test_utils STATIC system_test_utils.cpp)
target_include_directories(tandem_system_test_utils PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}
                                                           ${PROJECT_SOURCE_DIR}/tests/service)
target_link_libraries(tandem_system_test_utils PUBLIC tandem_service_test_utils tandem_render tandem_test_utils)
tandem_set_warnings(tandem_system_test_utils)

# tandem_system_test(NAME SOURCES ... EXES target ... [DEPS ...]): one test
# binary that runs the command targets EXES (TANDEM_<TARGET>_EXE defines).
function(tandem_system_test name)
  cmake_parse_arguments(ARG "" "" "SOURCES;EXES;DEPS" ${ARGN})
  foreach(exe ${ARG_EXES})
    if(NOT TARGET ${exe})
      return()
    endif()
  endforeach()
  tandem_test(${name} SOURCES ${ARG_SOURCES} DEPS tandem_system_test_utils ${ARG_DEPS} TIMEOUT 120 LABELS system)
  target_compile_definitions(${name} PRIVATE TANDEM_SERVER_EXE="$<TARGET_FILE:tandem_server_cli>")
  add_dependencies(${name} tandem_server_cli)
  foreach(exe ${ARG_EXES})
    string(TOUPPER ${exe} upper)
    target_compile_definitions(${name} PRIVATE ${upper}_EXE="$<TARGET_FILE:${exe}>")
    add_dependencies(${name} ${exe})
  endforeach()
endfunction()

tandem_system_test(server_health_test SOURCES server_health_test.cpp)
tandem_system_test(client_processes_test SOURCES client_processes_test.cpp EXES tandem_client)
if(TARGET tandem_dds)  # the server publishes on DDS, one viewer follows it there
  tandem_system_test(viewer_processes_test SOURCES viewer_processes_test.cpp EXES tandem_client tandem_viewer)
endif()
if(TARGET tandem_dataset_live)
  find_package(OpenCV REQUIRED COMPONENTS core videoio)
  tandem_system_test(camera_client_test SOURCES camera_client_test.cpp EXES tandem_client
                     DEPS tandem_dataset_live opencv_core opencv_videoio)
  if(TARGET camera_client_test)
    target_include_directories(camera_client_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
  endif()
endif()
