# Tests of common/eval (and of UmeyamaAlignment in common/src/alignment.cpp,
# whose test lives in tests/common/). All carry the label "eval":
# `ctest -L eval`.
tandem_test(alignment_test SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/../common/alignment_test.cpp
  DEPS tandem_common LABELS eval)

foreach(unit bitmap_font depth_metrics json_writer mesh_metrics point_kdtree report trajectory_io
             trajectory_metrics trajectory_plot)
  tandem_test(${unit}_test SOURCES ${unit}_test.cpp DEPS tandem_eval LABELS eval)
endforeach()

# The command, run as a child process.
tandem_test(tandem_eval_cli_test SOURCES tandem_eval_cli_test.cpp DEPS tandem_eval LABELS eval)
target_compile_definitions(tandem_eval_cli_test PRIVATE TANDEM_EVAL_BINARY="$<TARGET_FILE:tandem_eval_cli>")
add_dependencies(tandem_eval_cli_test tandem_eval_cli)
