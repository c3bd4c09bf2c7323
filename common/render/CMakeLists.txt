# tandem_render: deterministic synthetic indoor scenes, trajectories and
# images (VO/TSDF tests, training data), plus the sequence writer command and
# its benchmark.

tandem_library(tandem_render
  SOURCES
    src/material.cpp
    src/scene.cpp
    src/renderer.cpp
    src/trajectory.cpp
    src/photometric.cpp
    src/sequence.cpp
  INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
  DEPS tandem_common)

tandem_executable(tandem_render_sequence
  SOURCES apps/render_sequence.cpp
  DEPS tandem_render tandem_config)

if(TANDEM_BUILD_BENCHMARKS)
  tandem_executable(tandem_bench_render
    SOURCES apps/bench_render.cpp
    DEPS tandem_render)
endif()
