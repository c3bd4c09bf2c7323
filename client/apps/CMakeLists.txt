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
  if(TARGET tandem_dds)
    target_link_libraries(tandem_viewer PRIVATE tandem_dds)
    target_compile_definitions(tandem_viewer PRIVATE TANDEM_HAVE_DDS=1)
  endif()
endif()
