# client/apps: the client's commands. Those with the VO need TANDEM_BUILD_CLIENT
# (tandem_vo); the viewer and the server benchmark need only client/net and
# the server library, so they build on a GPU host without OpenCV or Ceres.
if(TARGET tandem_vo)
  tandem_executable(tandem_vo_run
    SOURCES vo_run.cpp vo_app_common.cpp
    DEPS tandem_vo tandem_dataset tandem_eval tandem_config)
  if(TANDEM_BUILD_BENCHMARKS)
    tandem_executable(tandem_bench_vo
      SOURCES bench_vo.cpp vo_app_common.cpp
      DEPS tandem_vo tandem_dataset tandem_eval tandem_config tandem_render)
  endif()
endif()
if(NOT TARGET tandem_client_net)
  return()
endif()

tandem_executable(tandem_viewer SOURCES viewer.cpp DEPS tandem_client_net)
if(TARGET tandem_dds)
  target_link_libraries(tandem_viewer PRIVATE tandem_dds)
  target_compile_definitions(tandem_viewer PRIVATE TANDEM_HAVE_DDS=1)
endif()

# The tables the service benchmarks print (per-stage, per session count),
# shared by tandem_bench_service and tandem_bench_server.
if(TARGET tandem_server)
  tandem_library(tandem_bench_report
    SOURCES bench_report.cpp
    INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}
    DEPS tandem_server)
endif()

# The networked client (VO + client/net).
if(TARGET tandem_vo_link)
  tandem_executable(tandem_client
    SOURCES client_run.cpp vo_app_common.cpp
    DEPS tandem_vo_link tandem_dataset tandem_eval tandem_config)
  if(TARGET tandem_dataset_live)  # --camera (OpenCV videoio)
    target_link_libraries(tandem_client PRIVATE tandem_dataset_live)
    target_compile_definitions(tandem_client PRIVATE TANDEM_HAVE_LIVE_CAMERA=1)
  endif()
  # The whole pipeline in one process (tandem_run) and the service under
  # load (tandem_bench_service): client VO + the server library in-process.
  if(TARGET tandem_server_config)
    find_package(gRPC CONFIG REQUIRED)
    add_library(tandem_pipeline_session STATIC pipeline_session.cpp pipeline_eval.cpp vo_app_common.cpp)
    target_include_directories(tandem_pipeline_session PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
    target_link_libraries(tandem_pipeline_session PUBLIC tandem_vo_link tandem_dataset tandem_eval
                                                         tandem_config tandem_server tandem_server_config
                                                         tandem_bench_report)
    tandem_set_warnings(tandem_pipeline_session)
    tandem_executable(tandem_run SOURCES run_pipeline.cpp
      DEPS tandem_pipeline_session tandem_proto gRPC::grpc++)
    if(TANDEM_BUILD_BENCHMARKS)
      tandem_executable(tandem_bench_service SOURCES bench_service.cpp DEPS tandem_pipeline_session)
    endif()
  endif()
endif()

# The server under load without the VO (ground-truth poses): builds wherever
# the server library and client/net do.
if(TANDEM_BUILD_BENCHMARKS AND TARGET tandem_bench_report AND TARGET tandem_server_config
   AND TARGET tandem_render AND TARGET tandem_eval AND TARGET tandem_dataset)
  find_package(gRPC CONFIG REQUIRED)
  tandem_executable(tandem_bench_server SOURCES bench_server.cpp
    DEPS tandem_bench_report tandem_client_net tandem_server tandem_server_config tandem_dataset tandem_eval
         tandem_render tandem_config tandem_proto gRPC::grpc++)
endif()
if(TARGET tandem_bench_server AND TANDEM_BUILD_TESTS)
  # Smoke tests of the command: one session on a short rendered sequence with
  # sensor depth (no MVS: seconds; the renderer's depth fused at exact poses
  # must match it: d1 100 %, whatever the machine's load), and a bad option's
  # message.
  add_test(NAME bench_server_smoke
           COMMAND tandem_bench_server --seed 3 --frames 16 --keyframe-every 4 --sessions 1 --fps 10
                   --depth-source sensor --map-device cpu --eval-samples 20000
                   --server-config ${PROJECT_SOURCE_DIR}/configs/server/server.yaml)
  set_tests_properties(bench_server_smoke PROPERTIES TIMEOUT 300 LABELS service
                       PASS_REGULAR_EXPRESSION "sensor depth as fused +[1-9][0-9]* images .* d1 100.0 %"
                       FAIL_REGULAR_EXPRESSION "error:|no images|no evaluation")
  add_test(NAME bench_server_bad_option COMMAND tandem_bench_server --sessions 0,2)
  set_tests_properties(bench_server_bad_option PROPERTIES LABELS service
                       PASS_REGULAR_EXPRESSION "--sessions: .*'0' is not a count in \\[1, 64\\]")
endif()
