# The voxel-hashed TSDF: CPU reference implementation (+ CUDA when enabled).
tandem_library(tandem_tsdf
  SOURCES src/tsdf_map.cpp src/marching_cubes.cpp
  INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
  DEPS tandem_common)

tandem_executable(tandem_fuse SOURCES apps/fuse_sequence.cpp DEPS tandem_tsdf tandem_dataset tandem_config)

# The CUDA map (same behaviour as tandem_tsdf's TsdfMap, on a GPU). Kernels
# build with -fmad=false: the CPU reference does not contract a*b+c into FMAs,
# and bit-equal arithmetic makes both maps take the same discrete decisions
# (blocks, pixels, zero crossings); see src/cuda/README.md.
if(TANDEM_HAVE_CUDA)
  tandem_library(tandem_tsdf_cuda
    SOURCES src/cuda/tsdf_map_cuda.cpp src/cuda/block_hash.cu src/cuda/integrate.cu src/cuda/raycast.cu
            src/cuda/mesh.cu
    INCLUDES ${CMAKE_CURRENT_SOURCE_DIR}/include
    DEPS tandem_tsdf tandem_cuda_utils)
  target_compile_options(tandem_tsdf_cuda PRIVATE
    $<$<COMPILE_LANGUAGE:CUDA>:-fmad=false -Xcompiler=-Wall,-Wextra,-Wno-unused-parameter>)
endif()
