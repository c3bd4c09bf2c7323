tandem_executable(tandem_vo_run
  SOURCES vo_run.cpp vo_app_common.cpp
  DEPS tandem_vo tandem_dataset tandem_eval tandem_config)
if(TANDEM_BUILD_BENCHMARKS)
  tandem_executable(tandem_bench_vo
    SOURCES bench_vo.cpp vo_app_common.cpp
    DEPS tandem_vo tandem_dataset tandem_eval tandem_config tandem_render)
endif()
# The networked client and the mesh viewer (client/net).
if(TARGET tandem_client_net)
  tandem_executable(tandem_client
    SOURCES client_run.cpp vo_app_common.cpp
    DEPS tandem_client_net tandem_vo tandem_dataset tandem_eval tandem_config)
  tandem_executable(tandem_viewer SOURCES viewer.cpp DEPS tandem_client_net)
  # The whole pipeline in one process (tandem_run) and the service under
  # load (tandem_bench_service): client VO + the server library in-process.
  if(TARGET tandem_server_config)
    find_package(gRPC CONFIG REQUIRED)
    add_library(tandem_pipeline_session STATIC pipeline_session.cpp vo_app_common.cpp)
    target_include_directories(tandem_pipeline_session PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
    target_link_libraries(tandem_pipeline_session PUBLIC tandem_client_net tandem_vo tandem_dataset tandem_eval
                                                         tandem_config tandem_server tandem_server_config)
    tandem_set_warnings(tandem_pipeline_session)
    tandem_executable(tandem_run SOURCES run_pipeline.cpp
      DEPS tandem_pipeline_session tandem_proto gRPC::grpc++)
    if(TANDEM_BUILD_BENCHMARKS)
      tandem_executable(tandem_bench_service SOURCES bench_service.cpp DEPS tandem_pipeline_session)
    endif()
  endif()
  if(TARGET tandem_dds)
    target_link_libraries(tandem_viewer PRIVATE tandem_dds)
    target_compile_definitions(tandem_viewer PRIVATE TANDEM_HAVE_DDS=1)
  endif()
endif()
