tandem_executable(tandem_vo_run
  SOURCES vo_run.cpp vo_app_common.cpp
  DEPS tandem_vo tandem_dataset tandem_eval tandem_config)
if(TANDEM_BUILD_BENCHMARKS)
  tandem_executable(tandem_bench_vo
    SOURCES bench_vo.cpp vo_app_common.cpp
    DEPS tandem_vo tandem_dataset tandem_eval tandem_config tandem_render)
endif()
