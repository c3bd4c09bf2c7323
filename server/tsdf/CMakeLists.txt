# The voxel-hashed TSDF: CPU reference implementation (+ CUDA when enabled).
tandem_library(tandem_tsdf
  SOURCES src/tsdf_map.cpp src/marching_cubes.cpp
  INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
  DEPS tandem_common)

tandem_executable(tandem_fuse SOURCES apps/fuse_sequence.cpp DEPS tandem_tsdf tandem_dataset tandem_config)
