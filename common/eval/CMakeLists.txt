# common/eval: trajectory (ATE/RPE, evo-compatible), depth and mesh metrics,
# JSON reports and trajectory plots; the `tandem_eval` command.
tandem_library(tandem_eval
  SOURCES
    src/bitmap_font.cpp
    src/depth_metrics.cpp
    src/json_writer.cpp
    src/mesh_metrics.cpp
    src/point_kdtree.cpp
    src/report.cpp
    src/trajectory_io.cpp
    src/trajectory_metrics.cpp
    src/trajectory_plot.cpp
  INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
  DEPS tandem_common Threads::Threads)

tandem_executable(tandem_eval_cli
  SOURCES apps/tandem_eval.cpp
  DEPS tandem_eval tandem_config)
# The command is called tandem_eval; the target name differs from the library's.
set_target_properties(tandem_eval_cli PROPERTIES OUTPUT_NAME tandem_eval)
